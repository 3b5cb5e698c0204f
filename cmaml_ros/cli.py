"""`cmaml-ros` command line: one entry point, one subcommand per job."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from cmaml_ros.env.config import SUITES


class CliError(Exception):
    """A user error: printed as one line, exit status 2."""


def _suite_arg(p: argparse.ArgumentParser, default: str | None = "env1") -> None:
    p.add_argument("--suite", default=default, choices=sorted(SUITES), help="task suite")


def cmd_tasks(args) -> int:
    from cmaml_ros.env.tasks import task_suite

    ts = task_suite(args.suite)
    if args.json:
        print(json.dumps(ts.as_dict()))
    else:
        print(
            f"suite {ts.name}: {ts.count} tasks "
            f"({len(ts.train)} meta-train, {len(ts.heldout)} held out)"
        )
        print(f"  train:   {' '.join(map(str, ts.train))}")
        print(f"  heldout: {' '.join(map(str, ts.heldout))}")
    return 0


def cmd_render(args) -> int:
    from cmaml_ros.env.config import suite_config
    from cmaml_ros.env.render import render_suite, render_task
    from cmaml_ros.env.tasks import task_suite

    cfg = suite_config(args.suite)
    ts = task_suite(cfg)
    if args.all:
        out = render_suite(cfg, ts.seeds, args.out)
        print(f"wrote {out} ({ts.count} tasks of {cfg.name})")
    else:
        if args.task is None:
            raise CliError("give --task SEED or --all")
        if args.task < 0:
            raise CliError(f"--task must be a layout seed >= 0, got {args.task}")
        if args.task not in ts.seeds:
            print(
                f"note: seed {args.task} is not a task of {cfg.name} (its goal lies outside the "
                f"{2 * cfg.arc_half_angle_deg:.0f}-degree arc); drawing its layout anyway",
                file=sys.stderr,
            )
        out = render_task(cfg, args.task, args.out)
        print(f"wrote {out}")
    return 0


def cmd_bench(args) -> int:
    from cmaml_ros import bench

    if args.what == "env":
        result = bench.bench_env(quick=args.quick)
        table = bench.format_env_table
    else:
        result = bench.bench_train(epochs=1 if args.quick else 2)
        table = bench.format_train_table
    if args.json:
        print(json.dumps(result))
    else:
        print(table(result))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


def cmd_train(args) -> int:
    import torch

    from cmaml_ros.rl.algos import ALGOS, RLConfig
    from cmaml_ros.rl.train import RunSpec, format_summary, train

    if args.algo not in ALGOS:
        raise CliError(f"unknown algorithm {args.algo!r}; valid: {', '.join(ALGOS)}")
    if args.cost_limit is not None and (args.cost_limit < 0 or args.cost_limit != args.cost_limit):
        raise CliError(f"--cost-limit must be a number >= 0, got {args.cost_limit}")
    if args.steps < 1:
        raise CliError(f"--steps must be >= 1, got {args.steps}")
    torch.set_num_threads(args.torch_threads)
    default_limit = 10.0 if args.algo == "cpo" else 5.0  # the paper's d for CPO / TRPO-Lag
    cfg = RLConfig(
        algo=args.algo,
        cost_limit=default_limit if args.cost_limit is None else args.cost_limit,
        num_envs=args.num_envs,
        steps_per_epoch=args.steps_per_epoch,
        seed=args.seed,
    )
    cfg.validate()
    spec = RunSpec(
        suite=args.suite, task=args.task, total_steps=args.steps, goal_lidar=not args.no_goal_lidar
    )
    summary = train(cfg, spec, Path(args.out), force=args.force, resume=args.resume)
    print(format_summary(summary))
    return 130 if summary["status"] == "interrupted" else 0


def cmd_demo(args) -> int:
    from cmaml_ros import demo

    return demo.run(Path(args.out), episodes=args.episodes, force=args.force)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cmaml-ros",
        description="C-MAML on ROS 2: the point-goal world, safe RL and meta-RL tools.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("tasks", help="list a suite's tasks and its meta-train / held-out split")
    _suite_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_tasks)

    p = sub.add_parser("render", help="draw a task's layout (or every task of a suite) to PNG")
    _suite_arg(p)
    p.add_argument("--task", type=int, help="task id (a layout seed of the suite)")
    p.add_argument("--all", action="store_true", help="a grid of every task in the suite")
    p.add_argument("--out", default="task.png", help="output PNG path")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("bench", help="benchmarks: env (simulation, resets), train (RL steps/s)")
    p.add_argument("what", choices=["env", "train"])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="shorter timing runs (noisier)")
    p.add_argument("--out", help="also write the JSON result to this file")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser("train", help="train a safe RL agent on one task")
    p.add_argument("--algo", default="trpo-lag", help="trpo-lag | cpo | ppo-lag | trpo | ppo")
    _suite_arg(p)
    p.add_argument("--task", type=int, required=True, help="task id (a layout seed of the suite)")
    p.add_argument("--steps", type=int, default=1_000_000, help="total env steps")
    p.add_argument("--cost-limit", type=float, help="cost limit d (default: 5, or 10 for cpo)")
    p.add_argument("--steps-per-epoch", type=int, default=20_000)
    p.add_argument("--num-envs", type=int, default=20)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-goal-lidar", action="store_true", help="latent goal: goal lidar reads 0")
    p.add_argument(
        "--torch-threads", type=int, default=1, help="torch CPU threads (MuJoCo has its own)"
    )
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--force", action="store_true", help="overwrite an existing run directory")
    p.add_argument(
        "--resume", action="store_true", help="continue the run in --out from its checkpoint"
    )
    p.set_defaults(func=cmd_train)

    p = sub.add_parser("demo", help="the end-to-end demo job (make demo)")
    p.add_argument("--out", default="runs/demo", help="output directory")
    p.add_argument("--episodes", type=int, default=1, help="episodes per held-out task")
    p.add_argument("--force", action="store_true", help="overwrite an existing output directory")
    p.set_defaults(func=cmd_demo)
    return parser


def main(argv: list[str] | None = None) -> int:
    from cmaml_ros.env.config import ConfigError
    from cmaml_ros.env.tasks import UnknownTaskError
    from cmaml_ros.env.world import ActionError
    from cmaml_ros.rl.checkpoint import CheckpointError

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (
        CliError,
        ConfigError,
        UnknownTaskError,
        ActionError,
        CheckpointError,
        FileExistsError,
    ) as e:
        print(f"cmaml-ros {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cmaml-ros {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
