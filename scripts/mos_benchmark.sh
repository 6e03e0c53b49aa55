#!/usr/bin/env bash
# The MOS benchmark, on the ego-motion benchmark's sequences (scripts/ego_benchmark.sh):
# two hard road sequences and one hard water sequence used nowhere else in the project
# (800 frames each, 50-frame split blocks assigned stratified). The whole pipeline with
# the Doppler-fit head (the demo's config, EVE 4 epochs, MOS the demo's 6) on each at two
# training seeds, each run evaluated on its own sequence's test split; across sequences,
# each road run's models compensate the other road sequence (`compensate --run`, into the
# run's velocity_pred-<sequence>/, beside its own predictions) and are evaluated on its
# test split. Each variant once: MOS on the paper's input, with the ego-motion's evidence
# (model.mos_evidence) and with the Doppler-fit head's static weights as well
# (model.mos_static_weight), and with the residual head on top (model.mos_head=residual,
# the threshold at step 0, kept unless an epoch beats it on validation), and the same with
# the points' support (model.mos_support: the head starts from the threshold that calls a
# lone return static). Then the per-category tables, mean ± std over the seeds, and the
# targets (scripts/mos_table.py), each variant's written to
# docs/results/mos-benchmark-<variant>.md (PAGES=0: printed only; BUILT_AT names the
# commit a copied BIN was built at).
#   scripts/mos_benchmark.sh [OUT (default checkpoints/mos-bench)] [extra overrides]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/radarmoseve}
OUT=${1:-checkpoints/mos-bench}
shift || true
EVE_EPOCHS=${EVE_EPOCHS:-4}
SEEDS=${SEEDS:-"1 2"}
# name:model.mos_evidence:train.mos_selection:model.mos_static_weight:model.mos_head:model.mos_support; the paper's input
# and with the ego-motion's evidence, each with MOS's best epoch chosen by the mean of the
# frames' mIoU (the reference's) and by the validation split's mIoU; then the evidence and
# the head's static weights, by the split's mIoU; then the residual head with all of it,
# without and with the support.
VARIANTS=${VARIANTS:-"paper:false:frame evidence:true:frame split:false:split evidence-split:true:split weight-split:true:split:true residual:true:split:true:residual support:true:split:true:residual:true"}
PAGES=${PAGES:-1}
SEQUENCES=${SEQUENCES:-"road-a road-b water"}
source scripts/sequences.sh
make_sequences "$BIN" "$OUT"
# The run of a variant: <sequence>-seed<seed> for the paper's input, else
# <sequence>-<variant>-seed<seed>.
run_name() { if [ "$1" = paper ]; then echo "$2-seed$3"; else echo "$2-$1-seed$3"; fi; }
# The variant whose runs the others start from: the same evidence input, the frame
# selection, no static weights. The EVE stage is the same, so another variant's run is a
# copy of that one's with MOS retrained (the same seed retrains the same epochs; with the
# frame selection only `best` differs), after the velocity pass has written the head's
# static weights where the variant takes them (the speeds it predicts are the same).
# With the frame selection's run absent (VARIANTS left it out), the split selection's.
base_variant() {
  local v
  if [ "$1" = true ]; then set -- "$@" evidence evidence-split; else set -- "$@" paper split; fi
  for v in "${@:4}"; do [ -f "$OUT/runs/$(run_name "$v" "$2" "$3")/results-frames-mos.csv" ] && break; done
  echo "$v"
}
for variant in $VARIANTS; do
  IFS=: read -r vname evidence selection weight head support <<<"$variant"
  selection=${selection:-frame} weight=${weight:-false} head=${head:-paper} support=${support:-false}
  for seed in $SEEDS; do
    for name in $SEQUENCES; do
      exp=$(run_name "$vname" "$name" "$seed")
      run=(--config configs/demo.yaml "data_path=$OUT/data/$name" model.eve_head=doppler_fit "eve.epoch=$EVE_EPOCHS"
           "model.mos_evidence=$evidence" "train.mos_selection=$selection" "model.mos_static_weight=$weight"
           "model.mos_head=$head" "model.mos_support=$support" "seed=$seed" "train.out_dir=$OUT/runs" "experiment=$exp" "$@")
      [ -f "$OUT/runs/$exp/results-frames-mos.csv" ] && continue
      base=$OUT/runs/$(run_name "$(base_variant "$evidence" "$name" "$seed")" "$name" "$seed")
      if [ "$OUT/runs/$exp" != "$base" ] && [ -f "$base/results-frames-mos.csv" ]; then
        [ -d "$OUT/runs/$exp" ] || cp -r "$base" "$OUT/runs/$exp"
        # The copy's results are the base's until MOS is retrained and evaluated again; its
        # cross-sequence predictions are redone with its own MOS input.
        rm -rf "$OUT/runs/$exp"/results* "$OUT/runs/$exp"/velocity_pred-*
        [ "$weight" = true ] && "$BIN" compensate --force "${run[@]}"
        "$BIN" train-mos --force "${run[@]}"
        "$BIN" evaluate --run "$OUT/runs/$exp" >/dev/null
      else
        "$BIN" pipeline "${run[@]}"
      fi
    done
    for pair in "road-a road-b" "road-b road-a"; do
      read -r from to <<<"$pair"
      # Both road sequences' runs are needed (SEQUENCES may leave one out).
      [[ " $SEQUENCES " == *" $from "* && " $SEQUENCES " == *" $to "* ]] || continue
      r=$OUT/runs/$(run_name "$vname" "$from" "$seed")
      [ -d "$r/velocity_pred-$to" ] || "$BIN" compensate --run "$r" "data_path=$OUT/data/$to"
      [ -f "$r/results-$to.json" ] || "$BIN" evaluate --run "$r" "data_path=$OUT/data/$to" >/dev/null
    done
  done
  # BUILT_AT: the commit a copied BIN was built at, where the checkout has moved on since.
  head=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
  built="at commit $head"
  [ -n "${BUILT_AT:-}" ] && [ "$BUILT_AT" != "$head" ] && built="with the binary built at commit $BUILT_AT (the table written at $head)"
  page=/dev/null
  [ "$PAGES" = 1 ] && page=docs/results/mos-benchmark-$vname.md
  {
    echo "# The MOS benchmark: $vname"
    echo
    echo "Written by \`VARIANTS=$variant SEEDS=\"$SEEDS\" scripts/mos_benchmark.sh\` (EVE $EVE_EPOCHS epochs) $built, on $("$BIN" info | sed -n 's/^machine: //p'), $(date -u +%Y-%m-%d). Training seeds $SEEDS; mean ± std over them."
    python3 scripts/mos_table.py "$OUT" "$vname" $SEEDS
  } | tee "$page"
done
