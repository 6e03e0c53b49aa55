# Two variants × two seeds on the tiny CPU model: what CI runs (tests/study.rs), and a
# template for a study of your own. Pass data_path=... (and anything else) on the command
# line: `radarmoseve study studies/tiny.yaml data_path=data/demo`.
name: tiny-study
config: ../configs/tiny.yaml
seeds: [1, 2]
overrides: [eve.epoch=1, mos.epoch=1]
variants:
  - name: full
  - name: no-cross-attention
    overrides: [model.cross_attention=false]
