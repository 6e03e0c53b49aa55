#!/usr/bin/env bash
# The demo's dataset (the hard road setting, 800 frames, seed 3108, 50-frame split blocks),
# made once; prints its path. Used by demo.sh and hard_ablations.sh. SPLIT (default
# stratified, the hard setting's own) assigns the blocks: stratified into data/demo;
# pattern into data/demo-mixed, the demo's data before stratified became the default, on
# which the README's older demo-data tables were measured.
set -euo pipefail
cd "$(dirname "$0")/.."
SPLIT=${SPLIT:-stratified}
case "$SPLIT" in
  stratified) DATA=data/demo ;;
  pattern) DATA=data/demo-mixed ;;
  *) echo "SPLIT=$SPLIT: stratified or pattern" >&2; exit 2 ;;
esac
if [ ! -d "$DATA" ]; then
  target/release/radarmoseve synth --out "$DATA" --preset road --difficulty hard --frames 800 --seed 3108 \
    --set block_frames=50 --set "split_assignment=$SPLIT" >&2
fi
echo "$DATA"
