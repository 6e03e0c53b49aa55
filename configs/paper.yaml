# The paper's experiment, both stages in one pipeline: EVE for 60 epochs with the learning
# rate halved every 20, then MOS for 50 epochs halved every 10 (the paper, Implementation
# details). The authors' own config files say 1000 epochs with step 10; this file follows
# the paper. Every other value is the authors' (docs/reference.md, Schedule).
experiment: paper
num_point: 512
batch_size: 4
epoch: 60
learning_rate: 1.0e-3
weight_decay: 1.0e-3
lr_decay: 0.5
step_size: 20
optimizer: Adam
data_path: data/radarmoseve
seed: 3108
device: auto
num_threads: 0
precision: f32
# Freed CPU tensors of 1 MiB and more kept for reuse, up to 1024 MiB (the default; false:
# libtorch's allocator, true: keep them all).
allocator_cache: 1024
model:
  nneighbor: 16
  nblocks: 2
  transformer_dim: 512
  input_dim: 4
  ball_radius: 2.0
  dropout: 0.2
  fps_start: random
  # Not the authors' value: every backend returns the same indices, and `auto` (native
  # kernels on the CPU, libtorch ops elsewhere) is the fastest.
  neighbours: auto
eve:
  epoch: 60
  step_size: 20
mos:
  epoch: 50
  step_size: 10
