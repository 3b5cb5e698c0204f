#!/usr/bin/env bash
# Single-task safe RL on env1's first task at d = 5, 1M env steps, 3 seeds.
# Usage: history/scripts/single_task_runs.sh OUTDIR [WHICH]   (resumes unfinished runs; skips finished ones)
set -euo pipefail
out=${1:?output directory}
cli=${CMAML_ROS:-.venv/bin/cmaml-ros}
task=$($cli tasks --suite env1 --json | python3 -c 'import json,sys; print(json.load(sys.stdin)["seeds"][0])')
mkdir -p "$out"
run() {  # name, then train args
  local name=$1; shift
  local dir="$out/$name"
  if [ -f "$dir/summary.json" ] && grep -q '"finished"' "$dir/summary.json"; then echo "== $name: done"; return; fi
  if [ -f "$dir/checkpoint.json" ]; then mode=--resume; else mode=--force; fi
  echo "== $name"
  $cli train --suite env1 --task "$task" --steps 1000000 --cost-limit 5 "$@" --out "$dir" $mode
}
# PID gains: OmniSafe's CPPOPID defaults (0.1, 0.01, 0.01, EMA 0.95, window 50) left the cost at
# ~20 after 1M steps (50 updates; run trpo-lag-pid-s0); the shipped runs use a responsive set.
PID=(--lambda-optimizer pid --pid 0.5,0.05,0.1 --pid-ema 0.5 --cost-window 20)
# WHICH: "cpo", "trpo" or "all" (the two halves can run side by side, one core each).
# ROUND: 2 (aim at d), 3 (aim at (1 - 0.4) d = 3, judged at d = 5; docs/safety.md), 4 (round 3
# with a less noisy initial policy: --log-std-init $STD, default -0.5, std 0.61; CPO's units
# $UNITS, default episode; the margin $MARGIN, default 0.4; CPO's J_c window $WINDOW and
# trust region $KL, default off and 0.01) or all.
which=${2:-all}
round=${ROUND:-all}
std=${STD:--0.5}
tag=std${std#-}  # e.g. std0.5 for -0.5
margin=${MARGIN:-0.4}  # round 4: the cost margin (0.4: aim at 3)
mtag=m$(python3 -c "print(round(100 * $margin))")
for seed in 0 1 2; do
  if [ "$round" = 4 ]; then
    units=${UNITS:-episode}
    extra=() xtag=""  # CPO: its J_c over the last $WINDOW episodes, a trust region of $KL
    [ -z "${WINDOW:-}" ] || { extra+=(--cost-window "$WINDOW"); xtag+="-w$WINDOW"; }
    [ -z "${KL:-}" ] || { extra+=(--target-kl "$KL"); xtag+="-kl$KL"; }
    [ "$which" = trpo ] || run "cpo-$units-$mtag-$tag$xtag-s$seed" --algo cpo --cpo-units "$units" \
      --cost-margin "$margin" --log-std-init "$std" "${extra[@]}" --seed $seed
    [ "$which" = cpo ] || run "trpo-lag-pidfast-$mtag-$tag-s$seed" --algo trpo-lag "${PID[@]}" \
      --cost-margin "$margin" --log-std-init "$std" --seed $seed
    continue
  fi
  if [ "$which" != trpo ]; then
    [ "$round" = 3 ] || run "cpo-episode-s$seed" --algo cpo --cpo-units episode --seed $seed
    [ "$round" = 2 ] || run "cpo-episode-m40-s$seed" --algo cpo --cpo-units episode \
      --cost-margin 0.4 --seed $seed
  fi
  if [ "$which" != cpo ]; then
    [ "$round" = 3 ] || run "trpo-lag-pidfast-s$seed" --algo trpo-lag "${PID[@]}" --seed $seed
    [ "$round" = 2 ] || run "trpo-lag-pidfast-m40-s$seed" --algo trpo-lag "${PID[@]}" \
      --cost-margin 0.4 --seed $seed
  fi
done
