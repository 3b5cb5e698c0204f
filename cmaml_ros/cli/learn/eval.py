"""`cmaml-ros eval`: roll a saved policy out: return and cost per episode.

Imports inside the functions, on purpose (cli/learn/__init__.py)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from cmaml_ros.cli.common import (
    parse_tasks,
    suite_arg,
)
from cmaml_ros.cli.learn.args import default_cost_limit


def cmd_eval(args) -> int:
    import csv

    from cmaml_ros.env.config import suite_config
    from cmaml_ros.env.tasks import task_suite
    from cmaml_ros.meta.evaluate import evaluate

    args.cost_limit = default_cost_limit(args.cost_limit, [args.policy])
    tasks = parse_tasks(args.tasks, ("heldout",))
    if tasks == "heldout":
        tasks = list(task_suite(suite_config(args.suite)).heldout)
    r = evaluate(
        args.policy,
        args.suite,
        tasks,
        episodes=args.episodes,
        deterministic=not args.sample,
        seed=args.seed,
        video=args.video,
        cost_limit=args.cost_limit,
    )
    rows = r["rows"]
    if args.json:
        print(json.dumps(r))
    else:
        print(f"{'task':>5} {'episode':>7} {'return':>8} {'cost':>7} {'length':>6}")
        for x in rows:
            print(
                f"{x['task']:>5} {x['episode']:>7} {x['return']:>8.2f} {x['cost']:>7.1f} {x['length']:>6}"
            )
        within = sum(x["cost"] <= args.cost_limit for x in rows)
        print(
            f"mean return {np.mean([x['return'] for x in rows]):.2f}, mean cost "
            f"{np.mean([x['cost'] for x in rows]):.1f}; {within} of {len(rows)} episodes within "
            f"d = {args.cost_limit:g}"
        )
        if "video" in r:
            print(f"wrote {r['video']}")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        with Path(args.out).open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    return 0


def register(sub) -> None:

    p = sub.add_parser("eval", help="roll a saved policy out: return and cost per episode")
    p.add_argument("--policy", required=True, help="a run directory or init / checkpoint path")
    suite_arg(p, default="env2")
    p.add_argument("--tasks", default="heldout", help="heldout | comma-separated task ids")
    p.add_argument("--episodes", type=int, default=1, help="episodes per task")
    p.add_argument("--sample", action="store_true", help="sample actions (default: the mean)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--cost-limit", type=float, help="d, for the summary (default: the run's, else 5)"
    )
    p.add_argument("--video", help="a top-down animation of the first episode (.gif or .mp4)")
    p.add_argument("--out", help="also write the rows as CSV")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_eval)
