#!/usr/bin/env bash
# The main job on a fresh machine: a synthetic radar dataset, the three-stage pipeline
# sized for 2 CPU cores, and the evaluation table. Re-running skips finished stages.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/radarmoseve
DATA=data/demo

if [ ! -d "$DATA" ]; then
  "$BIN" synth --out "$DATA" --preset road --frames 800 --seed 3108
fi
"$BIN" data stats "$DATA" --config configs/demo.yaml
start=$(date +%s)
"$BIN" pipeline --config configs/demo.yaml "data_path=$DATA" "$@"
echo "demo pipeline wall time: $(( $(date +%s) - start )) s"
"$BIN" render --run checkpoints/demo --force "data_path=$DATA"
"$BIN" export --run checkpoints/demo --force
