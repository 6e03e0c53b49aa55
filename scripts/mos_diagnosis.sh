#!/usr/bin/env bash
# The MOS diagnosis (README, "MOS: why the network loses to a threshold"): one hard road
# sequence used nowhere else in the project (seed 7373, 800 frames, 50-frame split blocks
# assigned stratified), the demo's config with the Doppler-fit head, at two training
# seeds, each trained three times: MOS on the paper's input (x, y, z, v'), the sanity
# model (a network of the same size on v' alone, model.mos_velocity=compensated_only),
# and MOS on the ego-motion's evidence as well (model.mos_evidence=true). Then the
# per-frame comparison with the threshold on the same speed (mos_diagnosis.py).
#   scripts/mos_diagnosis.sh [OUT (default checkpoints/mos-diagnosis)] [extra overrides]
# VARIANTS picks some of them (name:mos_velocity:mos_evidence, space-separated).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/radarmoseve}
OUT=${1:-checkpoints/mos-diagnosis}
shift || true
SEEDS=${SEEDS:-"1 2"}
EVE_EPOCHS=${EVE_EPOCHS:-4}
VARIANTS=${VARIANTS:-"paper:compensated:false sanity:compensated_only:false evidence:compensated:true"}
DATA=$OUT/data/road
[ -d "$DATA" ] || "$BIN" synth --out "$DATA" --preset road --difficulty hard --frames 800 --seed 7373 \
  --set block_frames=50 --set split_assignment=stratified >&2
for seed in $SEEDS; do
  for variant in $VARIANTS; do
    IFS=: read -r name input evidence <<<"$variant"
    run=(--config configs/demo.yaml "data_path=$DATA" model.eve_head=doppler_fit "eve.epoch=$EVE_EPOCHS"
         "model.mos_velocity=$input" "model.mos_evidence=$evidence" "seed=$seed" "train.out_dir=$OUT/runs"
         "experiment=$name-seed$seed" "$@")
    [ -f "$OUT/runs/$name-seed$seed/results-frames-mos.csv" ] || "$BIN" pipeline "${run[@]}"
    # Runs made before a row was added are evaluated again (the tables are a function of
    # the run and the code).
    grep -q '^threshold-true-velocity,' "$OUT/runs/$name-seed$seed/results-frames-mos.csv" ||
      "$BIN" evaluate --run "$OUT/runs/$name-seed$seed" >/dev/null
  done
done
python3 scripts/mos_diagnosis.py "$OUT" $SEEDS
