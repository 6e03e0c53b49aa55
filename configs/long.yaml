# The longer CPU run of the learned-versus-classical comparison (README, "Hard benchmark"):
# the demo's model on about three times the demo's training data, the hard road setting.
# Data quantity was the demo's first limit (its validation MAE swings from epoch to epoch
# while the training loss keeps falling). A seed took 34 and 43 minutes on 2 cores (measured
# with other jobs running on the machine);
# `model.transformer_dim=128 num_point=512` gives a larger model at several times the time.
experiment: long
num_point: 256
batch_size: 8
epoch: 10
learning_rate: 2.0e-3
weight_decay: 1.0e-4
lr_decay: 0.5
step_size: 4
optimizer: Adam
data_path: data/long
seed: 1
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
eve:
  epoch: 10
  step_size: 4
mos:
  epoch: 5
  step_size: 2
