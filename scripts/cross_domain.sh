#!/usr/bin/env bash
# A run trained on one kind of scene, used on another, as a user first does: the demo's
# deployed system (checkpoints/deploy, trained on the demo's road by `make demo`) on an
# unseen hard water sequence (seed 7171, used nowhere else, 800 frames, 50-frame split
# blocks), its velocity pass and every table there. The tables land in
# checkpoints/deploy/results-<data folder>.md (and .json).
#   scripts/cross_domain.sh [RUN (default checkpoints/deploy)] [DATA (default data/water-7171)]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/radarmoseve
RUN=${1:-checkpoints/deploy}
DATA=${2:-data/water-7171}
[ -d "$DATA" ] || "$BIN" synth --out "$DATA" --preset water --difficulty hard --frames 800 --seed 7171 \
  --set block_frames=50 --set split_assignment=stratified
"$BIN" compensate --run "$RUN" "data_path=$DATA"
"$BIN" evaluate --run "$RUN" "data_path=$DATA"
