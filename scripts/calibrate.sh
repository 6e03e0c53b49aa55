#!/usr/bin/env bash
# The calibration table of docs/calibration.md: the same statistics measured on the real
# samples (where ../shared/data/real exists) and on the synthetic presets and sensors at
# seed 3108.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release/radarmoseve}
REAL=${REAL:-../shared/data/real}
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
"$BIN" data calibrate --header --from vod "$REAL/vod_example" --name "View-of-Delft (3 frames)" || true
"$BIN" data calibrate --from tj4d "$REAL/tj4d_sample" --name "TJ4DRadSet (41 frames)" || true
"$BIN" data calibrate --from nuscenes "$REAL/nuscenes_radar" --name "nuScenes ARS408 (2 sweeps)" || true
for sensor in automotive tj4d; do
  for preset in road water; do
    for difficulty in standard hard; do
      out="$TMP/$sensor-$preset-$difficulty"
      "$BIN" synth --out "$out" --sensor "$sensor" --preset "$preset" --difficulty "$difficulty" --frames 1200 --seed 3108 >/dev/null
      "$BIN" data calibrate "$out" --name "synthetic $preset, $difficulty, $sensor (1200 frames)"
    done
  done
done
