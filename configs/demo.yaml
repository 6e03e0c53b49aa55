# The demo: the whole pipeline on the built-in synthetic radar data, sized for 2 CPU cores.
# The paper's model is D = 512, N = 512; this keeps its structure (K = 16, 2 blocks, 2 m
# ball) at D = 64 and N = 256 so that both stages learn visibly in a few minutes.
experiment: demo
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
# Faster CPU training for a little more memory: the demo model is small.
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
  epoch: 6
  step_size: 3
