"""`cmaml-ros train`: train a safe RL agent on one task.

Imports inside the functions, on purpose (cli/learn/__init__.py)."""

from __future__ import annotations

import math
from pathlib import Path

from cmaml_ros.cli.common import (
    CliError,
    add_config_flags,
    given_config,
    suite_arg,
    task_arg,
)


def train_config(args):
    """The RLConfig a `train` command line asks for: its defaults, the paper's d for the
    algorithm, the flags given (one per RLConfig field, generated), the shorthands --pid and
    --pid-ema, then every `--set KEY=VALUE` (typed as YAML)."""
    import dataclasses

    from cmaml_ros.meta.profiles import parse_overrides
    from cmaml_ros.rl.config import RLConfig, build_config, paper_cost_limit

    given = given_config(args, RLConfig)
    algo = given.get("algo", RLConfig.algo)
    extra = {}
    if args.pid is not None:
        try:
            kp, ki, kd = (float(x) for x in args.pid.split(","))
        except ValueError:
            raise CliError(f"--pid must be KP,KI,KD (three numbers), got {args.pid!r}") from None
        extra.update(pid_kp=kp, pid_ki=ki, pid_kd=kd)
    if args.pid_ema is not None:
        extra.update(pid_ema_p=args.pid_ema, pid_ema_d=args.pid_ema)
    try:
        sets = parse_overrides(args.set)
    except ValueError as e:
        raise CliError(str(e)) from None
    fields = {f.name for f in dataclasses.fields(RLConfig)}
    unknown = sorted(set(sets) - fields)
    if unknown:
        raise CliError(f"--set: unknown RL settings {unknown}; valid: {', '.join(sorted(fields))}")
    d = given.get("cost_limit")
    if d is not None and not (d >= 0 and math.isfinite(d)):
        raise CliError(f"--cost-limit must be a number >= 0, got {d}")
    try:
        return build_config(
            ("the paper's d", {"algo": algo, "cost_limit": paper_cost_limit(algo)}),
            ("flags", given),
            ("--pid", extra),
            ("--set", sets),
        )
    except (TypeError, ValueError) as e:
        raise CliError(str(e)) from None


def cmd_train(args) -> int:
    import torch

    from cmaml_ros.rl.train import RunSpec, format_summary, train

    if args.steps < 1:
        raise CliError(f"--steps must be >= 1, got {args.steps}")
    torch.set_num_threads(args.torch_threads)
    cfg = train_config(args)
    spec = RunSpec(
        suite=args.suite, task=args.task, total_steps=args.steps, goal_lidar=not args.no_goal_lidar
    )
    summary = train(cfg, spec, Path(args.out), force=args.force, resume=args.resume)
    print(format_summary(summary))
    return 130 if summary["status"] == "interrupted" else 0


def register(sub) -> None:
    from cmaml_ros.rl.config import PAPER_COST_LIMITS, RLConfig

    p = sub.add_parser("train", help="train a safe RL agent on one task")
    suite_arg(p)
    p.add_argument(
        "--task",
        type=task_arg,
        required=True,
        help="task id (a layout seed of the suite), or 'random': a fresh layout every episode",
    )
    p.add_argument("--steps", type=int, default=1_000_000, help="total env steps")
    p.add_argument("--no-goal-lidar", action="store_true", help="latent goal: goal lidar reads 0")
    p.add_argument("--pid", metavar="KP,KI,KD", help="shorthand: --pid-kp, --pid-ki, --pid-kd")
    p.add_argument("--pid-ema", type=float, help="shorthand: --pid-ema-p and --pid-ema-d")
    add_config_flags(
        p,
        RLConfig,
        "RL settings (one flag per field of rl/config.py's RLConfig)",
        aliases={"cpo_constraint_units": ["--cpo-units"]},
        help_extra={
            "cost_limit": "; when not given, the paper's for the algorithm: "
            + ", ".join(f"{a} {d:g}" for a, d in PAPER_COST_LIMITS.items())
        },
    )
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="any RL setting (an RLConfig field, repeatable; after the flags above), e.g. "
        "--set critic_iters=5 --set lambda_max=5",
    )
    p.add_argument(
        "--torch-threads", type=int, default=1, help="torch CPU threads (MuJoCo has its own)"
    )
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--force", action="store_true", help="overwrite an existing run directory")
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its checkpoint"
    )
    p.set_defaults(func=cmd_train)
