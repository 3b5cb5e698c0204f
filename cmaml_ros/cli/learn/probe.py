"""`cmaml-ros probe`: adaptability: the return gain and cost change after k adaptation steps.

Imports inside the functions, on purpose (cli/learn/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.common import (
    CliError,
    parse_tasks,
    profile_from_args,
)


def format_gains(gains: dict) -> list[str]:
    """probe.gain_stats as lines: per init and rule, the gain after each k with its interval."""
    lines = []
    for init, by_rule in gains.items():
        for rule, by_k in by_rule.items():
            cells = [
                f"k={k}: {g['gain']:+.2f} [{g['gain_lo']:+.2f}, {g['gain_hi']:+.2f}] "
                f"(cost {g['cost_change']:+.1f})"
                for k, g in by_k.items()
            ]
            n = next(iter(by_k.values()))["tasks"] if by_k else 0
            lines.append(f"{init} ({rule}, {n} tasks): return gain " + "; ".join(cells))
    return lines


def cmd_probe(args) -> int:
    import json as _json

    from cmaml_ros.meta.probe import RULES, probe

    prof = profile_from_args(args)
    tasks = parse_tasks(args.tasks) if args.tasks else None
    rules = tuple(args.rules.split(",")) if args.rules else RULES
    try:
        path = probe(
            args.init,
            prof,
            args.out,
            tasks=tasks,
            steps=args.steps if args.steps is not None else (prof.probe_steps or 3),
            seeds=args.seeds,
            rules=rules,
            cost_limit=args.cost_limit,
            workers=args.workers,
            force=args.force,
        )
    except ValueError as e:
        raise CliError(str(e)) from None
    info = _json.loads((path.parent / "probe.json").read_text())
    for line in format_gains(info["gains"]):
        print(line)
    print(f"  wrote {path} and {path.parent / 'probe.json'}")
    return 0


def register(sub) -> None:

    p = sub.add_parser(
        "probe",
        help="adaptability: the return gain and cost change after k = 1..N adaptation steps "
        "from an initialisation (meta/probe.py)",
    )
    p.add_argument(
        "--init", required=True, help="a meta-train run directory, an init checkpoint, or 'random'"
    )
    p.add_argument(
        "--tasks",
        help="a task set or comma-separated task ids (default: the profile's probe tasks: "
        "validation where meta-training left them out, else heldout)",
    )
    p.add_argument("--steps", type=int, help="N adaptation steps (default: the profile's, or 3)")
    p.add_argument("--seeds", type=int, help="seeds per task (default: the profile's probe_seeds)")
    p.add_argument("--rules", help="comma-separated: inner, finetune (default: both)")
    p.add_argument("--cost-limit", type=float)
    p.add_argument("--profile", default="smoke")
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE", help="override a profile key (repeatable)"
    )
    p.add_argument("--workers", type=int)
    p.add_argument("--out", required=True, help="the probe's directory (probe.csv, probe.json)")
    p.add_argument("--force", action="store_true", help="probe again over a finished probe")
    p.set_defaults(func=cmd_probe)
