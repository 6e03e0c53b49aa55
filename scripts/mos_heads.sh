#!/usr/bin/env bash
# MOS's head on one trained ego-motion: the paper's head and the residual head
# (model.mos_head=residual, the threshold at step 0, epoch 0 validated and kept unless an
# epoch beats it), each trained at several seeds on the velocity pass of RUN (default
# checkpoints/deploy, which `make demo` trains), each run a copy of RUN with MOS
# retrained and evaluated on RUN's test split; then, beside the threshold with the pass's
# speed and with the true velocity, the split's mIoU, the moving recall and the errors by
# origin, mean ± std over the seeds (scripts/mos_heads_table.py).
#   scripts/mos_heads.sh [RUN] [SEEDS (default "1 2")] [extra overrides]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/radarmoseve}
RUN=${1:-checkpoints/deploy}
SEEDS=${2:-"1 2"}
shift 2 || shift $#
[ -f "$RUN/config.yaml" ] || { echo "$RUN: no run (make demo trains checkpoints/deploy)" >&2; exit 2; }
OUT=$(dirname "$RUN")
base=$(basename "$RUN")
runs=()
for head in paper residual; do
  for seed in $SEEDS; do
    exp=$base-mos-$head-seed$seed
    runs+=("$OUT/$exp")
    [ -f "$OUT/$exp/results.json" ] && continue
    rm -rf "${OUT:?}/$exp"
    cp -r "$RUN" "$OUT/$exp"
    rm -rf "$OUT/$exp"/results* "$OUT/$exp"/velocity_pred-* "$OUT/$exp"/export "$OUT/$exp"/pictures
    "$BIN" train-mos --force --config "$RUN/config.yaml" "experiment=$exp" "train.out_dir=$OUT" \
      "model.mos_head=$head" "seed=$seed" "$@"
    "$BIN" evaluate --run "$OUT/$exp" >/dev/null
  done
done
python3 scripts/mos_heads_table.py "${runs[@]}"
