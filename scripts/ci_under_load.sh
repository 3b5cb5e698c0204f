#!/usr/bin/env bash
# CI on a busy machine. Clones the repository (HEAD, committed state only) into a
# fresh directory and runs `.ci/run` there (a new .venv, the README's test command) with one
# CPU-bound process per core at the same priority. Prints the wall time and exit status of
# each run; RUNS=3 for three consecutive runs.
#   scripts/ci_under_load.sh [OUTDIR]   (default: a new directory under /tmp)
#   LOAD_PROCS=0 when the load is already running (e.g. experiments, one per core)
set -uo pipefail
repo=$(git rev-parse --show-toplevel)
out=${1:-$(mktemp -d /tmp/ci-load.XXXXXX)}
runs=${RUNS:-1}
mkdir -p "$out"
commit=$(git -C "$repo" rev-parse HEAD)
echo "ci_under_load: commit $commit, $runs run(s), ${LOAD_PROCS:-$(nproc)} CPU-bound load processes, logs in $out"
status=0
for i in $(seq "$runs"); do
  clone="$out/clone$i"
  rm -rf "$clone"
  git clone --quiet "$repo" "$clone" && git -C "$clone" checkout --quiet "$commit"
  start=$(date +%s)
  "$repo/scripts/cpu_load.sh" "$clone/.ci/run" > "$out/run$i.log" 2>&1
  rc=$?
  secs=$(( $(date +%s) - start ))
  echo "run $i: exit $rc in ${secs} s ($(tail -n 1 "$out/run$i.log"))"
  [ $rc -eq 0 ] || status=1
done
exit $status
