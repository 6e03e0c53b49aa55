#!/usr/bin/env python3
"""The domain-shift benchmark's tables (scripts/adapt_benchmark.sh): per target and frame
category, the deployed ego estimate's MAE and MOS's mIoU (over the split's confusion, and
per frame) and moving recall, for the source only, adapted (and each ablation run) and
supervised-on-target runs
(mean ± std over the seeds) beside the geometric rows; then the issue's checks.

    python3 scripts/adapt_table.py checkpoints/adapt-bench checkpoints/deploy 1 2
"""
import datetime
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

from hard_table import cell, sections

TARGETS = {
    "dense": "the dense long-range imaging-radar profile (synth --sensor tj4d), hard road, seed 8181, 600 frames",
    "water": "hard water, seed 7171, 800 frames",
    "road2": "a second hard road seed, 9191, 800 frames",
}
# (run name's variant, row) of `adapt`'s ablations (scripts/adapt_benchmark.sh's VARIANTS),
# each shown where it was run.
ABLATIONS = [
    ("adapted-one-frame", "adapted, clusters of one frame (--cluster-frames 1)"),
    ("adapted-hard", "adapted, pseudo-labels only, no mean teacher"),
]
# (row, EVE id, MOS id) of the geometric rows: each evaluation of a target has them, over
# the same frames, with RANSAC's hypotheses drawn from the run's seed; the table gives
# their mean ± std over every evaluation of the target.
GEOMETRIC = [
    ("RANSAC, paper protocol + threshold", "ransac-paper", "threshold-ransac-paper"),
    ("RANSAC, full frame + threshold", "ransac-full", "threshold-ransac-full"),
    ("threshold with the true velocity", None, "threshold-true-velocity"),
]


def find(rows, wanted):
    return next((r for r in rows if r["id"] == wanted), None) if wanted else None


def measures(section, eve_id, mos_id):
    """EVE MAE, MOS split mIoU, frame mIoU, moving recall of one section (None where absent)."""
    eve, mos = find(section["eve"], eve_id), find(section["mos"], mos_id)
    return (
        eve["mae"] if eve else None,
        mos["iou_confusion"]["mean"] if mos else None,
        mos["iou_per_frame"]["mean"] if mos else None,
        mos["accuracy"]["moving"] if mos else None,
    )


def mean_of(values):
    values = [v for v in values if v is not None]
    return sum(values) / len(values) if values else None


def load(path):
    return json.loads(path.read_text()) if path.is_file() else None


def machine():
    cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
    flags = next((l.split(":", 1)[1].split() for l in open("/proc/cpuinfo") if l.startswith("flags")), [])
    wide = [f for f in flags if f.startswith(("avx512", "amx")) or f in ("avx2",)]
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    # BUILT_AT: the commit a copied BIN was built at, where the checkout has moved on since.
    built = os.environ.get("BUILT_AT", commit)
    at = f"commit {commit}" if built == commit else f"the binary of commit {built}, the tables of {commit}"
    return f"{at}, {cpu} ({', '.join(wide) or 'no AVX'}), {platform.system()}, {datetime.date.today()}"


def main():
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    out, source, seeds = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3:]
    print("# The domain shift, and `adapt`\n")
    print(f"Written by `scripts/adapt_benchmark.sh` ({machine()}). The source is `{source}` (the demo's")
    print("deployed system, trained on the demo road by `make demo`). Each target's labels and ego speeds")
    print("are withheld from `adapt`, which sees only its points; they score its test split here.")
    print(f"Adapted and supervised rows: mean ± std over seeds {', '.join(seeds)}. EVE: the deployed")
    print("estimate's MAE (m/s). MOS: the mIoU over the split's confusion matrix, the per-frame mean")
    print("(the paper's), and the recall of moving points. The geometric rows: mean ± std over every")
    print("evaluation of the target (RANSAC draws its hypotheses from each run's seed).\n")
    checks = []
    for name, what in TARGETS.items():
        src = load(source / f"results-{name}.json")
        if src is None:
            continue
        def found(paths):
            return [r for r in map(load, paths) if r]

        adapted = found(out / "runs" / f"{name}-adapted-seed{s}" / f"results-{name}.json" for s in seeds)
        ablations = [(label, found(out / "runs" / f"{name}-{variant}-seed{s}" / f"results-{name}.json" for s in seeds))
                     for variant, label in ABLATIONS]
        ablations = [(label, runs) for label, runs in ablations if runs]
        supervised = found(out / "runs" / f"{name}-supervised-seed{s}" / "results.json" for s in seeds)
        print(f"## {name}: {what}\n")
        for cat, sec in sections(src):
            def of(runs):
                return [dict(sections(r)).get(cat) for r in runs if dict(sections(r)).get(cat)]

            print(f"**{cat}** ({sec['eve_pairs']} EVE / {sec['mos_pairs']} MOS pairs)\n")
            print("| system | EVE MAE | mIoU (split) | mIoU (frame) | moving recall |")
            print("|---|---|---|---|---|")
            def seeds_of(runs):
                return f"{len(runs)} seed{'' if len(runs) == 1 else 's'}"

            rows = [("source only", [sec]), (f"adapted ({seeds_of(adapted)})", of(adapted))]
            rows += [(f"{label} ({seeds_of(runs)})", of(runs)) for label, runs in ablations]
            rows += [(f"supervised on the target ({seeds_of(supervised)})", of(supervised))]
            got = {}
            for label, secs in rows:
                values = [measures(s, "selection", "learned-mos") for s in secs]
                got[label.split(" (")[0]] = values
                print(f"| **{label}** | " + " | ".join(cell([v[k] for v in values]) for k in range(4)) + " |")
            geo = {}
            every = [sec] + of(adapted) + [x for _, runs in ablations for x in of(runs)] + of(supervised)
            for label, eve_id, mos_id in GEOMETRIC:
                values = [measures(s, eve_id, mos_id) for s in every]
                geo[label] = [mean_of([v[k] for v in values]) for k in range(4)]
                print(f"| {label} | " + " | ".join(cell([v[k] for v in values]) for k in range(4)) + " |")
            print()
            checks.append((name, cat, got, geo))
    print("## The targets\n")
    print("The best geometric row is the better RANSAC + threshold row (the threshold with the true velocity is an")
    print("oracle and is left out of it); the better RANSAC row is the lower of the two RANSAC MAEs.\n")
    print("| target | category | adapted split mIoU ≥ max(source, best geometric) + 0.02 | within 0.05 of supervised | "
          "adapted EVE ≤ source | adapted EVE ≤ 1.2 × better RANSAC |")
    print("|---|---|---|---|---|---|")

    mean = mean_of
    for name, cat, got, geo in checks:
        a = [mean([v[k] for v in got["adapted"]]) for k in range(2)]
        s = [mean([v[k] for v in got["source only"]]) for k in range(2)]
        sup = mean([v[1] for v in got["supervised on the target"]])
        best_geo = max((g[1] for g in geo.values() if g[1] is not None and g is not geo["threshold with the true velocity"]),
                       default=None)
        ransac = min((g[0] for g in geo.values() if g[0] is not None), default=None)

        def verdict(ok, text):
            return "-" if ok is None else f"{'yes' if ok else 'no'} ({text})"

        def fmt(x):
            return "-" if x is None else f"{x:.3f}"

        bar = None if None in (a[1], s[1], best_geo) else max(s[1], best_geo) + 0.02
        print(f"| {name} | {cat} | "
              + verdict(None if bar is None else a[1] >= bar, f"{fmt(a[1])} vs {fmt(bar)}") + " | "
              + verdict(None if None in (a[1], sup) else abs(sup - a[1]) <= 0.05, f"{fmt(a[1])} vs {fmt(sup)}") + " | "
              + verdict(None if None in (a[0], s[0]) else a[0] <= s[0], f"{fmt(a[0])} vs {fmt(s[0])}") + " | "
              + verdict(None if None in (a[0], ransac) else a[0] <= 1.2 * ransac, f"{fmt(a[0])} vs {fmt(ransac)}")
              + " |")
    real_frames(out, seeds)


def real_frames(out, seeds):
    """The box diagnostics of the real TJ4DRadSet frames (tj4d-boxes.md), and their targets."""
    path = out / "tj4d-boxes.md"
    if not path.is_file():
        return
    text = path.read_text()
    print("\n## The 41 real TJ4DRadSet frames\n")
    print("The source and each seed's adaptation to the frames themselves (`adapt --format tj4d")
    print("data.frame_interval=1`), each run's stream against the sample's KITTI boxes")
    print("(`scripts/tj4d_boxes.py`, boxes not grown). The boxes are used to score only.\n")
    print(text.replace("### ", "#### "))
    runs, name = {}, None
    for line in text.splitlines():
        if line.startswith("### "):
            name = line[4:].strip()
        # The three numbers are the last cells.
        cells = [c.strip().rstrip(" %") for c in line.strip().strip("|").split("|")]
        kind = "learned" if line.startswith("| learned MOS") else "threshold" if line.startswith("| abs(v')") else None
        if name and kind:
            runs.setdefault(name, {})[kind] = [float(c) for c in cells[-3:]]
    adapted = [runs[f"tj4d-adapted-seed{s}"]["learned"] for s in seeds if f"tj4d-adapted-seed{s}" in runs]
    if not adapted:
        return
    shares = [a[0] for a in adapted]
    threshold = [runs[f"tj4d-adapted-seed{s}"]["threshold"][2] for s in seeds if f"tj4d-adapted-seed{s}" in runs]
    print("| target | measured | met |")
    print("|---|---|---|")
    ratio = max(shares) / min(shares) if min(shares) > 0 else float("inf")
    print(f"| the seeds agree within 1.5× on the share called moving | {', '.join(f'{x:.2f} %' for x in shares)} "
          f"(ratio {ratio:.2f}) | {'yes' if ratio <= 1.5 else 'no'} |")
    found = [a[1] for a in adapted]
    print(f"| ≥ 90 % of the points of moving boxes called moving | {', '.join(f'{x:.1f} %' for x in found)} | "
          f"{'yes' if min(found) >= 90 else 'no'} |")
    outside = [a[2] for a in adapted]
    print(f"| the share outside every box ≤ the threshold's | {', '.join(f'{x:.1f} %' for x in outside)} against "
          f"{', '.join(f'{x:.1f} %' for x in threshold)} | {'yes' if all(o <= t for o, t in zip(outside, threshold)) else 'no'} |")


if __name__ == "__main__":
    main()
