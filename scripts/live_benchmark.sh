#!/usr/bin/env bash
# What the live view costs the stream: `infer` (the stream, tables written, no viewer)
# and `view --rate 0` with one client subscribed to every channel and receiving every
# message (tests/live/foxglove_client.py drain: it decodes only the statuses, so that
# on this 2-core machine the client's Python does not take the stream's cores), side by side, alternating, RUNS times each,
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
infer_rates=() view_rates=()
for i in $(seq "$RUNS"); do
  r=$("$BIN" infer --run "$RUN" --data "$TMP/data" --out "$TMP/infer-$i" | rate)
  infer_rates+=("$r")
  "$BIN" view --run "$RUN" --data "$TMP/data" --listen 127.0.0.1:0 --rate 0 --wait-clients 1 >"$TMP/view-$i.out" &
  view=$!
  until grep -q 'ws://' "$TMP/view-$i.out" 2>/dev/null; do sleep 0.1; done
  url=$(grep -o 'ws://[0-9.:]*' "$TMP/view-$i.out" | head -1)
  "$PY" -W ignore tests/live/foxglove_client.py drain "$url" "$FRAMES" >&2
  wait "$view"
  r=$(rate <"$TMP/view-$i.out")
  view_rates+=("$r")
  echo "run $i: infer ${infer_rates[-1]} frames/s, view with one client ${view_rates[-1]} frames/s" >&2
done
PAGE=${PAGE:-docs/results/live-benchmark.md}
{
  echo "# The live view's cost to the stream"
  echo
  echo "Written by \`scripts/live_benchmark.sh $RUN $FRAMES\` at commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown), on $("$BIN" info | sed -n 's/^machine: //p'), $(date -u +%Y-%m-%d)."
  echo "$FRAMES synthetic road frames; \`infer\` and \`view --rate 0\` with one client receiving every message, alternating; frames/s as each command prints it (predicted frames over the pass's seconds)."
  echo
  python3 - "${infer_rates[*]}" "${view_rates[*]}" <<'EOF'
import statistics as st, sys
a = [float(x) for x in sys.argv[1].split()]
b = [float(x) for x in sys.argv[2].split()]
print("| run | infer (frames/s) | view, one client (frames/s) | view ÷ infer |")
print("|---|---|---|---|")
for i, (x, y) in enumerate(zip(a, b), 1):
    print(f"| {i} | {x:.2f} | {y:.2f} | {y / x:.3f} |")
ratios = [y / x for x, y in zip(a, b)]
print(f"| mean ± std | {st.mean(a):.2f} ± {st.pstdev(a):.2f} | {st.mean(b):.2f} ± {st.pstdev(b):.2f} | {st.mean(ratios):.3f} (range {min(ratios):.3f}–{max(ratios):.3f}) |")
EOF
} | tee "$PAGE"
