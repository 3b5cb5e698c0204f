#!/usr/bin/env bash
# The paper's experiment at a profile's scale: meta-train C-MAML-TRPO-Lag, its eta ablation and
# the baselines, fine-tune every initialisation (and a random one) on the held-out tasks, plot.
# Usage: scripts/meta_pipeline.sh PROFILE OUTDIR   (e.g. scripts/meta_pipeline.sh repro runs/repro)
set -euo pipefail
profile=${1:?profile (smoke | quick | repro | paper | a YAML path)}
out=${2:?output directory}
cli=${CMAML_ROS:-.venv/bin/cmaml-ros}
mkdir -p "$out"
for algo in cmaml-trpo-lag cmaml-trpo-lag-noeta maml-trpo pretrain-trpo-lag; do
  if [ -f "$out/meta-$algo/summary.json" ] && grep -q '"finished"' "$out/meta-$algo/summary.json"; then
    echo "== $algo: already done"; continue
  fi
  echo "== meta-train $algo"
  if [ -f "$out/meta-$algo/checkpoint.json" ]; then resume=--resume; else resume=--force; fi
  $cli meta-train --algo "$algo" --profile "$profile" --out "$out/meta-$algo" $resume
done
for init in random cmaml-trpo-lag cmaml-trpo-lag-noeta maml-trpo pretrain-trpo-lag; do
  src=$([ "$init" = random ] && echo random || echo "$out/meta-$init")
  [ -f "$out/ft-$init/finetune.csv" ] && [ -f "$out/ft-$init/.done" ] && { echo "== finetune $init: already done"; continue; }
  echo "== finetune from $init"
  $cli finetune --init "$src" --profile "$profile" --out "$out/ft-$init" --force
  touch "$out/ft-$init/.done"
done
$cli plot "$out"/ft-* --out "$out/figures"
$cli plot "$out/meta-cmaml-trpo-lag" "$out/meta-cmaml-trpo-lag-noeta" --out "$out/figures/eta"
echo "figures in $out/figures"
