#!/usr/bin/env bash
# precision=int8 against float32 on trained runs (default: `make demo`'s checkpoints/demo
# and checkpoints/deploy, where they exist): each run is copied, so that its own results
# stay as they are, and the copy evaluated in f32 and in int8 on its own test split and on
# the benchmark sequences it never saw (scripts/sequences.sh: two hard roads and hard
# water, made under OUT/data where absent; SEQUENCES="" skips them). On those, the
# compensation pass runs in the same precision, so MOS sees int8's ego speeds. The learned
# rows' EVE MAE and MOS mIoU of both, and the limits (EVE MAE within +2 %, mIoU within
# −0.005), go to docs/results/int8.md.
#   scripts/int8_check.sh [RUN ...]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/radarmoseve}
OUT=${OUT:-checkpoints/int8-check}
SEQUENCES=${SEQUENCES-"road-a road-b water"}
RUNS=("$@")
if [ ${#RUNS[@]} -eq 0 ]; then
  for r in checkpoints/demo checkpoints/deploy; do [ -f "$r/config.yaml" ] && RUNS+=("$r"); done
fi
[ ${#RUNS[@]} -gt 0 ] || { echo "int8_check: no trained run (make demo makes two)" >&2; exit 2; }
if [ -n "$SEQUENCES" ]; then
  source scripts/sequences.sh
  make_sequences "$BIN" "$OUT"
fi
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
ROWS=()
for run in "${RUNS[@]}"; do
  name=$(basename "$run")
  for p in f32 int8; do
    copy="$WORK/$name-$p"
    cp -r "$run" "$copy"
    rm -f "$copy"/*.lock
    "$BIN" evaluate --run "$copy" "precision=$p" num_threads=2 > "$copy.log"
    for seq in $SEQUENCES; do
      "$BIN" compensate --run "$copy" "data_path=$OUT/data/$seq" "precision=$p" num_threads=2 >> "$copy.log"
      "$BIN" evaluate --run "$copy" "data_path=$OUT/data/$seq" "precision=$p" num_threads=2 >> "$copy.log"
    done
  done
  ROWS+=("$run" "$WORK/$name-f32/results.json" "$WORK/$name-int8/results.json")
  for seq in $SEQUENCES; do
    ROWS+=("$run on $seq" "$WORK/$name-f32/results-$seq.json" "$WORK/$name-int8/results-$seq.json")
  done
done
python3 scripts/int8_table.py "${ROWS[@]}" > docs/results/int8.md
cat docs/results/int8.md
