#!/usr/bin/env bash
# The hard benchmark's longer run: 2400 frames of the hard road setting, then the learned
# pipeline with two seeds (studies/long.yaml), each evaluated per category next to RANSAC
# and ICP. About an hour on 2 cores. Extra arguments go to `study` (e.g. num_threads=1).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/radarmoseve
DATA=data/long
if [ ! -d "$DATA" ]; then
  "$BIN" synth --out "$DATA" --preset road --difficulty hard --frames 2400 --seed 3108 --set block_frames=50 --set split_assignment=pattern
fi
"$BIN" data stats "$DATA" --config configs/long.yaml
"$BIN" study studies/long.yaml "data_path=$DATA" "$@"
