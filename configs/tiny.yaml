# A CPU-friendly model for tests and smoke runs: 64 points, D = 32, a few epochs.
experiment: tiny
num_point: 64
batch_size: 2
epoch: 3
learning_rate: 1.0e-3
weight_decay: 1.0e-3
lr_decay: 0.5
step_size: 1
optimizer: Adam
data_path: data/tiny
seed: 3108
device: cpu
num_threads: 2
model:
  # At most the 4 points of encoder level 2 (num_point / 4^2), so that every neighbourhood
  # is as large as configured.
  nneighbor: 4
  nblocks: 2
  transformer_dim: 32
  ball_radius: 2.0
  dropout: 0.2
  fps_start: random
  neighbours: rust
