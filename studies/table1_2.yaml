# The paper's Tables 1 and 2 at the paper's size: RadarMOSEVE against the original Point
# Transformer (kNN self-attention at every level, no cross-attention), on x, y, z ("PT") or
# with the raw radial velocity ("PT+V"). The classical baselines are in every run's
# results.md. Paper: MOS mIoU PT 54.8, PT+V 61.5, RadarMOSEVE 70.2; EVE MAE PT 0.330,
# RANSAC 0.601, RadarMOSEVE 0.182.
name: table1_2
config: ../configs/paper.yaml
seeds: [1, 2, 3]
variants:
  - name: PT
    overrides: [model.object_attention=knn, model.scenario_attention=knn, model.cross_attention=false, model.mos_velocity=none]
  - name: PT+V
    overrides: [model.object_attention=knn, model.scenario_attention=knn, model.cross_attention=false, model.mos_velocity=raw]
  - name: RadarMOSEVE
