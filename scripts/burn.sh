#!/usr/bin/env bash
# Run a command with both cores burnt by two extra busy processes (the machine as busy as CI's can be),
# then stop them. The suite must pass like this:  scripts/burn.sh .venv/bin/python -m pytest -q
#   BURN_PROCS=N  how many busy processes (default 2: one per core here)
set -uo pipefail
N="${BURN_PROCS:-2}"
PIDS=()
for _ in $(seq "$N"); do
  ( while :; do :; done ) &
  PIDS+=("$!")
done
trap 'kill "${PIDS[@]}" 2>/dev/null' EXIT INT TERM
echo "[burn] $N busy processes (${PIDS[*]}) while: $*" >&2
START=$(date +%s)
"$@"
RC=$?
echo "[burn] exit $RC after $(( $(date +%s) - START )) s; load $(cut -d' ' -f1-3 /proc/loadavg)" >&2
exit $RC
