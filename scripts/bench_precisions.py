"""The stream at the paper's size in each precision, alternating run by run.

For each of --rounds rounds, one stream frame (EVE + MOS, each frame encoded once;
`radarmoseve bench --only stream --config configs/paper.yaml`) is timed in a fresh process
for each setting in turn: f32, bf16 on each path of the fused kernels this CPU has, and
int8; each run also profiles one frame, which gives the matrix products' time. Reported
per setting as min / median / max over the rounds: the frame's median time, frames per
second, and the frame's time over its products' time (from the profiled frame). The CPU
model and flags, the threads and the commit head the page it writes.

    python scripts/bench_precisions.py [--rounds 3] [--runs 3] [--threads 2] [--out PAGE.md]
"""
import argparse, datetime, json, os, statistics, subprocess, sys, tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
from bench_pairs import machine  # noqa: E402


def has_flag(flag):
    with open("/proc/cpuinfo") as f:
        return any(flag in line.split() for line in f if line.startswith("flags"))


def settings():
    rows = [("f32", ["precision=f32"])]
    rows.append(("bf16, portable kernels", ["precision=bf16", "kernels=portable"]))
    if has_flag("avx512_bf16"):
        rows.append(("bf16, AVX512-BF16 kernels", ["precision=bf16", "kernels=avx512_bf16"]))
    rows.append(("int8 (dynamic, FBGEMM)", ["precision=int8"]))
    return rows


def once(binary, runs, threads, overrides, scratch):
    profile = tempfile.mkdtemp(dir=scratch)
    os.rmdir(profile)  # bench makes it, and refuses one that exists
    cmd = [binary, "bench", "--only", "stream", "--json", "--runs", str(runs), "--profile", profile,
           "--config", os.path.join(ROOT, "configs/paper.yaml"), f"num_threads={threads}", *overrides]
    out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
    row = next(r for r in json.loads(out) if r["name"].startswith("stream"))
    p = row.get("profile") or {}
    ratio = p["span_ms"] / p["products_ms"] if p.get("products_ms") else None
    return {"frame_s": row["median_s"], "fps": 1.0 / row["median_s"], "ratio": ratio}


def spread(values, fmt):
    values = [v for v in values if v is not None]
    if not values:
        return ""
    return f"{fmt.format(min(values))} / {fmt.format(statistics.median(values))} / {fmt.format(max(values))}"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--binary", default=os.path.join(ROOT, "target/release/radarmoseve"))
    ap.add_argument("--out", help="the Markdown page to write (printed when absent)")
    a = ap.parse_args()
    rows = settings()
    got = {name: [] for name, _ in rows}
    with tempfile.TemporaryDirectory() as scratch:
        for i in range(a.rounds):
            for name, overrides in rows:
                r = once(a.binary, a.runs, a.threads, overrides, scratch)
                got[name].append(r)
                print(f"round {i + 1}/{a.rounds} {name}: {r['frame_s'] * 1e3:.1f} ms, {r['fps']:.1f} frames/s",
                      file=sys.stderr)
    m = machine(a.threads)
    lines = [
        "# The stream in each precision",
        "",
        f"Written by `python scripts/bench_precisions.py --rounds {a.rounds} --runs {a.runs} --threads {a.threads}` "
        f"at commit {m['commit']}, on {m['cpu']} ({', '.join(m['flags']) or 'no AVX-512'}; "
        f"{', '.join(f for f in ('avx512_vnni', 'avx_vnni') if has_flag(f)) or 'no VNNI'}), "
        f"{a.threads} threads, torch {m['torch']}, {datetime.date.today()}.",
        "",
        "One stream frame at the paper's size (`configs/paper.yaml`: N = 512, D = 512, K = 16; EVE + MOS,",
        "each frame encoded once), each setting in a fresh process, the settings alternating round by round.",
        "Each cell: min / median / max over the rounds (each round's value a median of its runs). ÷ products:",
        "the profiled frame's time over its matrix products' (for int8, FBGEMM's products, their input's",
        "quantization included).",
        "",
        "| setting | frame (ms) | frames/s | ÷ products |",
        "|---|---|---|---|",
    ]
    for name, _ in rows:
        rs = got[name]
        lines.append(f"| {name} | {spread([r['frame_s'] * 1e3 for r in rs], '{:.1f}')} | "
                     f"{spread([r['fps'] for r in rs], '{:.1f}')} | {spread([r['ratio'] for r in rs], '{:.2f}×')} |")
    page = "\n".join(lines) + "\n"
    if a.out:
        with open(a.out, "w") as f:
            f.write(page)
        print(f"wrote {a.out}", file=sys.stderr)
    else:
        print(page)


if __name__ == "__main__":
    main()
