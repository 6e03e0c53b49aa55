#!/usr/bin/env bash
# The real-data MOS row (README, "MOS on real bytes"): the MOS diagnosis's models
# (scripts/mos_diagnosis.sh, trained on the synthetic road sequence of seed 7373) run over
# the 41 consecutive TJ4DRadSet frames with `infer`, and the points each calls moving
# compared with the sample's KITTI boxes (tj4d_boxes.py).
#   scripts/tj4d_boxes.sh [TJ4D_DIR (default ../shared/data/real/tj4d_sample)] [DIAGNOSIS_OUT]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/radarmoseve}
# numpy: the checkout's .venv has it (make setup).
PYTHON=${PYTHON:-.venv/bin/python}
TJ4D=${1:-../shared/data/real/tj4d_sample}
DIAG=${2:-checkpoints/mos-diagnosis}
OUT=$DIAG/tj4d
[ -d "$TJ4D/training/label_2" ] || { echo "$TJ4D: no TJ4DRadSet sample (training/label_2)" >&2; exit 2; }
mkdir -p "$OUT"
for run in "$DIAG"/runs/*; do
  name=$(basename "$run")
  [ -d "$OUT/$name" ] || "$BIN" infer --run "$run" --data "$TJ4D" --format tj4d --out "$OUT/$name" \
    data.frame_interval=1 >&2
  threshold=$(awk '/^  mos_threshold:/ {print $2}' "$run/config.yaml")
  echo "### $name"
  for margin in 0 0.3; do
    "$PYTHON" scripts/tj4d_boxes.py --infer "$OUT/$name" --data "$TJ4D" --threshold "$threshold" --margin "$margin"
    echo
  done
done
