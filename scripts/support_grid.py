#!/usr/bin/env python3
"""How `baselines.support_radius` and `baselines.support_doppler` were chosen: on a
synthetic dataset's train and validation frames (never its test frames), the threshold on
|v'| with the true velocity (motion.csv) alone and with unsupported points called static,
its mIoU over the splits' confusion matrix and moving recall for each radius × Doppler
window; then, over the same frames, the share of each origin (origins.csv) past the
threshold that has no support.
    python3 scripts/support_grid.py [DATASET (default data/demo)] [SPLITS (default train,val)]
"""
import csv
import sys

import numpy as np

THRESHOLD = 0.6  # baselines.mos_threshold
RADII = [1.0, 2.0, 3.0, 4.0]
DOPPLERS = [0.25, 0.5, 1.0]
ORIGINS = {"w": "world", "m": "mover", "s": "slow", "g": "ghost", "c": "clutter", "n": "spurious"}


def frames(d, splits):
    motion = {int(r["frame"]): r for r in csv.DictReader(open(f"{d}/motion.csv"))}
    origins = {int(r["frame"]): r["origins"] for r in csv.DictReader(open(f"{d}/origins.csv"))}
    for split in splits:
        for line in open(f"{d}/{split}.txt"):
            f = int(line.strip()[:6])
            p = np.loadtxt(f"{d}/points/{f:06d}.xyz", ndmin=2)
            m = motion[f]
            xy = np.linalg.norm(p[:, :2], axis=1)
            xyz = np.linalg.norm(p[:, :3], axis=1)
            # The Doppler in the XY plane, compensated with the sensor's planar velocity.
            v = p[:, 3] * xyz / xy + (float(m["lateral"]) * p[:, 0] + float(m["forward"]) * p[:, 1]) / xy
            d2 = ((p[:, None, :3] - p[None, :, :3]) ** 2).sum(-1)
            dv = np.abs(v[:, None] - v[None, :])
            yield (p[:, 4] > 0).astype(int), np.abs(v), d2, dv, origins.get(f)


def supported(d2, dv, radius, doppler):
    distinct = (d2 > 0) | (dv > 0)
    return ((d2 < radius * radius) & (dv < doppler) & distinct).any(1)


def score(data, rule):
    cm = np.zeros((2, 2))
    for label, speed, d2, dv, _ in data:
        pred = rule(speed, d2, dv).astype(int)
        for a in (0, 1):
            for b in (0, 1):
                cm[a, b] += ((label == a) & (pred == b)).sum()
    iou = [cm[k, k] / (cm[k].sum() + cm[:, k].sum() - cm[k, k]) for k in (0, 1)]
    return np.mean(iou), cm[1, 1] / cm[1].sum()


def main():
    d = sys.argv[1] if len(sys.argv) > 1 else "data/demo"
    splits = (sys.argv[2] if len(sys.argv) > 2 else "train,val").split(",")
    data = list(frames(d, splits))
    print(f"{d}, splits {', '.join(splits)}: {len(data)} frames; threshold {THRESHOLD} m/s on the true velocity\n")
    print("| rule | mIoU (split) | moving recall |\n|---|---|---|")
    miou, rec = score(data, lambda s, d2, dv: s > THRESHOLD)
    print(f"| threshold | {miou:.3f} | {rec:.3f} |")
    best = None
    for r in RADII:
        for w in DOPPLERS:
            miou, rec = score(data, lambda s, d2, dv: (s > THRESHOLD) & supported(d2, dv, r, w))
            print(f"| threshold, unsupported static ({r} m, {w} m/s) | {miou:.3f} | {rec:.3f} |")
            best = max(best or (miou, r, w), (miou, r, w))
    print(f"\nbest: {best[1]} m, {best[2]} m/s (mIoU {best[0]:.3f})\n")
    counts = {}
    for _, speed, d2, dv, origins in data:
        if origins is None or len(origins) != len(speed):
            continue
        alone = ~supported(d2, dv, best[1], best[2])
        for o, s, a in zip(origins, speed, alone):
            if s > THRESHOLD:
                c = counts.setdefault(o, [0, 0])
                c[0] += 1
                c[1] += a
    print(f"| origin, past the threshold | points | without support at {best[1]} m, {best[2]} m/s |\n|---|---|---|")
    for o, (n, a) in sorted(counts.items()):
        print(f"| {ORIGINS.get(o, o)} | {n} | {a / n:.3f} |")


if __name__ == "__main__":
    main()
