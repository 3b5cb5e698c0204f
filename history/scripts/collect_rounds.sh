#!/usr/bin/env bash
# Copy the development rounds' result CSVs and figures from the run directories into history/development-rounds.
set -euo pipefail
src=${1:-/work/results}; dst=${2:-history/development-rounds}
mkdir -p "$dst/single" "$dst/sweep" "$dst/protocol-heldout"
for d in "$src"/single/*/; do n=$(basename "$d"); [ -f "$d/metrics.csv" ] || continue
  cp "$d/metrics.csv" "$dst/single/$n.csv"; [ -f "$d/curves.png" ] && cp "$d/curves.png" "$dst/single/$n.png"; done
for d in "$src"/sweep/*/; do n=$(basename "$d"); mkdir -p "$dst/sweep/$n"
  [ -f "$d/meta/metrics.csv" ] && cp "$d/meta/metrics.csv" "$dst/sweep/$n/meta_metrics.csv"
  for f in ft-meta ft-random; do [ -f "$d/$f/finetune.csv" ] && cp "$d/$f/finetune.csv" "$dst/sweep/$n/$f.csv"; done
  [ -f "$d/figures/finetune.png" ] && cp "$d/figures/finetune.png" "$dst/sweep/$n/finetune.png"; done
for d in "$src"/proto/ft-*/; do n=$(basename "$d"); [ -f "$d/finetune.csv" ] && cp "$d/finetune.csv" "$dst/protocol-heldout/$n.csv"; done
for d in "$src"/proto/meta-*/; do n=$(basename "$d"); [ -f "$d/metrics.csv" ] && cp "$d/metrics.csv" "$dst/protocol-heldout/$n-metrics.csv"; done
if [ -d "$src/proto-all" ]; then mkdir -p "$dst/protocol-all"
  for d in "$src"/proto-all/ft-*/; do n=$(basename "$d"); [ -f "$d/finetune.csv" ] && cp "$d/finetune.csv" "$dst/protocol-all/$n.csv"; done; fi
cat "$src"/*.commit > "$dst/COMMITS.txt"
