"""`cmaml-ros config`: the RLConfig a profile gives meta-training's inner loop or the
fine-tuning rule, each field with the layer that set it (rl/config.trace_config).

Imports inside the functions, on purpose (cli/learn/__init__.py)."""

from __future__ import annotations

import json

from cmaml_ros.cli.common import CliError, profile_from_args

USES = ("finetune", "meta-train")


def cmd_config(args) -> int:
    from cmaml_ros.meta.finetune import finetune_layers
    from cmaml_ros.meta.profiles import rl_layers
    from cmaml_ros.rl.config import trace_config

    prof = profile_from_args(args)
    d = args.cost_limit
    if d is not None and not d >= 0:
        raise CliError(f"--cost-limit must be a number >= 0, got {d}")
    layers = (finetune_layers if args.use == "finetune" else rl_layers)(prof, args.algo, d)
    try:
        cfg, source = trace_config(*layers)
    except ValueError as e:
        raise CliError(str(e)) from None
    values = cfg.to_dict()
    keys = [k for k in values if args.all or source[k] != "defaults"]
    if args.json:
        print(json.dumps({k: {"value": values[k], "set_by": source[k]} for k in keys}, indent=1))
        return 0
    print(f"{args.use} with profile {prof.name}, {args.algo}: {len(keys)} of {len(values)} fields")
    width = max((len(k) for k in keys), default=5)
    for k in keys:
        print(f"  {k:<{width}}  {values[k]!s:<16}  {source[k]}")
    if not args.all:
        print("  (the others are RLConfig's defaults: --all lists them)")
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "config",
        help="the RLConfig a profile gives fine-tuning or the inner loop, each field with the "
        "layer that set it",
    )
    p.add_argument("--profile", default="protocol", help="smoke | repro | paper | a YAML path")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a profile key")
    p.add_argument("--use", default="finetune", choices=USES, help="the rule to show")
    p.add_argument("--algo", default="trpo-lag", help="the inner (or fine-tuning) algorithm")
    p.add_argument("--cost-limit", type=float, help="d, as the run's --cost-limit")
    p.add_argument("--all", action="store_true", help="also the fields left at their defaults")
    p.add_argument("--json", action="store_true", help="one JSON object: value and set_by")
    p.set_defaults(func=cmd_config)
