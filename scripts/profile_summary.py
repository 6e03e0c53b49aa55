"""Where the time of a profiled benchmark goes: the trace that `radarmoseve bench --profile
DIR` writes (libtorch's operator profiler, one Chrome trace per benchmark) summarised by
each op's self time (its duration less that of the ops it called), grouped into the
matrix products, the rest of libtorch's ops, and the time outside any op (our Rust code:
the `rust` neighbour search, sampling, glue).

    python scripts/profile_summary.py DIR/eve_step.json [--top 20]
"""
import argparse, collections, json

# Ops whose self time is a matrix-product kernel (oneDNN or BLAS underneath).
PRODUCTS = {"aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm", "aten::_addmm_activation", "aten::mkldnn_linear",
            "aten::_mkldnn_linear", "aten::mkldnn_matmul"}


def self_times(events):
    """(name → [count, self µs]), the span of the trace and the time top-level ops cover."""
    per_op = collections.defaultdict(lambda: [0, 0.0])
    covered, start, end = 0.0, float("inf"), 0.0
    by_thread = collections.defaultdict(list)
    for e in events:
        if e.get("ph") == "X":
            by_thread[e["tid"]].append(e)
    for evs in by_thread.values():
        # Parents before children: earlier start first, longer first at the same start.
        evs.sort(key=lambda e: (e["ts"], -e["dur"]))
        stack = []  # [end, name, child µs]
        def close(item):
            per_op[item[1]][1] += (item[3] - item[2])
        for e in evs:
            s, d = e["ts"], e["dur"]
            while stack and stack[-1][0] <= s:
                close(stack.pop())
            if stack:
                stack[-1][2] += d
            else:
                covered += d
            per_op[e["name"]][0] += 1
            stack.append([s + d, e["name"], 0.0, d])
            start, end = min(start, s), max(end, s + d)
        while stack:
            close(stack.pop())
    return per_op, end - start, covered


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("trace")
    ap.add_argument("--top", type=int, default=20)
    a = ap.parse_args()
    with open(a.trace) as f:
        per_op, span, covered = self_times(json.load(f))
    products = sum(t for n, (_, t) in per_op.items() if n in PRODUCTS)
    ops = sum(t for _, t in per_op.values())
    outside = span - covered
    ms = lambda us: f"{us / 1e3:.1f} ms"
    pct = lambda us: f"{100 * us / span:.1f} %"
    print(f"{a.trace}: {ms(span)} from the first op to the last\n")
    print("| part | time | share |\n|---|---|---|")
    print(f"| matrix products ({', '.join(sorted(n.split('::')[1] for n in PRODUCTS if n in per_op))}) | {ms(products)} | {pct(products)} |")
    print(f"| other libtorch ops | {ms(ops - products)} | {pct(ops - products)} |")
    print(f"| outside any op (Rust: neighbour search, sampling, glue) | {ms(outside)} | {pct(outside)} |")
    print(f"\n| op (self time) | calls | time | share |\n|---|---|---|---|")
    for name, (count, t) in sorted(per_op.items(), key=lambda kv: -kv[1][1])[: a.top]:
        print(f"| {name} | {count} | {ms(t)} | {pct(t)} |")


if __name__ == "__main__":
    main()
