# The paper's Table 4 at the paper's size: what velocity MOS sees.
# Paper (mIoU): no velocity 61.1; raw velocity 65.6; compensated 70.2.
name: table4
config: ../configs/paper.yaml
seeds: [1, 2, 3]
variants:
  - name: no-velocity
    overrides: [model.mos_velocity=none]
  - name: raw-velocity
    overrides: [model.mos_velocity=raw]
  - name: compensated
