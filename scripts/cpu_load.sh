#!/usr/bin/env bash
# One CPU-bound process per core at normal priority, for as long as COMMAND runs:
#   scripts/cpu_load.sh COMMAND...   (the load ends with the command; its exit status is kept)
set -uo pipefail
n=${LOAD_PROCS:-$(nproc)}
pids=()
for _ in $(seq "$n"); do python3 -c 'while True: pass' & pids+=($!); done
trap 'kill "${pids[@]}" 2>/dev/null' EXIT
echo "cpu_load: $n CPU-bound processes (pids ${pids[*]})" >&2
"$@"
