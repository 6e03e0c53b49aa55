#!/usr/bin/env bash
# What the live view costs the stream: `infer` (the stream, tables written, no viewer),
# `view --rate 0` with one client subscribed to every channel and receiving every message
# (tests/live/foxglove_client.py drain: it decodes only the statuses, so that on a 2-core
# machine the client's Python does not take the stream's cores), and the same with a
# second client that subscribes and never reads, side by side, alternating, RUNS times each,
# over the same frames with the same run. Prints every run's frames/s (as each command
# counts it: predicted frames over the seconds of the pass) and writes PAGE (default
# docs/results/live-benchmark.md) with the commit, the machine and the date.
#   scripts/live_benchmark.sh [RUN (default checkpoints/deploy)] [FRAMES (default 200)]
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=target/release/radarmoseve
RUN=${1:-checkpoints/deploy}
FRAMES=${2:-200}
RUNS=${RUNS:-3}
PY=.venv/bin/python
[ -d "$RUN" ] || { echo "no run at $RUN (make demo trains checkpoints/deploy)" >&2; exit 1; }
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
"$BIN" synth --frames "$FRAMES" --seed 9191 --out "$TMP/data" >/dev/null
rate() { grep -o '[0-9.]* frames/s' | tail -1 | cut -d' ' -f1; }
# One view, with the clients `$@` beside the draining one; prints its frames/s.
view_rate() {
  local out=$TMP/view.out silent=()
  "$BIN" view --run "$RUN" --data "$TMP/data" --listen 127.0.0.1:0 --rate 0 --wait-clients "$1" >"$out" &
  local view=$!
  until grep -q 'ws://' "$out" 2>/dev/null; do sleep 0.1; done
  local url
  url=$(grep -o 'ws://[0-9.:]*' "$out" | head -1)
  if [ "$1" = 2 ]; then "$PY" -W ignore tests/live/foxglove_client.py silent "$url" & silent=($!); fi
  "$PY" -W ignore tests/live/foxglove_client.py drain "$url" "$FRAMES" >&2
  wait "$view"
  [ ${#silent[@]} = 0 ] || kill "${silent[@]}" 2>/dev/null || true
  rate <"$out"
}
infer_rates=() view_rates=() stalled_rates=()
for i in $(seq "$RUNS"); do
  infer_rates+=("$("$BIN" infer --run "$RUN" --data "$TMP/data" --out "$TMP/infer-$i" | rate)")
  view_rates+=("$(view_rate 1)")
  stalled_rates+=("$(view_rate 2)")
  echo "run $i: infer ${infer_rates[-1]} frames/s; view with one client ${view_rates[-1]}, and with one more that never reads ${stalled_rates[-1]}" >&2
done
PAGE=${PAGE:-docs/results/live-benchmark.md}
{
  echo "# The live view's cost to the stream"
  echo
  echo "Written by \`scripts/live_benchmark.sh $RUN $FRAMES\` at commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown), on $("$BIN" info | sed -n 's/^machine: //p'), $(date -u +%Y-%m-%d)."
  echo "$FRAMES synthetic road frames; \`infer\`, then \`view --rate 0\` with one client receiving every message, then the same with a second client that subscribes and never reads, alternating, $RUNS times; frames/s as each command prints it (predicted frames over the pass's seconds)."
  echo
  python3 - "${infer_rates[*]}" "${view_rates[*]}" "${stalled_rates[*]}" <<'EOF'
import statistics as st, sys
a, b, c = ([float(x) for x in arg.split()] for arg in sys.argv[1:4])
print("| run | infer (frames/s) | view, one client | ÷ infer | view, and one client that never reads | ÷ infer |")
print("|---|---|---|---|---|---|")
for i, (x, y, z) in enumerate(zip(a, b, c), 1):
    print(f"| {i} | {x:.2f} | {y:.2f} | {y / x:.3f} | {z:.2f} | {z / x:.3f} |")
def summary(v):
    return f"{st.mean(v):.2f} ± {st.pstdev(v):.2f}"
def ratio(v):
    r = [y / x for x, y in zip(a, v)]
    return f"{st.mean(r):.3f} ({min(r):.3f}–{max(r):.3f})"
print(f"| mean ± std (range) | {summary(a)} | {summary(b)} | {ratio(b)} | {summary(c)} | {ratio(c)} |")
EOF
} | tee "$PAGE"
