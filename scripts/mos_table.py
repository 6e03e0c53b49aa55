#!/usr/bin/env python3
"""The MOS benchmark's tables (scripts/mos_benchmark.sh): per sequence (and across
sequences), per frame category, each MOS method's mIoU (frame), moving IoU (frame) and
moving recall, mean ± std over the training seeds; then, per table, the issue's three
checks: the learned model against the best geometric row, against the threshold with the
true velocity, and its moving recall against the threshold's on its own input. The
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
}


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


def verdicts(title, checks):
    """The three targets per category, on the seeds' means."""
    out = []
    for name, pairs, by_id in checks:
        learned = mean([miou(r) for r in by_id[LEARNED]])
        geo = {m: mean([miou(r) for r in by_id[m]]) for m in GEOMETRIC if m in by_id}
        best = max(geo, key=geo.get)
        truth = geo.get("threshold-true-velocity")
        lr = mean([recall(r) for r in by_id[LEARNED]])
        tr = mean([recall(r) for r in by_id.get("threshold-pass", [])])
        floor = mean([miou(r) for r in by_id.get("all-static", [])])
        out.append(
            f"| {title} | {name} | {pairs} | {learned:.3f} | "
            + (f"{floor:.3f} | " if floor is not None else "- | ")
            + f"{by_id[best][0]['method']}: {geo[best]:.3f} | "
            f"{learned - geo[best]:+.3f} {'met' if learned >= geo[best] + 0.02 else 'missed'} | "
            + (f"{learned - truth:+.3f} {'met' if learned >= truth else 'missed'} | " if truth is not None else "- | ")
            + (f"{lr:.3f} / {tr:.3f} {'met' if lr >= tr - 0.05 else 'missed'} |" if tr is not None else "- |")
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
    for name in ["road-a", "road-b", "water"]:
        title = f"{name}, trained and tested on it"
        lines += verdicts(name, table(title, [run(name, s) / "results.json" for s in seeds]))
    for a, b in [("road-a", "road-b"), ("road-b", "road-a")]:
        title = f"trained on {a}, tested on {b}"
        files = [run(a, s) / f"results-{b}.json" for s in seeds]
        lines += verdicts(f"{a} → {b}", table(title, files))
    print("\n#### The targets, on the seeds' means\n")
    print(
        "| sequence | frames | pairs | learned mIoU | no point moving | best geometric row | learned − best (target ≥ +0.02) | "
        "learned − true-velocity threshold (target ≥ 0) | moving recall, learned / threshold on the pass's speed (target: ≥ threshold − 0.05) |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
