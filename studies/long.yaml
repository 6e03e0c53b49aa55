# The hard benchmark's longer run with two seeds (scripts/long_run.sh makes the data):
# `radarmoseve study studies/long.yaml`. Each seed's run folder has its own per-category
# evaluation (results.md); the study aggregates the learned rows as mean ± std.
name: long
config: ../configs/long.yaml
seeds: [1, 2]
variants:
  - name: full
