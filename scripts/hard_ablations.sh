#!/usr/bin/env bash
# The paper's Tables 3 and 4 (studies/table3.yaml, studies/table4.yaml: every attention
# module and velocity input switched off in turn) on the demo's hard road sequence, at a size
# that fits 2 CPU cores: D = 32, N = 128, the demo's schedule with 8 EVE and 5 MOS epochs.
# SEEDS (default 1,2,3, the study files' own) sets the seeds; about 2 minutes a run on 2
# cores, 9 variants a seed. Runs go to checkpoints/hard-ablations/; finished runs are
# skipped when it is run again.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/radarmoseve
# The README's tables were measured on the demo's data as it was before stratified split
# blocks became the hard setting's default: the pattern.
DATA=$(SPLIT=pattern scripts/demo_data.sh)
SIZE=(data_path=$DATA train.out_dir=checkpoints/hard-ablations model.transformer_dim=32 num_point=128
  batch_size=8 learning_rate=2.0e-3 weight_decay=1.0e-4 model.dropout=0.1 model.neighbours=rust
  allocator_cache=true eve.epoch=8 eve.step_size=4 mos.epoch=5 mos.step_size=2 "$@")
SEEDS=${SEEDS:-1,2,3}
"$BIN" study studies/table3.yaml --seeds "$SEEDS" "${SIZE[@]}"
"$BIN" study studies/table4.yaml --seeds "$SEEDS" "${SIZE[@]}"
