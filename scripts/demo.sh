#!/usr/bin/env bash
# The main job on a fresh machine: a synthetic radar dataset, the three-stage pipeline
# sized for 2 CPU cores, the evaluation table, and the Doppler-fit EVE head's table.
# Re-running skips finished stages.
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
# The estimator to deploy: the Doppler-fit EVE head (model.eve_head: doppler_fit) with the
# learned selection among consistent sets in place of its estimate
# (model.eve_estimate: selection, fitted by the velocity pass), on the same data; its EVE
# stage and velocity pass, evaluated next to the head alone, RANSAC (both protocols), the
# learned-prior consensus and the threshold MOS with each speed. Four epochs keep the
# demo near 10 minutes.
start=$(date +%s)
FIT=(--config configs/demo.yaml "data_path=$DATA" model.eve_head=doppler_fit model.eve_estimate=selection eve.epoch=4 experiment=demo-deploy)
"$BIN" train-eve "${FIT[@]}" "$@"
"$BIN" compensate "${FIT[@]}" "$@"
"$BIN" evaluate --run checkpoints/demo-deploy "data_path=$DATA"
echo "demo Doppler-fit EVE wall time: $(( $(date +%s) - start )) s"
"$BIN" render --run checkpoints/demo --force "data_path=$DATA"
"$BIN" export --run checkpoints/demo --force
