#!/usr/bin/env bash
# The main job on a fresh machine: a synthetic radar dataset (the hard road setting), the
# paper's system (configs/demo.yaml) and the system this project recommends deploying
# (configs/deploy.yaml), each through the three-stage pipeline sized for 2 CPU cores and
# evaluated on the test split; then one table of both next to the geometric rows, pictures
# of the deployed system, and both exported to TorchScript. Re-running skips finished
# stages and refuses nothing: evaluation, pictures and exports are redone.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/radarmoseve
DATA=$(scripts/demo_data.sh)
"$BIN" data stats "$DATA" --config configs/demo.yaml
for system in demo deploy; do
  start=$(date +%s)
  "$BIN" pipeline --config "configs/$system.yaml" "data_path=$DATA" "$@"
  echo "$system pipeline wall time: $(( $(date +%s) - start )) s"
  "$BIN" export --run "checkpoints/$system" --force
done
"$BIN" render --run checkpoints/deploy --force "data_path=$DATA"
commit=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
"$BIN" compare --run checkpoints/demo --run checkpoints/deploy --commit "$commit" \
  --out checkpoints/demo-vs-deploy.md --force
