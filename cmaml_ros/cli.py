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
    else:  # argparse restricts the choices
        raise CliError(f"unknown benchmark {args.what!r}")
    if args.json:
        print(json.dumps(result))
    else:
        print(bench.format_env_table(result))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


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

    p = sub.add_parser("bench", help="benchmarks (env: simulation throughput and reset cost)")
    p.add_argument("what", choices=["env"])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="shorter timing runs (noisier)")
    p.add_argument("--out", help="also write the JSON result to this file")
    p.set_defaults(func=cmd_bench)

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

    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except (CliError, ConfigError, UnknownTaskError, ActionError, FileExistsError) as e:
        print(f"cmaml-ros {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"cmaml-ros {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
