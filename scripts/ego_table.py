#!/usr/bin/env python3
"""The ego-motion benchmark's tables (scripts/ego_benchmark.sh): per sequence (and across
sequences), per frame category, each EVE method's MAE, prec@0.5, the share of frames
within 1σ and 2σ and of confidently wrong frames (off by > 0.3 m/s and > 3σ), mean ± std
over the training seeds.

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


def table(title, files):
    runs = [json.loads(f.read_text()) for f in files]
    print(f"\n### {title}\n")
    print(f"{len(runs)} training seeds; mean ± std over them.\n")
    print("| frames | pairs | method | MAE (m/s) | prec@0.5 | within 1σ | within 2σ | confidently wrong |")
    print("|---|---|---|---|---|---|---|---|")
    for name, first in sections(runs[0]):
        per_run = [dict(sections(r)).get(name) for r in runs]
        for method in METHODS:
            rows = [next((e for e in p["eve"] if e["method"].startswith(method)), None) for p in per_run if p]
            rows = [r for r in rows if r]
            if not rows:
                continue
            cal = [r.get("calibration") or {} for r in rows]
            print(
                f"| {name} | {first['eve_pairs']} | {method} | {cell([r['mae'] for r in rows])} | "
                f"{cell([r['precision_0_5'] for r in rows])} | {cell([c.get('within_1_sigma') for c in cal], 2)} | "
                f"{cell([c.get('within_2_sigma') for c in cal], 2)} | {cell([c.get('confidently_wrong') for c in cal])} |"
            )


def main():
    if len(sys.argv) < 3:
        raise SystemExit(__doc__)
    out, seeds = Path(sys.argv[1]), sys.argv[2:]
    for name in ["road-a", "road-b", "water"]:
        table(f"{name}, trained and tested on it", [out / "runs" / f"{name}-seed{s}" / "results.json" for s in seeds])
    for a, b in [("road-a", "road-b"), ("road-b", "road-a")]:
        table(f"trained on {a}, tested on {b}", [out / "runs" / f"{a}-seed{s}" / f"results-{b}.json" for s in seeds])


if __name__ == "__main__":
    main()
