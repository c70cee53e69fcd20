#!/usr/bin/env bash
# Run `affectrl run ... --pairs 2` with each world/agent process pair pinned to a core of
# its own (the first pair's processes to CPU 0, the second's to CPU 1), as the pinned
# rows of docs/ipc.md ("What is still short of the goals") were measured. The pairs are
# found by their `--agent` argument once both have started, then pinned with taskset;
# the run's last line (its steps/s) is printed.
#
#   bash scripts/pinned-pairs.sh OUT AGENTS [affectrl run arguments ...]
#   bash scripts/pinned-pairs.sh /tmp/p 16 --setting b --runs 32 --trials 20 --wait spin:1000
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="$1"
agents="$2"
shift 2
bin="${AFFECTRL_BIN:-$root/target/release/affectrl}"
second=$((agents / 2))
rm -rf "$out"
"$bin" run "$@" --agents "$agents" --pairs 2 --out "$out" >"$out.log" 2>&1 &
launcher=$!
pinned=no
for _ in $(seq 250); do
  sleep 0.02
  w0=$(pgrep -f "world-proc .*--agent 0 " || true)
  a0=$(pgrep -f "agent-proc .*--agent 0 " || true)
  w1=$(pgrep -f "world-proc .*--agent $second " || true)
  a1=$(pgrep -f "agent-proc .*--agent $second " || true)
  if [ -n "$w0" ] && [ -n "$a0" ] && [ -n "$w1" ] && [ -n "$a1" ]; then
    for p in $w0 $a0; do taskset -a -pc 0 "$p" >/dev/null; done
    for p in $w1 $a1; do taskset -a -pc 1 "$p" >/dev/null; done
    pinned=yes
    break
  fi
done
status=0
wait "$launcher" || status=$?
if [ "$pinned" != yes ]; then
  echo "pinned-pairs: the two pairs were not found running within 5 s; not pinned" >&2
  exit 1
fi
grep -E "^[0-9]+ runs" "$out.log" || { cat "$out.log" >&2; exit "$status"; }
exit "$status"
