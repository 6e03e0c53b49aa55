"""The table of scripts/mos_heads.sh: for each MOS head, mean ± std over its runs (named
<run>-mos-<head>-seed<seed>) of the test split's mIoU (confusion and per frame), the moving
recall and the errors by origin; the threshold rows (the same in every run: one ego-motion)
from the first run.
    python3 scripts/mos_heads_table.py RUN...
"""

import json
import re
import statistics
import sys

STATIC = ["world", "slow", "ghost", "clutter", "spurious"]


def cells(mos, origins):
    """The columns of one row: split mIoU, frame mIoU, moving recall, then the error shares."""
    out = [mos["iou_confusion"]["mean"], mos["iou_per_frame"]["mean"], mos["accuracy"]["moving"]]
    for o in STATIC:
        c = origins["false_moving"].get(o, {"points": 0, "wrong": 0})
        out.append(c["wrong"] / c["points"] if c["points"] else float("nan"))
    for k in ("movers_below", "movers_above"):
        c = origins[k]
        out.append(c["wrong"] / c["points"] if c["points"] else float("nan"))
    return out


def row(results, method_id):
    mos = next(r for r in results["mos"] if r["id"] == method_id)
    origins = next(r for r in results.get("origins") or [] if r["id"] == method_id)
    return cells(mos, origins)


def show(values):
    values = [v for v in values if v == v]
    if not values:
        return "-"
    if len(values) == 1:
        return f"{values[0]:.3f}"
    return f"{statistics.mean(values):.3f} ± {statistics.stdev(values):.3f}"


def main(runs):
    by_head = {}
    first = None
    for run in runs:
        results = json.load(open(f"{run}/results.json"))
        first = first or results
        head = re.search(r"-mos-([a-z]+)-seed\d+$", run).group(1)
        by_head.setdefault(head, []).append(row(results, "learned-mos"))
    heads = ["split mIoU", "frame mIoU", "moving recall"] + [f"{o} called moving" for o in STATIC]
    heads += ["movers missed, |v'| ≤ τ", "movers missed, |v'| > τ"]
    print(f"| MOS ({first['mos_pairs']} test pairs) | " + " | ".join(heads) + " |")
    print("|---|" + "---|" * len(heads))
    for head, rows in by_head.items():
        columns = list(zip(*rows))
        seeds = f"{len(rows)} seed{'s' if len(rows) > 1 else ''}"
        print(f"| learned, {head} head ({seeds}) | " + " | ".join(show(c) for c in columns) + " |")
    for name, method_id in [("threshold, the pass's speed", "threshold-pass"), ("threshold, the true velocity", "threshold-true-velocity")]:
        print(f"| {name} | " + " | ".join(show([c]) for c in row(first, method_id)) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
