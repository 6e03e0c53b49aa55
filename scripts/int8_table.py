#!/usr/bin/env python3
"""docs/results/int8.md (scripts/int8_check.sh): per run and frame category, each learned
row's EVE MAE and MOS mIoU in float32 and in int8, and whether int8 keeps within the limits
(EVE MAE at most 2 % above float32's; mIoU, over the split's confusion and per frame, at
most 0.005 below).

    python3 scripts/int8_table.py RUN F32_RESULTS INT8_RESULTS [RUN F32 INT8 ...]
"""
import json
import sys
from pathlib import Path

from adapt_table import machine
from hard_table import sections

GEOMETRIC = ("ransac", "threshold", "cluster", "floor", "icp", "all-static")


def learned(rows):
    return {r["id"]: r for r in rows if not r["id"].startswith(GEOMETRIC)}


def main():
    args = sys.argv[1:]
    if not args or len(args) % 3:
        raise SystemExit(__doc__)
    print("# int8 against float32\n")
    print(f"Written by `scripts/int8_check.sh` ({machine()}). Each run evaluated on its test split with")
    print("`precision=f32` and `precision=int8` (the Linear layers' products in int8: weights per output")
    print("channel, inputs per call, FBGEMM): on its own test split, where MOS takes the compensation pass's")
    print("float32 ego speeds of training, and on the benchmark sequences it never saw (`RUN on SEQUENCE`),")
    print("where the compensation pass ran in the same precision. Limits: EVE MAE at most +2 %, MOS mIoU at")
    print("most −0.005.\n")
    print("| run | frames | row | f32 | int8 | change | within the limit |")
    print("|---|---|---|---|---|---|---|")
    worst = []
    for i in range(0, len(args), 3):
        run, f32, int8 = args[i], json.loads(Path(args[i + 1]).read_text()), json.loads(Path(args[i + 2]).read_text())
        q = dict(sections(int8))
        for cat, sec in sections(f32):
            other = q.get(cat)
            if other is None:
                continue
            eve_q, mos_q = learned(other["eve"]), learned(other["mos"])
            for rid, r in learned(sec["eve"]).items():
                if rid not in eve_q or r.get("mae") is None:
                    continue
                a, b = r["mae"], eve_q[rid]["mae"]
                ok = b <= a * 1.02
                worst.append(ok)
                print(f"| {run} | {cat} | EVE `{rid}` MAE (m/s) | {a:.4f} | {b:.4f} | {100 * (b - a) / a:+.1f} % | "
                      f"{'yes' if ok else '**no**'} |")
            for rid, r in learned(sec["mos"]).items():
                if rid not in mos_q:
                    continue
                for key, label in (("iou_confusion", "split"), ("iou_per_frame", "frame")):
                    a, b = r[key]["mean"], mos_q[rid][key]["mean"]
                    ok = b >= a - 0.005
                    worst.append(ok)
                    print(f"| {run} | {cat} | MOS `{rid}` mIoU ({label}) | {a:.4f} | {b:.4f} | {b - a:+.4f} | "
                          f"{'yes' if ok else '**no**'} |")
    print(f"\n{sum(worst)} of {len(worst)} rows within the limits.")
    print("\nCommand: `scripts/int8_check.sh` (RUN ... and SEQUENCES as its header says).")


if __name__ == "__main__":
    main()
