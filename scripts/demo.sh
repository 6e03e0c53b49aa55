#!/usr/bin/env bash
# The main job on a fresh machine: a synthetic radar dataset, the three-stage pipeline
# sized for 2 CPU cores, and the evaluation table. Re-running skips finished stages.
# The data is the hard road setting: mostly normal frames, with the convoys, jams and
# sparse stretches that make radar hard (about 12 % moving-dominated and 7 % sparse frames
# at this seed); 50-frame split blocks put every kind of stretch into the test split.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/radarmoseve
DATA=$(scripts/demo_data.sh)
"$BIN" data stats "$DATA" --config configs/demo.yaml
start=$(date +%s)
"$BIN" pipeline --config configs/demo.yaml "data_path=$DATA" "$@"
echo "demo pipeline wall time: $(( $(date +%s) - start )) s"
"$BIN" render --run checkpoints/demo-mixed --force "data_path=$DATA"
"$BIN" export --run checkpoints/demo-mixed --force
