# The system this project recommends deploying, sized like configs/demo.yaml (2 CPU cores:
# D = 64, N = 256) so that `make demo` trains it next to the paper's. Seven switches away
# from the paper's model (docs/deployment.md says why each, and where each is worse):
#   model.eve_head: doppler_fit     EVE fits the Doppler equation through learned static
#                                   weights, with a σ calibrated on the validation split;
#   model.eve_estimate: selection   the velocity pass, the stream and the export give the
#                                   learned selection among the frame's consistent sets,
#                                   which falls back to geometry out of its training domain;
#   model.mos_evidence: true        MOS sees v' in units of the ego-motion's uncertainty and
#                                   whether the point is in the explained static set;
#   model.mos_static_weight: true   MOS sees the static weight the EVE fit gave each point;
#   model.mos_head: residual        MOS's moving logit is the threshold's on |v'| plus a
#                                   learned correction that starts at zero; the untrained
#                                   model (the threshold) is kept unless an epoch beats it
#                                   on validation;
#   model.mos_support: true         MOS sees whether another point within 3 m has nearly
#                                   its v'; the residual head starts from the threshold
#                                   that calls such lone returns (spurious ones) static;
#   train.mos_selection: split      MOS's best epoch by the validation split's mIoU, which,
#                                   unlike the per-frame mean, does not reward calling
#                                   nothing moving.
experiment: deploy
num_point: 256
batch_size: 8
epoch: 8
learning_rate: 2.0e-3
weight_decay: 1.0e-4
lr_decay: 0.5
step_size: 4
optimizer: Adam
data_path: data/demo
seed: 3108
device: auto
num_threads: 2
allocator_cache: true
model:
  nneighbor: 16
  nblocks: 2
  transformer_dim: 64
  ball_radius: 2.0
  dropout: 0.1
  fps_start: random
  neighbours: rust
  eve_head: doppler_fit
  eve_estimate: selection
  mos_evidence: true
  mos_static_weight: true
  mos_head: residual
  mos_support: true
train:
  mos_selection: split
eve:
  epoch: 10
  step_size: 4
mos:
  epoch: 6
  step_size: 3
