# The paper's Table 3 at the paper's size: each attention module switched off (replaced by
# the original Point Transformer's kNN self-attention, or cross-attention removed).
# Paper (mIoU / MAE): none 65.7 / 0.251; CA 66.9 / 0.227; OA+CA 69.0 / 0.197;
# SA+CA 67.5 / 0.199; OA+SA 66.6 / 0.198; all 70.2 / 0.182.
name: table3
config: ../configs/paper.yaml
seeds: [1, 2, 3]
variants:
  - name: none
    overrides: [model.object_attention=knn, model.scenario_attention=knn, model.cross_attention=false]
  - name: CA
    overrides: [model.object_attention=knn, model.scenario_attention=knn]
  - name: OA+CA
    overrides: [model.scenario_attention=knn]
  - name: SA+CA
    overrides: [model.object_attention=knn]
  - name: OA+SA
    overrides: [model.cross_attention=false]
  - name: all
