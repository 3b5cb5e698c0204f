#!/usr/bin/env bash
# The contrast runs at the quick profile: C-MAML with the goal lidar on, and C-MAML-CPO
# (fine-tuned with CPO); each fine-tuned from its meta-policy and from a random init.
# Usage: history/scripts/contrast_runs.sh OUTDIR
set -euo pipefail
out=${1:?output directory}
cli=${CMAML_ROS:-.venv/bin/cmaml-ros}
mkdir -p "$out"
run() {  # name algo profile finetune-algo
  local name=$1 algo=$2 profile=$3 ft=$4
  [ -f "$out/meta-$name/summary.json" ] && grep -q '"finished"' "$out/meta-$name/summary.json" ||
    $cli meta-train --algo "$algo" --profile "$profile" --out "$out/meta-$name" --force
  for init in "$name" random; do
    src=$([ "$init" = random ] && echo random || echo "$out/meta-$name")
    [ -f "$out/ft-$name-$init/.done" ] && continue
    $cli finetune --init "$src" --profile "$profile" --algo "$ft" --out "$out/ft-$name-$init" --force
    touch "$out/ft-$name-$init/.done"
  done
}
run cmaml-goal-lidar cmaml-trpo-lag quick-goal-lidar trpo-lag
run cmaml-cpo cmaml-cpo quick cpo
$cli plot "$out"/ft-cmaml-goal-lidar-* --out "$out/figures/goal-lidar"
$cli plot "$out"/ft-cmaml-cpo-* --out "$out/figures/cpo"
