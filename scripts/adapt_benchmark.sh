#!/usr/bin/env bash
# The benchmark of the domain shift and of `adapt`: the demo's deployed system
# (checkpoints/deploy, trained on the demo road by `make demo`) is the source; each target
# is a sequence used nowhere else, its labels and ego speeds withheld from training:
#   dense  the dense long-range imaging-radar profile (synth --sensor tj4d), hard road
#   water  a hard water sequence
#   road2  a second hard road seed
# Rows per target, on its test split: the source only (its models on the target, as
# `compensate --run` and `evaluate` give them), adapted (`adapt`, the source's schedule,
# at each seed, and each ablation of VARIANTS), supervised on the target's own
# labels (configs/deploy.yaml, the upper bound, at each of SUPERVISED_SEEDS), and the
# geometric rows. Then scripts/adapt_table.py writes docs/results/adapt-benchmark.md.
#   scripts/adapt_benchmark.sh [OUT (default checkpoints/adapt-bench)]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/radarmoseve}
OUT=${1:-checkpoints/adapt-bench}
SOURCE=${SOURCE:-checkpoints/deploy}
SEEDS=${SEEDS:-"1 2"}
# The supervised upper bound's seeds (default: the same).
SUPERVISED_SEEDS=${SUPERVISED_SEEDS:-$SEEDS}
TARGETS=${TARGETS:-"dense water road2"}
# What each adapted variant changes of `adapt`'s defaults: clusters of one frame's points
# (the two-frame clusters' ablation), and the pseudo-labels' cross entropy alone, without
# the mean teacher (train.consistency_weight=0).
declare -A ablation=([adapted]="" [adapted-one-frame]="--cluster-frames 1" [adapted-hard]="train.consistency_weight=0")
VARIANTS=${VARIANTS:-"adapted adapted-one-frame adapted-hard"}
for variant in $VARIANTS; do
  [ -n "${ablation[$variant]+set}" ] || { echo "VARIANTS: unknown variant $variant (${!ablation[*]})" >&2; exit 1; }
done
[ -f "$SOURCE/mos/best.safetensors" ] || { echo "$SOURCE: no trained source run; run make demo first" >&2; exit 1; }
declare -A seq=([dense]="road 8181 600 --sensor tj4d" [water]="water 7171 800" [road2]="road 9191 800")
mkdir -p "$OUT/data" "$OUT/runs"
for name in $TARGETS; do
  read -r preset seed frames extra <<<"${seq[$name]}"
  data="$OUT/data/$name"
  # shellcheck disable=SC2086 # $extra is a flag and its value
  [ -d "$data" ] || "$BIN" synth --out "$data" --preset "$preset" --difficulty hard --frames "$frames" \
    --seed "$seed" --set block_frames=50 --set split_assignment=stratified $extra
  if [ ! -f "$SOURCE/results-$name.json" ]; then
    "$BIN" compensate --run "$SOURCE" "data_path=$data"
    "$BIN" evaluate --run "$SOURCE" "data_path=$data"
  fi
  # Adapted as `adapt` does by default, and its ablations.
  for s in $SEEDS; do
    for variant in $VARIANTS; do
      adapted="$OUT/runs/$name-$variant-seed$s"
      extra=${ablation[$variant]}
      if [ ! -f "$adapted/results-$name.json" ]; then
        resume=$([ -d "$adapted" ] && echo --resume || true)
        # shellcheck disable=SC2086 # $resume and $extra are empty or words
        "$BIN" adapt --run "$SOURCE" --data "$data" --out "$adapted" $resume "seed=$s" $extra
        "$BIN" compensate --run "$adapted" "data_path=$data"
        "$BIN" evaluate --run "$adapted" "data_path=$data"
      fi
    done
  done
  for s in $SUPERVISED_SEEDS; do
    supervised="$name-supervised-seed$s"
    [ -f "$OUT/runs/$supervised/results.json" ] || "$BIN" pipeline --config configs/deploy.yaml --resume \
      "data_path=$data" "experiment=$supervised" "train.out_dir=$OUT/runs" "seed=$s"
  done
done
# The real TJ4DRadSet frames (outside the repository; skipped where absent): the source and
# each seed's adaptation to them (every frame at frame interval 1, as they are 41
# consecutive frames), each run's stream compared with the sample's boxes. The sample's
# Doppler is read as horizontal (TJ4D_READ), the reading `data calibrate` fits better
# without labels (1.5 % of its points off the fit, against 4.5 % read as radial).
TJ4D=${TJ4D:-../shared/data/real/tj4d_sample}
TJ4D_READ=${TJ4D_READ:-data.doppler=horizontal}
PYTHON=${PYTHON:-.venv/bin/python}
if [ -d "$TJ4D/training/label_2" ]; then
  mkdir -p "$OUT/tj4d"
  runs="$SOURCE"
  for s in $SEEDS; do
    real="$OUT/runs/tj4d-adapted-seed$s"
    if [ ! -f "$real/mos/state.json" ] || ! grep -q '"finished": *true' "$real/mos/state.json"; then
      resume=$([ -d "$real" ] && echo --resume || true)
      "$BIN" adapt --run "$SOURCE" --data "$TJ4D" --format tj4d --out "$real" $resume "seed=$s" data.frame_interval=1 \
        $TJ4D_READ
    fi
    runs="$runs $real"
  done
  threshold=$(awk '/^  mos_threshold:/ {print $2}' "$SOURCE/config.yaml")
  for run in $runs; do
    name=$(basename "$run")
    [ -d "$OUT/tj4d/$name" ] || "$BIN" infer --run "$run" --data "$TJ4D" --format tj4d --out "$OUT/tj4d/$name" \
      data.frame_interval=1 $TJ4D_READ >&2
    echo "### $name"
    "$PYTHON" scripts/tj4d_boxes.py --infer "$OUT/tj4d/$name" --data "$TJ4D" --threshold "$threshold" --margin 0
    echo
  done > "$OUT/tj4d-boxes.md"
fi
python3 scripts/adapt_table.py "$OUT" "$SOURCE" $SEEDS > docs/results/adapt-benchmark.md
echo "wrote docs/results/adapt-benchmark.md"
