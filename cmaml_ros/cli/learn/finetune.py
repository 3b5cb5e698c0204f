"""`cmaml-ros finetune`: the fine-tuning protocol from an initialisation.

Imports inside the functions, on purpose (cli/learn/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.common import (
    backend_args,
    check_backend,
    critic_file,
    parse_tasks,
    profile_from_args,
)
from cmaml_ros.env.config import SUITES


def cmd_finetune(args) -> int:
    from cmaml_ros.meta.finetune import finetune
    from cmaml_ros.studies.plots import finetune_table, read_finetune

    check_backend(args)
    prof = profile_from_args(args)
    if args.suite and args.suite != prof.suite:
        prof = type(prof)(**{**prof.to_dict(), "suite": args.suite})
    tasks = parse_tasks(args.tasks)
    path = finetune(
        args.init,
        prof,
        args.out,
        algo=args.algo,
        tasks=tasks,
        steps=args.steps,
        seeds=args.seeds,
        cost_limit=args.cost_limit,
        workers=args.workers,
        force=args.force,
        backend=args.backend,
        ray_address=args.ray_address,
        critic_init=critic_file(args.critic_init),
        resume=args.resume,
    )
    table = finetune_table(read_finetune([path]))
    for init, steps in table.items():
        last = max(steps)
        st = steps[last]
        print(
            f"{init}: after {last} steps on {st['tasks']} tasks: return {st['return_mean']:.2f} ± {st['return_std']:.2f}, "
            f"cost {st['cost_mean']:.1f} ± {st['cost_std']:.1f}"
        )
    print(f"  wrote {path}")
    return 0


def register(sub) -> None:
    from cmaml_ros.rl.config import ALGOS, RLConfig

    rl = RLConfig()  # the defaults live in the dataclass; the CLI only names them

    p = sub.add_parser("finetune", help="the fine-tuning protocol from an initialisation")
    p.add_argument(
        "--init", required=True, help="a meta-train run directory, an init checkpoint, or 'random'"
    )
    p.add_argument("--suite", choices=sorted(SUITES), help="default: the profile's")
    p.add_argument(
        "--tasks",
        default="heldout",
        help="a task set (heldout = dev, validation, test, train, meta-train, all) or "
        "comma-separated task ids",
    )
    p.add_argument("--steps", type=int, help="K adaptation steps (default: the profile's)")
    p.add_argument("--seeds", type=int, help="seeds per task (default: the profile's)")
    p.add_argument("--algo", default=rl.algo, choices=ALGOS, help="fine-tuning's optimiser")
    p.add_argument("--cost-limit", type=float)
    p.add_argument("--profile", default="smoke")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a profile key (repeatable), e.g. --set outer_lr=0.01 --set meta_multiplier=pid",
    )
    p.add_argument("--workers", type=int)
    p.add_argument("--out", required=True)
    p.add_argument(
        "--resume", action="store_true", help="keep the finished runs in --out, redo the rest"
    )
    p.add_argument("--force", action="store_true")
    backend_args(p)
    p.add_argument(
        "--critic-init", help="a cost critic from train-critic: every run's initial cost critic"
    )
    p.set_defaults(func=cmd_finetune)
