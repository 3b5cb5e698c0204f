#!/usr/bin/env bash
# Meta-train each initialisation, then fine-tune it (and a random one) over
# K steps on a task set. Resumable: finished steps are skipped, interrupted ones resumed.
# Usage: history/scripts/protocol.sh PROFILE OUTDIR TASKS INIT... [-- EXTRA --set ARGS]
#   TASKS: heldout | train | all ;  INIT: random | cmaml-trpo-lag | cmaml-trpo-lag-noeta |
#   maml-trpo | pretrain-trpo-lag | pretrain-trpo-lag-matched | cmaml-cpo | random-cpo
#   (cmaml-cpo and random-cpo: CPO at d = 10, the paper's CPO limit, in meta-training and
#   fine-tuning)
set -euo pipefail
profile=${1:?profile}; out=${2:?output directory}; tasks=${3:?tasks}; shift 3
inits=(); while [ $# -gt 0 ] && [ "$1" != -- ]; do inits+=("$1"); shift; done
[ "${1:-}" = -- ] && shift; extra=("$@")
cli=${CMAML_ROS:-.venv/bin/cmaml-ros}
mkdir -p "$out"
if [ "$tasks" = all ]; then
  tasks=$($cli tasks --suite env2 --json | python3 -c 'import json,sys; print(",".join(map(str, json.load(sys.stdin)["seeds"])))')
fi
for init in "${inits[@]}"; do
  algo=$init; more=()
  case $init in
    pretrain-trpo-lag-matched) algo=pretrain-trpo-lag; more=(--set pretrain_updates_per_epoch=1) ;;
    cmaml-cpo) more=(--cost-limit 10) ;;
  esac
  if [ "$init" != random ] && [ "$init" != random-cpo ]; then
    m="$out/meta-$init"
    if ! { [ -f "$m/summary.json" ] && grep -q '"finished"' "$m/summary.json"; }; then
      if [ -f "$m/checkpoint.json" ]; then mode=--resume; else mode=--force; fi
      echo "== meta-train $init"
      $cli meta-train --algo "$algo" --profile "$profile" "${extra[@]}" "${more[@]}" --out "$m" $mode
    fi
  fi
  f="$out/ft-$init"
  [ -f "$f/.done" ] && { echo "== finetune $init: done"; continue; }
  if [ -f "$f/finetune.csv" ]; then mode=--resume; else mode=--force; fi
  case $init in random|random-cpo) src=random ;; *) src="$out/meta-$init" ;; esac
  ft_more=(); case $init in cmaml-cpo|random-cpo) ft_more=(--algo cpo --cost-limit 10) ;; esac
  echo "== finetune $init"
  $cli finetune --init "$src" --profile "$profile" "${extra[@]}" "${ft_more[@]}" --tasks "$tasks" --out "$f" $mode
  touch "$f/.done"
done
