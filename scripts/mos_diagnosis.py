#!/usr/bin/env python3
"""The MOS diagnosis (scripts/mos_diagnosis.sh): why the learned MOS loses to a threshold on
its own input. Per run (variant x seed), from evaluate's per-frame rows
(results-frames-mos.csv, written beside results.json), the velocity pass's speeds
(velocity_pred/predictions.csv) and the dataset's own points and true motion:

- the tables' rows: learned MOS on the sampled points and on every point of the frame, the
  threshold with the pass's speed (the network's own input), propagated over clusters, and
  with the full-frame RANSAC's speed;
- per test frame, the learned moving recall against the threshold's on the same speed;
  the frames where it is lower by more than 0.2 ("missed frames"), and whether they are the
  frames whose pass speed is off by more than 0.3 m/s, whose movers are slow (most moving
  points with |v'| < 1 m/s under the true motion) or sparse (10 moving points or fewer).

    python3 scripts/mos_diagnosis.py checkpoints/mos-diagnosis 1 2
"""
import csv
import math
import sys
from pathlib import Path

VARIANTS = [
    ("paper", "x, y, z, v' (the paper's input)"),
    ("sanity", "v' alone (model.mos_velocity=compensated_only)"),
    ("evidence", "x, y, z, v' and the ego-motion's evidence (model.mos_evidence=true)"),
]
ROWS = [
    ("learned-mos", "learned, the N sampled points"),
    ("learned-mos-full-frame", "learned, every point of the frame"),
    ("threshold-pass", "abs(v') > 0.6 m/s, the pass's speed (the network's input)"),
    ("threshold-pass-propagated", "same, propagated over clusters"),
    ("threshold-ransac-full", "abs(v') > 0.6 m/s, full-frame RANSAC's speed"),
    ("threshold-true-velocity", "abs(v') > 0.6 m/s, the true velocity"),
]
MISSED = 0.2
WRONG_SPEED = 0.3
SLOW = 1.0
SPARSE = 10


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def mean(xs):
    xs = [x for x in xs if x is not None and not math.isnan(x)]
    return sum(xs) / len(xs) if xs else float("nan")


def cell(xs, d=3):
    xs = [x for x in xs if not math.isnan(x)]
    if not xs:
        return "-"
    m = sum(xs) / len(xs)
    if len(xs) == 1:
        return f"{m:.{d}f}"
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1))
    return f"{m:.{d}f} ± {sd:.{d}f}"


def frame_iou(r):
    """The reference's per-frame mIoU from the counts (1 for a class absent from both)."""
    n, moving, labelled, tp = (int(r[k]) for k in ("points", "moving", "labelled_moving", "true_moving"))
    fp, fn = labelled - tp, moving - tp
    tn = n - tp - fp - fn
    iou = lambda t, f1, f2: 1.0 if t + f1 + f2 == 0 else t / (t + f1 + f2)
    return (iou(tp, fp, fn) + iou(tn, fn, fp)) / 2


def recall(r):
    moving = int(r["moving"])
    return int(r["true_moving"]) / moving if moving else float("nan")


def slow_share(data, frame, motion):
    """The share of a frame's moving points with |v'| < SLOW under the true planar motion."""
    fwd, lat = motion[frame]
    slow = total = 0
    for line in (data / "points" / f"{frame:06d}.xyz").read_text().split("\n"):
        p = line.split()
        if len(p) < 5 or p[4] != "1":
            continue
        x, y, z, v = map(float, p[:4])
        xy = math.hypot(x, y)
        if xy < 1e-3:
            continue
        v_xy = v * math.sqrt(xy * xy + z * z) / xy
        total += 1
        slow += abs(v_xy + (fwd * y + lat * x) / xy) < SLOW
    return slow / total if total else float("nan")


def run_stats(run, data, motion):
    rows = read_csv(run / "results-frames-mos.csv")
    by = {}
    for r in rows:
        by.setdefault(r["method"], {})[int(r["frame"])] = r
    speeds = {int(r["frame"]): abs(float(r["predicted_speed"]) - float(r["true_speed"]))
              for r in read_csv(run / "velocity_pred" / "predictions.csv")}
    out = {"miou": {m: mean([frame_iou(r) for r in by.get(m, {}).values()]) for m, _ in ROWS}}
    learned, threshold = by.get("learned-mos", {}), by.get("threshold-pass", {})
    frames = sorted(f for f in learned if f in threshold and int(learned[f]["moving"]) > 0)
    gap = {f: recall(threshold[f]) - recall(learned[f]) for f in frames}
    missed = [f for f in frames if gap[f] > MISSED]
    wrong = {f for f in frames if speeds.get(f, 0.0) > WRONG_SPEED}
    slow = {f for f in frames if slow_share(data, f, motion) > 0.5}
    sparse = {f for f in frames if int(learned[f]["moving"]) <= SPARSE}
    out["sparse"] = len(sparse)
    out["recall"] = (mean([recall(learned[f]) for f in frames]), mean([recall(threshold[f]) for f in frames]))
    out["sparse_recall"] = [mean([recall(by[m][f]) for f in frames if f in sparse]) for m in ("learned-mos", "threshold-pass")]
    out["other_recall"] = [mean([recall(by[m][f]) for f in frames if f not in sparse]) for m in ("learned-mos", "threshold-pass")]
    # Frames without a mover: a single point labelled moving makes their moving IoU 0.
    still = [f for f in learned if int(learned[f]["moving"]) == 0 and f in threshold]
    flagged = lambda rows: len([f for f in still if int(rows[f]["labelled_moving"]) > 0])
    out["still"] = (len(still), flagged(learned), flagged(threshold))
    out["frames"], out["missed"] = len(frames), len(missed)
    share = lambda group, among: len([f for f in among if f in group]) / len(among) if among else float("nan")
    others = [f for f in frames if f not in missed]
    out["causes"] = {
        name: (share(group, missed), share(group, others))
        for name, group in [("pass speed off by > 0.3 m/s", wrong), ("slow movers", slow), ("sparse movers", sparse)]
    }
    return out


def main():
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    out, seeds = Path(sys.argv[1]), sys.argv[2:]
    data = out / "data" / "road"
    motion = {int(r["frame"]): (float(r["forward"]), float(r["lateral"])) for r in read_csv(data / "motion.csv")}
    stats = {(v, s): run_stats(out / "runs" / f"{v}-seed{s}", data, motion) for v, _ in VARIANTS for s in seeds}
    print(f"\n### The MOS test split, mIoU (frame), mean ± std over {len(seeds)} training seeds\n")
    print("| MOS trained on | " + " | ".join(name for _, name in ROWS) + " |")
    print("|---|" + "---|" * len(ROWS))
    for v, vname in VARIANTS:
        cells = [cell([stats[(v, s)]["miou"][m] for s in seeds]) for m, _ in ROWS]
        print(f"| {vname} | " + " | ".join(cells) + " |")
    print(f"\n### Per frame: the learned moving recall against the threshold's on the same speed\n")
    print("| MOS trained on | frames with movers | learned recall | threshold recall | missed frames (recall lower by > 0.2) |"
          + "".join(f" {c}: missed / other frames |" for c in stats[(VARIANTS[0][0], seeds[0])]["causes"]))
    print("|---|---|---|---|---|" + "---|" * len(stats[(VARIANTS[0][0], seeds[0])]["causes"]))
    for v, vname in VARIANTS:
        st = [stats[(v, s)] for s in seeds]
        causes = [
            f" {cell([x['causes'][c][0] for x in st], 2)} / {cell([x['causes'][c][1] for x in st], 2)} |"
            for c in st[0]["causes"]
        ]
        print(
            f"| {vname} | {cell([x['frames'] for x in st], 0)} | {cell([x['recall'][0] for x in st])} | "
            f"{cell([x['recall'][1] for x in st])} | {cell([x['missed'] for x in st], 1)} |" + "".join(causes)
        )
    print(f"\n### Where the recall is lost, and what the threshold pays for its recall\n")
    print("| MOS trained on | frames with ≤ 10 moving points | their recall: learned / threshold | other frames' recall: learned / threshold | frames without movers | of them with a point labelled moving: learned / threshold |")
    print("|---|---|---|---|---|---|")
    for v, vname in VARIANTS:
        st = [stats[(v, s)] for s in seeds]
        print(
            f"| {vname} | {cell([x['sparse'] for x in st], 0)} | "
            f"{cell([x['sparse_recall'][0] for x in st])} / {cell([x['sparse_recall'][1] for x in st])} | "
            f"{cell([x['other_recall'][0] for x in st])} / {cell([x['other_recall'][1] for x in st])} | "
            f"{cell([x['still'][0] for x in st], 0)} | {cell([x['still'][1] for x in st], 1)} / {cell([x['still'][2] for x in st], 1)} |"
        )


if __name__ == "__main__":
    main()
