#!/usr/bin/env bash
# The calibration table of docs/calibration.md: the same statistics measured on the real
# samples (where ../shared/data/real exists) and on the synthetic presets at seed 3108.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/radarmoseve
REAL=${REAL:-../shared/data/real}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
"$BIN" data calibrate --header --from vod "$REAL/vod_example" --name "View-of-Delft (3 frames)" || true
"$BIN" data calibrate --from tj4d "$REAL/tj4d_sample" --name "TJ4DRadSet (41 frames)" || true
"$BIN" data calibrate --from nuscenes "$REAL/nuscenes_radar" --name "nuScenes ARS408 (2 sweeps)" || true
for preset in road water; do
  for difficulty in standard hard; do
    "$BIN" synth --out "$TMP/$preset-$difficulty" --preset "$preset" --difficulty "$difficulty" --frames 1200 --seed 3108 >/dev/null
    "$BIN" data calibrate "$TMP/$preset-$difficulty" --name "synthetic $preset, $difficulty (1200 frames)"
  done
done
