#!/usr/bin/env bash
# precision=int8 against float32 on trained runs (default: `make demo`'s checkpoints/demo
# and checkpoints/deploy, where they exist): each run is copied, so that its own results
# stay as they are, and the copy evaluated on its test split in f32 and in int8. The
# learned rows' EVE MAE and MOS mIoU of both, and the limits (EVE MAE within +2 %, mIoU
# within −0.005), go to docs/results/int8.md.
#   scripts/int8_check.sh [RUN ...]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/radarmoseve}
RUNS=("$@")
if [ ${#RUNS[@]} -eq 0 ]; then
  for r in checkpoints/demo checkpoints/deploy; do [ -f "$r/config.yaml" ] && RUNS+=("$r"); done
fi
[ ${#RUNS[@]} -gt 0 ] || { echo "int8_check: no trained run (make demo makes two)" >&2; exit 2; }
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
PAIRS=()
for run in "${RUNS[@]}"; do
  name=$(basename "$run")
  for p in f32 int8; do
    cp -r "$run" "$WORK/$name-$p"
    rm -f "$WORK/$name-$p"/*.lock
    "$BIN" evaluate --run "$WORK/$name-$p" "precision=$p" num_threads=2 > "$WORK/$name-$p.log"
  done
  PAIRS+=("$run" "$WORK/$name-f32/results.json" "$WORK/$name-int8/results.json")
done
python3 scripts/int8_table.py "${PAIRS[@]}" > docs/results/int8.md
cat docs/results/int8.md
