#!/usr/bin/env python3
"""Whether a method's σ follows its error from one split block to the next: per block of
frames (the dataset's `block_frames`, from meta.yaml), its split, frames, the median
|error| / σ, the median σ and the median |error|; then, per split, the 68.27 % quantile of
|error| / σ (the one scale that would put 68 % of that split within 1σ); then the likeliest
σ² = a² (σ² + f²) on the train and validation frames, f among the selection's floors
(`Calibration::floor`), a fitted with it. Frames off by more
than 0.3 m/s (a wrong set taken) and moving-dominated frames are left out, and counted.
Reads the per-frame rows `evaluate` writes for each split of a run:

    radarmoseve evaluate --run RUN --split train
    radarmoseve evaluate --run RUN --split val
    radarmoseve evaluate --run RUN
    python3 scripts/sigma_blocks.py RUN DATA [--method ransac-full]

A σ that follows the error gives every block about the same median ratio.
"""
import argparse
import csv
import math
import statistics
from collections import defaultdict
from pathlib import Path

CORE = 0.3
FLOORS = [0.0, 0.001, 0.0014, 0.002, 0.0028, 0.004, 0.0057, 0.008, 0.0113, 0.016, 0.0226, 0.032, 0.0453, 0.064,
          0.0905, 0.128, 0.181, 0.256]


def likeliest_floor(frames):
    """(a, f) of the likeliest σ² = a² (σ² + f²) over frames of (|error|, σ)."""
    def fit(f):
        v = [s * s + f * f for _, s in frames]
        a2 = sum(e * e / w for (e, _), w in zip(frames, v)) / len(frames)
        return sum(math.log(w) for w in v) + len(frames) * math.log(a2), math.sqrt(a2), f
    _, a, f = min(fit(f) for f in FLOORS)
    return a, f


def block_frames(data: Path) -> int:
    for line in open(data / "meta.yaml"):
        key, _, value = line.partition(":")
        if key.strip() == "block_frames":
            return int(value)
    raise SystemExit(f"{data / 'meta.yaml'}: no block_frames")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path)
    ap.add_argument("--method", default="ransac-full")
    a = ap.parse_args()
    size = block_frames(a.data)
    blocks, ratios, left_out = defaultdict(list), defaultdict(list), defaultdict(int)
    for split, name in [("train", "results-train"), ("val", "results-val"), ("test", "results")]:
        path = a.run / f"{name}-frames-eve.csv"
        if not path.exists():
            raise SystemExit(f"{path}: missing; run `radarmoseve evaluate --run {a.run} --split {split}`")
        for r in csv.DictReader(open(path)):
            if r["method"] != a.method:
                continue
            error, sigma = abs(float(r["speed"]) - float(r["truth"])), float(r["sigma"])
            if error > CORE or r["category"] == "moving-dominated" or not sigma > 0:
                left_out[split] += 1
                continue
            blocks[(int(r["frame"]) // size, split)].append((error, sigma))
            ratios[split].append(error / sigma)
    print(f"{a.method} in {a.run} on {a.data} (blocks of {size} frames)")
    print("| block | split | frames | median abs(error) / σ | median σ (m/s) | median abs(error) (m/s) |")
    print("|---|---|---|---|---|---|")
    for (block, split), rows in sorted(blocks.items()):
        med = lambda f: statistics.median(f(e, s) for e, s in rows)
        print(f"| {block} | {split} | {len(rows)} | {med(lambda e, s: e / s):.2f} | {med(lambda e, s: s):.4f} | {med(lambda e, s: e):.4f} |")
    for split, r in ratios.items():
        r.sort()
        print(f"{split}: 68.27 % of abs(error) / σ below {r[int(0.6827 * len(r))]:.2f} ({len(r)} frames; {left_out[split]} left out)")
    fitted = [f for (_, split), rows in blocks.items() if split != "test" for f in rows]
    a, f = likeliest_floor(fitted)
    print(f"train and val: the likeliest σ² = a² (σ² + f²) has a = {a:.2f}, f = {f} m/s ({len(fitted)} frames)")


if __name__ == "__main__":
    main()
