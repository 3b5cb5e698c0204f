#!/usr/bin/env bash
# A sweep of the few settings that matter, at the quick profile. Each setting
# meta-trains C-MAML-TRPO-Lag and fine-tunes it (and a random initialisation under the same
# inner-loop settings) on the first 10 held-out env2 tasks, K = 5, one seed; scored by the
# step-0 fine-tuning cost and the return after K. Resumable: finished steps are skipped.
# Usage: history/scripts/sweep_quick.sh OUTDIR [SETTING...]   (default: every setting below)
set -euo pipefail
out=${1:?output directory}; shift
cli=${CMAML_ROS:-.venv/bin/cmaml-ros}
FAST="--set inner_multiplier=pid --set pid_gains=[0.5,0.05,0.1] --set pid_ema=0.5"
META_PID="--set meta_multiplier=pid --set meta_pid_gains=[0.5,0.05,0.1]"
declare -A SETTINGS=(
  [base]=""
  [pid]="$FAST $META_PID"
  [pid-critic]="$FAST $META_PID --set meta_critic_epochs=5 --set prefit_critics=true"
  [pid-critic-lr1e-2]="$FAST $META_PID --set meta_critic_epochs=5 --set prefit_critics=true --set outer_lr=0.01"
  [pid-critic-lr3e-3]="$FAST $META_PID --set meta_critic_epochs=5 --set prefit_critics=true --set outer_lr=0.003"
  [pid-metacritic]="$FAST $META_PID --set meta_critic_epochs=5"
)
names=("$@"); [ ${#names[@]} -gt 0 ] || names=(base pid pid-critic pid-critic-lr1e-2 pid-metacritic)
common="--profile quick --workers 1 --set finetune_steps=5"
for name in "${names[@]}"; do
  set_args=${SETTINGS[$name]}
  d="$out/$name"; mkdir -p "$d"
  if ! { [ -f "$d/meta/summary.json" ] && grep -q '"finished"' "$d/meta/summary.json"; }; then
    if [ -f "$d/meta/checkpoint.json" ]; then mode=--resume; else mode=--force; fi
    echo "== $name: meta-train"; $cli meta-train --algo cmaml-trpo-lag $common $set_args --out "$d/meta" $mode
  fi
  for init in meta random; do
    [ -f "$d/ft-$init/.done" ] && continue
    src=$([ $init = random ] && echo random || echo "$d/meta")
    if [ -f "$d/ft-$init/finetune.csv" ]; then mode=--resume; else mode=--force; fi
    echo "== $name: finetune $init"; $cli finetune --init "$src" $common $set_args --out "$d/ft-$init" $mode
    touch "$d/ft-$init/.done"
  done
  $cli plot "$d/ft-meta" "$d/ft-random" --out "$d/figures" | grep -v "^wrote" || true
done
