# Ego-motion, the paper's head against the Doppler-fit head, at the longer run's size
# (scripts/long_run.sh makes data/long): `radarmoseve study studies/egomotion.yaml`.
# Every run's evaluate table has the per-category rows of RANSAC (both protocols), the
# learned-prior consensus and the threshold MOS with each speed next to its learned rows;
# the study aggregates the learned rows as mean ± std over the seeds.
name: egomotion
config: ../configs/long.yaml
seeds: [1, 2]
variants:
  - name: regress
    overrides: [model.eve_head=regress]
  - name: doppler-fit
    overrides: [model.eve_head=doppler_fit]
