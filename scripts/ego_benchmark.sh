#!/usr/bin/env bash
# The ego-motion benchmark of several sequences the project never used otherwise: two hard
# road sequences and one hard water sequence (800 frames each, 50-frame split blocks
# assigned stratified, so that validation sees every category), the Doppler-fit head
# trained on each at two seeds (the demo's config, EVE only, the demo's 4 epochs by
# default), every run evaluated on its own sequence's test split and, across sequences,
# the road runs on the other road sequence's and, across domains, on the water
# sequence's. Then the per-category tables, mean ± std
# over the seeds (scripts/ego_table.py), printed and written to PAGE (default
# docs/results/ego-benchmark.md) with the commit, the machine and the date.
#   scripts/ego_benchmark.sh [OUT (default checkpoints/ego-bench)] [extra overrides]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/radarmoseve}
OUT=${1:-checkpoints/ego-bench}
shift || true
EPOCHS=${EPOCHS:-4}
SEEDS=${SEEDS:-"1 2"}
source scripts/sequences.sh
make_sequences "$BIN" "$OUT"
for name in road-a road-b water; do
  for seed in $SEEDS; do
    run=(--config configs/demo.yaml "data_path=$OUT/data/$name" model.eve_head=doppler_fit "eve.epoch=$EPOCHS"
         "seed=$seed" "train.out_dir=$OUT/runs" "experiment=$name-seed$seed" "$@")
    "$BIN" train-eve "${run[@]}"
    [ -f "$OUT/runs/$name-seed$seed/results.json" ] || "$BIN" evaluate --run "$OUT/runs/$name-seed$seed"
  done
done
# Across sequences: each road run on the other road sequence's test split, and across
# domains on the water sequence's (a run trained on one kind of scene, used on another).
for seed in $SEEDS; do
  for pair in "road-a road-b" "road-b road-a" "road-a water" "road-b water"; do
    read -r from to <<<"$pair"
    [ -f "$OUT/runs/$from-seed$seed/results-$to.json" ] || \
      "$BIN" evaluate --run "$OUT/runs/$from-seed$seed" "data_path=$OUT/data/$to"
  done
done
PAGE=${PAGE:-docs/results/ego-benchmark.md}
{
  echo "# The ego-motion benchmark"
  echo
  echo "Written by \`scripts/ego_benchmark.sh\` (EVE $EPOCHS epochs, seeds $SEEDS) at commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown), on $("$BIN" info | sed -n 's/^machine: //p'), $(date -u +%Y-%m-%d)."
  python3 scripts/ego_table.py "$OUT" $SEEDS
} | tee "$PAGE"
