"""The world: task suites, layouts, the benchmarks, the world demo.

Each verb imports what it uses when it runs (imports inside the functions, on purpose): a
tool call or `--version` must not pay for torch, MuJoCo or rclpy it does not need."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from cmaml_ros.cli.common import (
    CliError,
    profile_from_args,
    suite_arg,
)
from cmaml_ros.env.config import SUITES
from cmaml_ros.rl.config import RLConfig, build_config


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
        if ts.count > 1000:  # a suite without the arc rule (goal1): every seed is a task
            lo, hi = ts.seeds[0], ts.seeds[-1]
            print(f"  every layout seed {lo}..{hi} is a task; list them with --json")
        else:
            print(f"  train:   {' '.join(map(str, ts.train))}")
            print(f"  heldout: {' '.join(map(str, ts.heldout))}")
    return 0


def cmd_render(args) -> int:
    from cmaml_ros.env.config import suite_config
    from cmaml_ros.env.render import render_suite, render_task
    from cmaml_ros.env.tasks import task_suite

    if args.bag is not None:
        from cmaml_ros.bags.info import BagError
        from cmaml_ros.bags.render import render_episode

        if args.episode is None:
            raise CliError("give --episode N with --bag")
        try:
            out = render_episode(
                args.bag,
                args.episode,
                args.out or "episode.gif",
                namespace=args.namespace,
                suite=args.suite,
            )
        except BagError as e:
            raise CliError(str(e)) from None
        print(f"wrote {out}")
        return 0
    cfg = suite_config(args.suite or "env1")
    ts = task_suite(cfg)
    if args.all:
        out = render_suite(cfg, ts.seeds, args.out or "task.png")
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
        out = render_task(cfg, args.task, args.out or "task.png")
        print(f"wrote {out}")
    return 0


def cmd_bench(args) -> int:
    from cmaml_ros.bench import core as bench

    smoke = args.smoke
    if args.what == "env":
        result = bench.bench_env(quick=args.quick, seconds=0.05 if smoke else None)
        table = bench.format_env_table
    elif args.what == "ros":
        from cmaml_ros.bench.ros import bench_ros, format_ros_table

        known = ("lockstep", "meta_iteration", "realtime", "filter")
        parts = tuple((args.parts or ",".join(known)).split(","))
        unknown = set(parts) - set(known)
        if unknown:
            raise SystemExit(f"bench ros --parts: unknown {sorted(unknown)} ({', '.join(known)})")
        result = bench_ros(quick=args.quick, parts=parts, smoke=smoke)
        table = format_ros_table
    elif args.what == "bag":
        from cmaml_ros.bench.bag import bench_bag, format_bag_table

        result = bench_bag(quick=args.quick, smoke=smoke)
        table = format_bag_table
    elif args.what == "finetune":
        from cmaml_ros.bench.finetune import bench_finetune, format_finetune_table

        result = bench_finetune(
            profile=profile_from_args(args) if args.profile != "repro" else "protocol",
            tasks=2 if smoke else 8,
            steps=1 if smoke else (2 if args.quick else 3),
            rounds=args.iterations or (1 if smoke or args.quick else 2),
            smoke=smoke,
        )
        table = format_finetune_table
    elif args.what == "scale":
        from cmaml_ros.bench.scale import bench_scale, format_scale_table
        from cmaml_ros.meta.backends import BackendError, check_backend

        try:
            check_backend("ray", args.ray_address)
        except BackendError as e:
            raise CliError(str(e)) from None
        result = bench_scale(
            profile=profile_from_args(args),
            iterations=args.iterations or (1 if args.quick or smoke else 2),
            warmup=args.warmup,
            ray_address=args.ray_address,
            progress=not args.json,
        )
        table = format_scale_table
    else:
        suites = tuple(args.suites.split(",")) if args.suites else ("env1",)
        for name in suites:
            if name not in SUITES:
                raise CliError(f"--suites: unknown suite {name!r} (one of {', '.join(SUITES)})")
        critic = []
        for item in (args.critic or "").split(","):
            if item:
                try:
                    fields = item.split(":")
                    if len(fields) not in (2, 3):
                        raise ValueError("two or three fields")
                    setting = (
                        int(fields[0]),
                        float(fields[1]),
                        int(fields[2]) if len(fields) == 3 else RLConfig().critic_iters,
                    )
                    case = dict(
                        zip(("critic_batch", "critic_lr", "critic_iters"), setting, strict=True)
                    )
                    build_config(("--critic", case))
                except ValueError as e:
                    raise CliError(
                        f"--critic: {item!r} is not MINIBATCH:LR[:EPOCHS] of valid settings, "
                        f"e.g. 1024:3e-3 or 128:1e-3:3 ({e})"
                    ) from None
                critic.append(setting)
        result = bench.bench_train(
            epochs=1 if args.quick or smoke else 2,
            suites=suites,
            steps_per_epoch=2_000 if smoke else 20_000,
            critic=tuple(critic),
        )
        table = bench.format_train_table
    if smoke:  # so that no one quotes its figures
        result = {"size": "smoke (the figures mean nothing)", **result}
    if args.json:
        print(json.dumps(result))
    else:
        print(table(result))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


def cmd_world_demo(args) -> int:
    from cmaml_ros.cli import world_demo

    return world_demo.run(Path(args.out), episodes=args.episodes, force=args.force)


def register(sub) -> None:
    p = sub.add_parser("tasks", help="list a suite's tasks and its meta-train / held-out split")
    suite_arg(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_tasks)

    p = sub.add_parser("render", help="draw a task's layout (or every task of a suite) to PNG")
    suite_arg(p, default=None)  # --bag: the bag's own; else env1
    p.add_argument("--task", type=int, help="task id (a layout seed of the suite)")
    p.add_argument("--all", action="store_true", help="a grid of every task in the suite")
    p.add_argument("--bag", help="animate a recorded episode of this bag (with --episode)")
    p.add_argument("--episode", type=int, help="--bag: the sim's episode number")
    p.add_argument("--namespace", default="", help="--bag: the sim's namespace")
    p.add_argument("--out", help="output path (task.png; with --bag: episode.gif / .mp4)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser(
        "bench",
        help="benchmarks: env (simulation, resets), train (RL steps/s), ros, scale (workers, Ray), "
        "finetune (runs one by one and in lockstep)",
    )
    p.add_argument("what", choices=["env", "train", "ros", "scale", "bag", "finetune"])
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="shorter timing runs (noisier)")
    p.add_argument(
        "--smoke",
        action="store_true",
        help="the smallest sizes: checks that the benchmark runs and reports every figure "
        "(the figures mean nothing; the test suite runs this)",
    )
    p.add_argument("--out", help="also write the JSON result to this file")
    p.add_argument(
        "--parts",
        help="ros: comma-separated lockstep,meta_iteration,realtime,filter (default: all)",
    )
    p.add_argument("--suites", help="train: comma-separated suites (default: env1)")
    p.add_argument(
        "--critic",
        help="train: critic settings to time beside the default (128:1e-3:10), comma-separated "
        "MINIBATCH:LR[:EPOCHS] (EPOCHS: critic_iters, default 10), e.g. 1024:3e-3 or 128:1e-3:3; "
        "each is a row of the same run",
    )
    p.add_argument(
        "--profile",
        default="repro",
        help="scale: the profile whose iteration is timed; finetune: whose runs (default protocol)",
    )
    p.add_argument(
        "--iterations",
        type=int,
        help="scale: timed meta-iterations (default 2); finetune: rounds of both paths (default 2)",
    )
    p.add_argument("--warmup", type=int, default=1, help="scale: untimed first iterations")
    p.add_argument("--ray-address", help="scale: a Ray cluster to join (default: a local Ray)")
    p.set_defaults(func=cmd_bench)

    p = sub.add_parser(
        "world-demo", help="the world alone: task suites and scripted policies on held-out tasks"
    )
    p.add_argument("--out", default="runs/world-demo", help="output directory")
    p.add_argument("--episodes", type=int, default=1, help="episodes per held-out task")
    p.add_argument("--force", action="store_true", help="overwrite an existing output directory")
    p.set_defaults(func=cmd_world_demo)
