#!/usr/bin/env python3
"""The MOS benchmark's tables (scripts/mos_benchmark.sh): per sequence (and across
sequences), per frame category, each MOS method's mIoU (frame), moving IoU (frame) and
moving recall, mean ± std over the training seeds; then, per table, the three targets:
the learned model's mIoU over the split against the threshold with the true velocity
(+0.02, in every category with at least 10 pairs), its moving recall against that
threshold's (at least 0.95 of it), and, over the whole test split, its false moving calls
on multipath ghosts (at most half the threshold's). The
"no point moving" row is the floor of the per-frame mean: a frame without movers scores 1
when nothing is labelled moving, so the mIoU over the split (confusion) is given too.

    python3 scripts/mos_table.py checkpoints/mos-bench paper 1 2
    python3 scripts/mos_table.py checkpoints/mos-bench evidence 1 2
"""
import json
import statistics
import sys
from pathlib import Path

from hard_table import cell, sections

LEARNED = "learned-mos"
# The rows compared, by `results.json` id: the network on its N sampled points, on every
# point of the frame, then every geometric rule.
METHODS = [
    LEARNED,
    "learned-mos-full-frame",
    "threshold-pass",
    "threshold-pass-propagated",
    "threshold-pass-supported",
    "threshold-pass-planar",
    "threshold-ransac-paper",
    "threshold-ransac-full",
    "threshold-ransac-full-planar",
    "icp-residual",
    "threshold-true-velocity",
    "all-static",
]
GEOMETRIC = METHODS[2:-1]
# What each variant of mos_benchmark.sh gives the network.
LABELS = {
    "paper": "x, y, z, v' (the paper's input)",
    "evidence": "x, y, z, v' and the ego-motion's evidence (model.mos_evidence=true)",
    "split": "x, y, z, v', the best epoch by the validation split's mIoU (train.mos_selection=split)",
    "evidence-split": "x, y, z, v' and the ego-motion's evidence, the best epoch by the validation split's mIoU",
    "weight-split": "x, y, z, v', the ego-motion's evidence and the head's static weights (model.mos_static_weight=true), "
    "the best epoch by the validation split's mIoU",
    "residual": "the same with the residual head (model.mos_head=residual): the threshold's logit plus a learned "
    "correction, epoch 0 (the threshold) kept unless an epoch beats it on validation",
    "support": "the same with the points' support (model.mos_support=true): the residual head starts from the "
    "threshold that calls an unsupported point static",
}
# The targets' categories: those with at least this many MOS pairs.
MIN_PAIRS = 10


def miou(row):
    return row["iou_per_frame"]["mean"]


def recall(row):
    return row["accuracy"]["moving"]


def mean(values):
    values = [v for v in values if v is not None]
    return statistics.mean(values) if values else None


def table(title, files):
    runs = [json.loads(f.read_text()) for f in files if f.exists()]
    missing = [str(f) for f in files if not f.exists()]
    print(f"\n#### {title}\n")
    if missing:
        print(f"Missing: {', '.join(missing)}.\n")
    if not runs:
        return []
    print(f"{len(runs)} training seeds; mean ± std over them.\n")
    print("| frames | pairs | method | mIoU (frame) | moving IoU (frame) | mIoU (split) | moving recall |")
    print("|---|---|---|---|---|---|---|")
    checks = []
    for name, first in sections(runs[0]):
        per_run = [dict(sections(r)).get(name) for r in runs]
        by_id = {}
        for method in METHODS:
            rows = [next((m for m in p["mos"] if m["id"] == method), None) for p in per_run if p]
            rows = [r for r in rows if r]
            if not rows:
                continue
            by_id[method] = rows
            print(
                f"| {name} | {first['mos_pairs']} | {rows[0]['method']} | {cell([miou(r) for r in rows])} | "
                f"{cell([r['iou_per_frame']['moving'] for r in rows])} | "
                f"{cell([r['iou_confusion']['mean'] for r in rows])} | {cell([recall(r) for r in rows])} |"
            )
        if LEARNED in by_id and first["mos_pairs"] > 0:
            checks.append((name, first["mos_pairs"], by_id))
    return checks


def split_miou(row):
    return row["iou_confusion"]["mean"]


def ghost_share(results, method):
    """The share of the split's multipath ghosts that `method` calls moving."""
    o = next((r for r in results.get("origins") or [] if r["id"] == method), None)
    c = (o or {}).get("false_moving", {}).get("ghost")
    return c["wrong"] / c["points"] if c and c["points"] else None


def verdicts(title, checks, runs):
    """The targets per category with at least MIN_PAIRS pairs, on the seeds' means."""
    out = []
    truth_id = "threshold-true-velocity"
    for name, pairs, by_id in checks:
        if pairs < MIN_PAIRS or truth_id not in by_id:
            continue
        learned = mean([split_miou(r) for r in by_id[LEARNED]])
        geo = {m: mean([split_miou(r) for r in by_id[m]]) for m in GEOMETRIC if m in by_id}
        best = max(geo, key=geo.get)
        truth = geo[truth_id]
        lr = mean([recall(r) for r in by_id[LEARNED]])
        tr = mean([recall(r) for r in by_id[truth_id]])
        ghosts = "-"
        if name == "all":
            lg = mean([ghost_share(r, LEARNED) for r in runs])
            tg = mean([ghost_share(r, truth_id) for r in runs])
            if lg is not None and tg:
                ghosts = f"{lg:.3f} / {tg:.3f} {'met' if lg <= tg / 2 else 'missed'}"
        out.append(
            f"| {title} | {name} | {pairs} | {learned:.3f} | {by_id[best][0]['method']}: {geo[best]:.3f} | "
            f"{truth:.3f} | {learned - truth:+.3f} {'met' if learned >= truth + 0.02 else 'missed'} | "
            f"{lr:.3f} / {tr:.3f} {'met' if lr >= 0.95 * tr else 'missed'} | {ghosts} |"
        )
    return out


def main():
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    out, variant, seeds = Path(sys.argv[1]), sys.argv[2], sys.argv[3:]
    # As mos_benchmark.sh names the runs.
    run = lambda seq, s: out / "runs" / (f"{seq}-seed{s}" if variant == "paper" else f"{seq}-{variant}-seed{s}")
    print(f"\n### MOS trained on {LABELS.get(variant, variant)}\n")
    lines = []
    tables = [(name, f"{name}, trained and tested on it", [run(name, s) / "results.json" for s in seeds])
              for name in ["road-a", "road-b", "water"]]
    tables += [(f"{a} → {b}", f"trained on {a}, tested on {b}", [run(a, s) / f"results-{b}.json" for s in seeds])
               for a, b in [("road-a", "road-b"), ("road-b", "road-a")]]
    for short, title, files in tables:
        runs = [json.loads(f.read_text()) for f in files if f.exists()]
        lines += verdicts(short, table(title, files), runs)
    print(f"\n#### The targets, on the seeds' means (categories with at least {MIN_PAIRS} pairs; mIoU over the split)\n")
    print(
        "| sequence | frames | pairs | learned | best geometric row | threshold, true velocity | "
        "learned − true-velocity threshold (target ≥ +0.02) | moving recall, learned / true-velocity threshold "
        "(target ≥ 0.95×) | ghosts called moving, learned / true-velocity threshold (target ≤ ½) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
