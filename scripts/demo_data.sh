#!/usr/bin/env bash
# The demo's dataset (the hard road setting, 800 frames, seed 3108, 50-frame split blocks),
# made once into data/demo-mixed; prints its path. Used by demo.sh and hard_ablations.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=data/demo-mixed
if [ ! -d "$DATA" ]; then
  target/release/radarmoseve synth --out "$DATA" --preset road --difficulty hard --frames 800 --seed 3108 --set block_frames=50 >&2
fi
echo "$DATA"
