#!/usr/bin/env bash
# `make test` RUNS times in a row (default 3) with BUSY CPU-bound processes (default 4) beside it:
# the suite must pass on a loaded machine. Stops at the first failing run; exits with its status.
set -u
runs=${RUNS:-3}
busy=${BUSY:-4}
pids=()
stop_busy() { [ ${#pids[@]} -gt 0 ] && kill "${pids[@]}" 2>/dev/null; wait "${pids[@]}" 2>/dev/null; pids=(); }
trap stop_busy EXIT
for run in $(seq 1 "$runs"); do
  for _ in $(seq 1 "$busy"); do (while :; do :; done) & pids+=($!); done
  start=$(date +%s)
  ${MAKE:-make} test; rc=$?
  stop_busy
  echo "loaded run $run of $runs ($busy busy processes): exit $rc after $(( $(date +%s) - start )) s"
  [ "$rc" -eq 0 ] || exit "$rc"
done
