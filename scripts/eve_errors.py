#!/usr/bin/env python3
"""The learned EVE error of a run, by frame category, by true speed and by moving share:
what explains where the learned model loses. Reads the run's velocity pass
(velocity_pred/predictions.csv) and the dataset's frames.csv and point files.

    python3 scripts/eve_errors.py checkpoints/demo data/demo [--split test]
"""
import argparse
import csv
import statistics
from collections import defaultdict
from pathlib import Path


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("run", type=Path)
    ap.add_argument("data", type=Path)
    ap.add_argument("--split", default="test")
    a = ap.parse_args()
    cats = {int(r["frame"]): r for r in csv.DictReader(open(a.data / "frames.csv"))}
    rows = [r for r in csv.DictReader(open(a.run / "velocity_pred" / "predictions.csv")) if r["split"] == a.split]
    if not rows:
        raise SystemExit(f"{a.run}: no {a.split} frames in velocity_pred/predictions.csv")

    def moving_share(frame):
        lines = (a.data / "points" / f"{frame:06d}.xyz").read_text().split("\n")
        labels = [l.split()[4] for l in lines if l.strip()]
        return sum(x != "0" for x in labels) / max(len(labels), 1)

    groups = defaultdict(list)
    for r in rows:
        f = int(r["frame"])
        err = abs(float(r["predicted_speed"]) - float(r["true_speed"]))
        speed = float(r["true_speed"])
        groups[("category", cats[f]["category"])].append(err)
        groups[("true speed", f"{int(speed // 4) * 4}-{int(speed // 4) * 4 + 4} m/s")].append(err)
        share = moving_share(f)
        groups[("moving share", f"{int(share * 5) * 20}-{int(share * 5) * 20 + 20} %")].append(err)
    # Bias: the mean signed error per true-speed bin shows regression towards the mean speed.
    bias = defaultdict(list)
    for r in rows:
        speed = float(r["true_speed"])
        bias[f"{int(speed // 4) * 4}-{int(speed // 4) * 4 + 4} m/s"].append(float(r["predicted_speed"]) - speed)
    print(f"learned EVE |error| on the {a.split} split of {a.run} ({len(rows)} frames)\n")
    print("| by | group | frames | MAE (m/s) | median |error| | mean signed error |")
    print("|---|---|---|---|---|---|")
    for (by, g), errs in sorted(groups.items()):
        signed = statistics.mean(bias[g]) if by == "true speed" else float("nan")
        s = f"{signed:+.3f}" if by == "true speed" else ""
        print(f"| {by} | {g} | {len(errs)} | {statistics.mean(errs):.3f} | {statistics.median(errs):.3f} | {s} |")


if __name__ == "__main__":
    main()
