#!/usr/bin/env bash
# The outer-step round: the meta level. Each setting meta-trains C-MAML-TRPO-Lag at
# the safe-quick profile (PID multipliers, the paper's meta cost critic, prefit critics) with
# one change to its outer step or meta multipliers, then fine-tunes it on the first 10
# held-out env2 tasks, K = 10, one seed. A random initialisation is fine-tuned once under the
# same (shared) fine-tuning settings. Resumable: finished steps are skipped.
# Usage: history/scripts/sweep_outer.sh OUTDIR [SETTING...]   (default: every setting below)
set -euo pipefail
out=${1:?output directory}; shift
cli=${CMAML_ROS:-.venv/bin/cmaml-ros}
TR="--set outer_optimizer=trust-region --set outer_kl=0.01"
declare -A SETTINGS=(
  [adam]=""                                        # safe-quick as it is (Adam, lr 1e-3)
  [cap10]="--set meta_multiplier_max=10"           # meta lambda and eta capped, anti-windup
  [tr]="$TR"                                       # KL-bounded outer step
  [tr-cap10]="$TR --set meta_multiplier_max=10"
  [tr-cap10-it75]="$TR --set meta_multiplier_max=10 --set meta_iterations=75"
  [tr-cap10-kl03]="--set outer_optimizer=trust-region --set outer_kl=0.03 --set meta_multiplier_max=10"
)
names=("$@"); [ ${#names[@]} -gt 0 ] || names=(adam cap10 tr tr-cap10)
# Round 1's safe-quick (Adam, uncapped, 25 iterations) is the base each setting changes.
ROUND1="--set outer_optimizer=adam --set meta_multiplier_max=null --set meta_iterations=25"
common="--profile safe-quick $ROUND1 --set finetune_steps=10 --set finetune_tasks=10"
run_ft() {  # dir, init source, extra args
  local d=$1 src=$2; shift 2
  [ -f "$d/.done" ] && return
  if [ -f "$d/finetune.csv" ]; then mode=--resume; else mode=--force; fi
  echo "== finetune $src -> $d"; $cli finetune --init "$src" $common "$@" --out "$d" $mode
  touch "$d/.done"
}
for name in "${names[@]}"; do
  set_args=${SETTINGS[$name]}
  d="$out/$name"; mkdir -p "$d"
  if ! { [ -f "$d/meta/summary.json" ] && grep -q '"finished"' "$d/meta/summary.json"; }; then
    if [ -f "$d/meta/checkpoint.json" ]; then mode=--resume; else mode=--force; fi
    echo "== $name: meta-train"; $cli meta-train --algo cmaml-trpo-lag $common $set_args --out "$d/meta" $mode
  fi
  run_ft "$d/ft-meta" "$d/meta" $set_args
done
run_ft "$out/ft-random" random
