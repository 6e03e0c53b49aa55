"""Data-parallel scaling on one machine: EVE training at 1 rank and at 2 ranks (launched
by torchrun, Gloo over loopback), one thread per rank, alternating run by run.

Each rank keeps the configured batch (4), so 2 ranks train a global batch of 8 per step
(weak scaling, as DDP does). A third setting runs two independent single-process jobs at
once: what the machine gives two processes without any communication, the bound for 2
ranks. Reported per setting over --pairs rounds: training samples/s of the whole job
(validation excluded) and, at 2 ranks, the gradient all-reduce time per step, each as
min / median / max; then the scaling (2-rank samples/s over 1-rank) of each round. The machine, torch version and commit are recorded with the numbers.

    python scripts/bench_distributed.py [--pairs 3] [--frames 400] [--json OUT] [overrides...]
"""
import argparse, json, os, shutil, statistics, subprocess, sys, tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
from bench_pairs import machine  # noqa: E402


def train(binary, ranks, data, out, overrides, port):
    subprocess.run(command(binary, ranks, data, out, overrides, port), check=True, capture_output=True, env=ENV)
    return metrics(out)


def independent(binary, data, out, overrides):
    """Two single-process jobs at once; their samples/s summed."""
    jobs = [subprocess.Popen(command(binary, 1, data, f"{out}-{i}", overrides, 0), stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, env=ENV) for i in range(2)]
    if any(j.wait() != 0 for j in jobs):
        raise RuntimeError("an independent job failed")
    return {"samples_per_s": sum(metrics(f"{out}-{i}")["samples_per_s"] for i in range(2))}


ENV = dict(os.environ, OMP_NUM_THREADS="1")


def metrics(out):
    with open(os.path.join(out, "demo", "metrics.jsonl")) as f:
        line = json.loads(f.readline())
    return {"samples_per_s": line["train_samples_per_s"], "allreduce_ms_per_step": line.get("allreduce_ms_per_step")}


def command(binary, ranks, data, out, overrides, port):
    args = ["train-eve", "--config", os.path.join(ROOT, "configs/demo.yaml"), f"data_path={data}", f"train.out_dir={out}",
            "eve.epoch=1", "batch_size=4", "num_threads=1", "device=cpu", *overrides]
    if ranks == 1:
        return [binary, *args]
    torchrun = os.path.join(os.path.dirname(sys.executable), "torchrun")
    return [torchrun, "--nproc-per-node", str(ranks), "--master-port", str(port), "--no-python", binary, *args]


def spread(xs):
    return f"{min(xs):.2f} / {statistics.median(xs):.2f} / {max(xs):.2f}"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--frames", type=int, default=400)
    ap.add_argument("--bin", default=os.path.join(ROOT, "target/release/radarmoseve"))
    ap.add_argument("--json", help="also write every measurement here")
    ap.add_argument("overrides", nargs="*", help="config overrides, such as model.transformer_dim=128")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="radarmoseve-bench-dist-")
    try:
        data = os.path.join(tmp, "data")
        subprocess.run([a.bin, "synth", "--out", data, "--frames", str(a.frames), "--seed", "3108"], check=True, capture_output=True)
        report = {"machine": machine(1), "overrides": a.overrides, "frames": a.frames, "rounds": []}
        for i in range(a.pairs):
            row = {}
            for setting in ("1", "2", "independent"):
                out = os.path.join(tmp, f"run-{i}-{setting}")
                if setting == "independent":
                    row[setting] = independent(a.bin, data, out, a.overrides)
                else:
                    row[setting] = train(a.bin, int(setting), data, out, a.overrides, 29400 + i)
                print(f"round {i + 1}/{a.pairs}, {setting}: {row[setting]['samples_per_s']:.2f} samples/s", file=sys.stderr)
            report["rounds"].append(row)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    m = report["machine"]
    print(f"{m['cpu']} ({', '.join(m['flags']) or 'no AVX-512/AMX flags'}), 1 thread per rank, torch {m['torch']}, "
          f"commit {m['commit']}, configs/demo.yaml EVE (D = 64, N = 256, batch 4 per rank), {a.frames} synthetic frames, "
          f"{a.pairs} alternating rounds" + (f", with {' '.join(a.overrides)}" if a.overrides else ""))
    one = [r["1"]["samples_per_s"] for r in report["rounds"]]
    two = [r["2"]["samples_per_s"] for r in report["rounds"]]
    free = [r["independent"]["samples_per_s"] for r in report["rounds"]]
    reduce = [r["2"]["allreduce_ms_per_step"] for r in report["rounds"]]
    print("\n| setting | training samples/s, min / median / max | all-reduce per step (ms) |")
    print("|---|---|---|")
    print(f"| 1 rank | {spread(one)} | – |")
    print(f"| 2 ranks | {spread(two)} | {spread(reduce)} |")
    print(f"| 2 independent processes (no communication) | {spread(free)} | – |")
    print(f"\nper round: 2 ranks / 1 rank {spread([t / o for o, t in zip(one, two)])}; "
          f"2 ranks / 2 independent processes {spread([t / f for f, t in zip(free, two)])}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(report, f, indent=2)


if __name__ == "__main__":
    main()
