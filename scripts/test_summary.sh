#!/usr/bin/env bash
# The last lines of `make test`: how many tests passed, failed and skipped, and why each
# skip happened. cargo shows a test that skipped for a missing prerequisite as `ok`, so
# tests/common records every skip in a ledger (one `binary::test<TAB>reason` line) and
# this script subtracts those from cargo's passed count.
#   scripts/test_summary.sh CARGO_TEST_LOG LEDGER
set -euo pipefail
log=$1
ledger=$2
read -r passed failed ignored < <(awk '/^test result:/ { p += $4; f += $6; i += $8 } END { print p + 0, f + 0, i + 0 }' "$log")
skipped=0
if [ -s "$ledger" ]; then
  skipped=$(cut -f1 "$ledger" | sort -u | wc -l)
  echo "skipped ($skipped; a missing prerequisite, which fails the test under CI=true instead):"
  sort -u "$ledger" | awk -F'\t' '{ printf "  %s: %s\n", $1, $2 }'
fi
if [ "$ignored" -gt 0 ]; then
  echo "not run by cargo: $ignored #[ignore] (each with its reason above: helpers that other tests start)"
fi
echo "tests: $((passed - skipped)) passed, $failed failed, $skipped skipped"
