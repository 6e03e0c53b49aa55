#!/usr/bin/env python3
"""One table of several runs' evaluations (results.json), overall and per frame category:
EVE MAE and prec@0.3, MOS mIoU (frame) and moving IoU, every method, mean ± std over the
runs (the seeds of a study). The README's hard-benchmark table.

    python3 scripts/hard_table.py checkpoints/long/full/seed-1 checkpoints/long/full/seed-2
"""
import json
import statistics
import sys
from pathlib import Path


def cell(values, digits=3):
    """mean ± std of the values given (None left out), or the one value, or "-"."""
    values = [v for v in values if v is not None]
    if not values:
        return "-"
    if len(values) < 2:
        return f"{values[0]:.{digits}f}"
    return f"{statistics.mean(values):.{digits}f} ± {statistics.stdev(values):.{digits}f}"


def sections(r):
    yield "all", r
    for c in r.get("categories", []):
        yield c["category"], c


def main():
    runs = [json.loads((Path(p) / "results.json").read_text()) for p in sys.argv[1:]]
    if not runs:
        raise SystemExit(__doc__)
    print(f"{len(runs)} runs; mean ± std over them\n")
    print("| frames | method | EVE pairs | EVE MAE (m/s) | EVE prec@0.3 | MOS pairs | MOS mIoU | MOS IoU moving |")
    print("|---|---|---|---|---|---|---|---|")
    for name, first in sections(runs[0]):
        per_run = [dict(sections(r))[name] for r in runs]
        for i, row in enumerate(first["eve"]):
            eve = [p["eve"][i] for p in per_run]
            line = f"| {name} | {row['method']} | {first['eve_pairs']} | {cell([e['mae'] for e in eve])} | {cell([e['precision_0_3'] for e in eve])} |"
            mos_name = {
                "RadarMOSEVE (learned)": "RadarMOSEVE (learned)",
                "RANSAC, paper protocol (Kellner 2013)": "RANSAC speed (paper protocol)",
                "RANSAC, full frame": "RANSAC speed (full frame)",
            }
            match = [j for j, m in enumerate(first["mos"]) if mos_name.get(row["method"], "ICP") in m["method"]]
            if match:
                mos = [p["mos"][match[0]] for p in per_run]
                line += f" {first['mos_pairs']} | {cell([m['iou_per_frame']['mean'] for m in mos])} | {cell([m['iou_per_frame']['moving'] for m in mos])} |"
            else:
                line += " | | |"
            print(line)


if __name__ == "__main__":
    main()
