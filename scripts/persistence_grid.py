#!/usr/bin/env python3
"""Why `adapt`'s clusters span two frames (`--cluster-frames 2`), and at which radius: on a
synthetic dataset's train and validation frames (never its test frames), the points past
the threshold on |v'| with the true velocity (motion.csv), split by whether another such
point lies within 1 m in their own frame (`--radius`) and whether one of the frame
before's lies within R of them once that frame is moved by the sensor's velocity over one
frame (as `adapt` moves it); for each, how many are static and how many move.
    python3 scripts/persistence_grid.py [DATASET (default data/demo)] [SPLITS (default train,val)]
"""
import csv
import sys

import numpy as np

THRESHOLD = 0.6  # baselines.mos_threshold
RADIUS = 1.0  # adapt --radius
PERSISTENCE = [0.5, 1.0, 2.0, 3.0]


def off_fit(d, f, motion):
    """Frame f's points past the threshold (x, y, z) and whether each moves."""
    p = np.loadtxt(f"{d}/points/{f:06d}.xyz", ndmin=2)
    m = motion[f]
    xy = np.linalg.norm(p[:, :2], axis=1)
    xyz = np.linalg.norm(p[:, :3], axis=1)
    # The Doppler in the XY plane, compensated with the sensor's planar velocity.
    v = p[:, 3] * xyz / xy + (float(m["lateral"]) * p[:, 0] + float(m["forward"]) * p[:, 1]) / xy
    off = np.abs(v) > THRESHOLD
    return p[off, :3], p[off, 4] > 0


def main():
    d = sys.argv[1] if len(sys.argv) > 1 else "data/demo"
    splits = (sys.argv[2] if len(sys.argv) > 2 else "train,val").split(",")
    motion = {int(r["frame"]): r for r in csv.DictReader(open(f"{d}/motion.csv"))}
    # The generator's rate (meta.yaml's `rate_hz:`), else data.frame_rate_hz's default.
    rate = next((float(l.split(":")[1]) for l in open(f"{d}/meta.yaml") if l.strip().startswith("rate_hz:")), 10.0)
    kept = sorted(int(line.strip()[:6]) for s in splits for line in open(f"{d}/{s}.txt"))
    counts = {}
    pairs = 0
    for f in kept:
        if f - 1 not in kept:
            continue
        pairs += 1
        (pts, moving), (before, _) = off_fit(d, f, motion), off_fit(d, f - 1, motion)
        shift = np.array([float(motion[f]["lateral"]), float(motion[f]["forward"]), 0.0]) / rate
        before = before - shift
        for k in range(len(pts)):
            alone = (np.linalg.norm(pts - pts[k], axis=1) <= RADIUS).sum() <= 1
            near = np.linalg.norm(before - pts[k], axis=1).min() if len(before) else np.inf
            for r in PERSISTENCE:
                c = counts.setdefault((r, alone, near <= r), [0, 0])
                c[int(moving[k])] += 1
    print(f"{d}, splits {', '.join(splits)}: {pairs} frames with the frame before kept; |v'| > {THRESHOLD} m/s with "
          f"the true velocity, {rate:g} Hz\n")
    print("| R (m) | within 1 m in its frame | within R in the frame before | static | moving | share moving |")
    print("|---|---|---|---|---|---|")
    for (r, alone, persists), (s, m) in sorted(counts.items(), key=lambda kv: (kv[0][0], not kv[0][1], not kv[0][2])):
        print(f"| {r:g} | {'no' if alone else 'yes'} | {'yes' if persists else 'no'} | {s} | {m} | {m / (s + m):.2f} |")


if __name__ == "__main__":
    main()
