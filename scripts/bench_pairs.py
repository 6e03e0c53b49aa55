"""This project against the PyTorch reference computation, alternating run by run.

For each of --pairs rounds and each row (EVE and MOS training steps at batch 4, EVE + MOS
inference at batch 1, and the next frame of a sequence), ours runs in a fresh process and
then the reference does, so that drift of a shared machine hits both and each peak
resident memory is its own process's.
Each ratio (reference time / ours) is reported as min / median / max over the rounds. The
machine (CPU model, AMX and AVX512-BF16 flags, threads), the libtorch version and the
commit are recorded with the numbers.

    python scripts/bench_pairs.py [--pairs 3] [--runs 3] [--threads 2] [--json OUT] [--rows eve mos inference stream]
        [-- overrides...]
"""
import argparse, json, os, platform, statistics, subprocess, sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
ROWS = {"eve": "EVE training step, batch 4", "mos": "MOS training step, batch 4", "inference": "EVE + MOS inference, batch 1",
        "stream": "the next frame of a sequence (ours: the stream)"}
# What the reference runs for each row: it has no streaming predictor, so the next frame of
# a sequence costs it a pair inference, both frames encoded again (what `infer` over a
# recording would cost with its code). That pair inference is timed again for the stream
# row rather than reused from the inference row, so that each of our runs has its own
# reference run right after it and a drift of the machine hits both.
REFERENCE_ROW = {"eve": "eve", "mos": "mos", "inference": "inference", "stream": "inference"}


def machine(threads):
    info = {"cpu": platform.processor() or "unknown", "flags": [], "threads": threads}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and info["cpu"] in ("unknown", "x86_64", ""):
                    info["cpu"] = line.split(":", 1)[1].strip()
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    info["flags"] = sorted(have & {"avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile", "amx_int8"})
                    break
    except OSError:
        pass
    import torch

    info["torch"] = torch.__version__
    commit = subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", ROOT, "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True)
    info["commit"] = commit.stdout.strip() + ("+changes" if dirty.stdout.strip() else "")
    return info


def ours(binary, row, runs, threads, overrides):
    cmd = [binary, "bench", "--json", "--only", row, "--runs", str(runs), "--config", os.path.join(ROOT, "configs/paper.yaml"),
           f"num_threads={threads}", "model.neighbours=rust", *overrides]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True)
    r = json.loads(out.stdout)[0]
    return {"median_s": r["median_s"], "peak_rss_gb": r["peak_rss_gb"]}


def reference(row, runs, threads):
    cmd = [sys.executable, os.path.join(HERE, "reference_bench.py"), "--one", row, "--runs", str(runs), "--threads", str(threads)]
    return json.loads(subprocess.run(cmd, capture_output=True, text=True, check=True).stdout)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--bin", default=os.path.join(ROOT, "target/release/radarmoseve"))
    ap.add_argument("--json", help="also write every measurement here")
    ap.add_argument("--rows", nargs="+", choices=list(ROWS), default=list(ROWS), help="the rows to time (all by default)")
    ap.add_argument("overrides", nargs="*", help="config overrides for ours, such as allocator_cache=true")
    a = ap.parse_args()
    check = subprocess.run([sys.executable, os.path.join(HERE, "reference_bench.py"), "--check"], capture_output=True, text=True, check=True)
    report = {"machine": machine(a.threads), "overrides": a.overrides, "runs": a.runs, **json.loads(check.stdout), "pairs": []}
    for i in range(a.pairs):
        pair = {}
        for row in a.rows:
            pair[row] = {"ours": ours(a.bin, row, a.runs, a.threads, a.overrides),
                         "reference": reference(REFERENCE_ROW[row], a.runs, a.threads)}
            print(f"pair {i + 1}/{a.pairs} {row}: ours {pair[row]['ours']['median_s']:.3f} s, "
                  f"reference {pair[row]['reference']['median_s']:.3f} s", file=sys.stderr)
        report["pairs"].append(pair)
    m = report["machine"]
    print(f"{m['cpu']} ({', '.join(m['flags']) or 'no AVX-512/AMX flags'}), {m['threads']} threads, torch {m['torch']}, "
          f"commit {m['commit']}, golden check rel err {report['golden_check']}, {a.pairs} alternating pairs of medians of {a.runs}"
          + (f", ours with {' '.join(a.overrides)}" if a.overrides else ""))
    print("\n| row | ours (median of pairs) | reference | ratio min / median / max | peak RSS ours / reference |")
    print("|---|---|---|---|---|")
    for row in a.rows:
        name = ROWS[row]
        o = [p[row]["ours"]["median_s"] for p in report["pairs"]]
        r = [p[row]["reference"]["median_s"] for p in report["pairs"]]
        ratios = sorted(ri / oi for ri, oi in zip(r, o))
        mem_o = max((p[row]["ours"]["peak_rss_gb"] or 0) for p in report["pairs"])
        mem_r = max(p[row]["reference"]["peak_rss_gb"] for p in report["pairs"])
        print(f"| {name} | {statistics.median(o):.3f} s | {statistics.median(r):.3f} s | "
              f"{ratios[0]:.2f}× / {statistics.median(ratios):.2f}× / {ratios[-1]:.2f}× | {mem_o:.2f} / {mem_r:.2f} GB |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
