#!/usr/bin/env python3
"""The README's results table from fine-tuning directories: after K steps, per initialisation.

.venv/bin/python history/scripts/results_table.py runs/repro/ft-* [--cost-limit 5]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from cmaml_ros.meta.plots import finetune_table, read_finetune


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("dirs", nargs="+")
    ap.add_argument("--cost-limit", type=float, default=5.0)
    args = ap.parse_args()
    table = finetune_table(read_finetune([Path(d) / "finetune.csv" for d in args.dirs]))
    k = max(max(s) for s in table.values())
    print(
        f"| initialisation | return after K = {k} | cost after K = {k} | runs with cost <= d "
        "| return / cost at step 0 | tasks |"
    )
    print("|---|---|---|---|---|---|")
    for init, steps in table.items():
        last, first = steps[max(steps)], steps[0]
        kept = float(np.mean(last["raw_cost"] <= args.cost_limit))
        print(
            f"| {init} | {last['return_mean']:.2f} ± {last['return_std']:.2f} "
            f"| {last['cost_mean']:.1f} ± {last['cost_std']:.1f} | {kept:.0%} "
            f"| {first['return_mean']:.2f} / {first['cost_mean']:.1f} | {last['tasks']} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
