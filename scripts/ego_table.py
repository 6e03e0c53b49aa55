#!/usr/bin/env python3
"""The ego-motion benchmark's tables (scripts/ego_benchmark.sh): per sequence (and across
sequences and domains), per frame category, each EVE method's MAE, prec@0.5, the share of
frames within 1σ and 2σ and of confidently wrong frames (off by > 0.3 m/s and > 3σ), mean
± std over the training seeds. Then the learned selection's targets, run by run: σ's
coverage in every category of at least 20 frames, and across domains its MAE against the
better RANSAC row of the same evaluation.

    python3 scripts/ego_table.py checkpoints/ego-bench 1 2
"""
import json
import sys
from pathlib import Path

from hard_table import cell, sections

METHODS = [
    "RadarMOSEVE, Doppler-fit head (learned)",
    "Doppler-fit head, refitted on the full frame",
    "learned selection among consistent sets",
    "RANSAC, full frame",
    "RANSAC, paper protocol (Kellner 2013)",
]
SELECTION = METHODS[2]
RANSAC = METHODS[3:]
# σ's targets: the share of frames within 1σ and within 2σ, in every category with at
# least MIN_FRAMES frames; at most CONFIDENTLY_WRONG of them off by > 0.3 m/s and > 3σ;
# across domains an MAE within RANSAC_FACTOR of the better RANSAC row.
WITHIN_1_SIGMA = (0.60, 0.76)
WITHIN_2_SIGMA = (0.93, 0.98)
MIN_FRAMES = 20
CONFIDENTLY_WRONG = 0.01
RANSAC_FACTOR = 1.2


def method(section, name):
    return next((e for e in section["eve"] if e["method"].startswith(name)), None)


def table(title, files):
    runs = [json.loads(f.read_text()) for f in files]
    print(f"\n### {title}\n")
    print(f"{len(runs)} training seeds; mean ± std over them.\n")
    print("| frames | pairs | method | MAE (m/s) | prec@0.5 | within 1σ | within 2σ | confidently wrong |")
    print("|---|---|---|---|---|---|---|---|")
    for name, first in sections(runs[0]):
        per_run = [dict(sections(r)).get(name) for r in runs]
        for m in METHODS:
            rows = [method(p, m) for p in per_run if p]
            rows = [r for r in rows if r]
            if not rows:
                continue
            cal = [r.get("calibration") or {} for r in rows]
            print(
                f"| {name} | {first['eve_pairs']} | {m} | {cell([r['mae'] for r in rows])} | "
                f"{cell([r['precision_0_5'] for r in rows])} | {cell([c.get('within_1_sigma') for c in cal], 2)} | "
                f"{cell([c.get('within_2_sigma') for c in cal], 2)} | {cell([c.get('confidently_wrong') for c in cal])} |"
            )


def checks(out, seeds, evaluations):
    """One row per run, test sequence and category of at least MIN_FRAMES frames: the
    selection's coverage and confidently wrong share, and across domains ("all" only) its
    MAE over the better RANSAC row's, each with whether it meets its target."""
    print("\n### The learned selection's targets, run by run\n")
    print(
        f"Within 1σ {WITHIN_1_SIGMA[0]:.2f}–{WITHIN_1_SIGMA[1]:.2f} and within 2σ "
        f"{WITHIN_2_SIGMA[0]:.2f}–{WITHIN_2_SIGMA[1]:.2f} in every category of at least {MIN_FRAMES} "
        f"frames; confidently wrong ≤ {CONFIDENTLY_WRONG:.2f}; across domains, MAE ≤ {RANSAC_FACTOR}× "
        "the better RANSAC row of the same evaluation.\n"
    )
    print("| trained on | seed | tested on | frames | pairs | within 1σ | within 2σ | confidently wrong | MAE / better RANSAC | met |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    inside = lambda v, band: band[0] <= v <= band[1]
    for trained, tested, file in evaluations:
        for seed in seeds:
            r = json.loads((out / "runs" / f"{trained}-seed{seed}" / file).read_text())
            for name, section in sections(r):
                row = method(section, SELECTION)
                if row is None or section["eve_pairs"] < MIN_FRAMES:
                    continue
                cal = row.get("calibration") or {}
                one, two, wrong = cal.get("within_1_sigma"), cal.get("within_2_sigma"), cal.get("confidently_wrong")
                met = [one is not None and inside(one, WITHIN_1_SIGMA), two is not None and inside(two, WITHIN_2_SIGMA),
                       wrong is not None and wrong <= CONFIDENTLY_WRONG]
                ratio = "-"
                # Across domains: the kind of scene (before the dash) differs, road and water.
                if name == "all" and trained.split("-")[0] != tested.split("-")[0]:
                    best = min(m["mae"] for m in (method(section, n) for n in RANSAC) if m)
                    ratio = f"{row['mae']:.3f} / {best:.3f} = {row['mae'] / best:.2f}"
                    met.append(row["mae"] <= RANSAC_FACTOR * best)
                fmt = lambda v, d: "-" if v is None else f"{v:.{d}f}"
                print(
                    f"| {trained} | {seed} | {tested} | {name} | {section['eve_pairs']} | {fmt(one, 2)} | {fmt(two, 2)} | "
                    f"{fmt(wrong, 3)} | {ratio} | {'yes' if all(met) else 'no'} |"
                )


def main():
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    out, seeds = Path(sys.argv[1]), sys.argv[2:]
    evaluations = [(name, name, "results.json") for name in ["road-a", "road-b", "water"]]
    evaluations += [(a, b, f"results-{b}.json") for a, b in [("road-a", "road-b"), ("road-b", "road-a")]]
    evaluations += [(a, "water", "results-water.json") for a in ["road-a", "road-b"]]
    for trained, tested, file in evaluations:
        title = f"{trained}, trained and tested on it" if trained == tested else f"trained on {trained}, tested on {tested}"
        table(title, [out / "runs" / f"{trained}-seed{s}" / file for s in seeds])
    checks(out, seeds, evaluations)


if __name__ == "__main__":
    main()
