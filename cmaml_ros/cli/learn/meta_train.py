"""`cmaml-ros meta-train`: C-MAML meta-training, or a baseline.

Imports inside the functions, on purpose (cli/learn/__init__.py)."""

from __future__ import annotations

from cmaml_ros.cli.common import (
    CliError,
    backend_args,
    check_backend,
    critic_file,
    profile_from_args,
)


def cmd_meta_train(args) -> int:
    from cmaml_ros.meta.cmaml import meta_train

    if args.cost_limit is not None and not args.cost_limit >= 0:
        raise CliError(f"--cost-limit must be a number >= 0, got {args.cost_limit}")
    check_backend(args, uses_pool=not args.algo.startswith("pretrain-"))
    s = meta_train(
        args.algo,
        profile_from_args(args),
        args.out,
        force=args.force,
        resume=args.resume,
        cost_limit=args.cost_limit,
        workers=args.workers,
        backend=args.backend,
        ray_address=args.ray_address,
        critic_init=critic_file(args.critic_init),
    )
    print(
        f"{s['algo']} ({s['profile']} profile): {s['status']} after {s['iterations']} iterations, "
        f"{s['env_steps']:,} env steps, {s['seconds']:.0f} s\n"
        f"  last iteration: adapted return {s['final_adapted_return']:.2f}, adapted cost "
        f"{s['final_adapted_cost']:.1f}, lambda {s['final_lambda']:.3f}, eta {s['final_eta']:.3f}\n"
        f"  outputs: {args.out}/metrics.csv, checkpoint.*, init.* (for finetune), summary.json"
    )
    return 130 if s["status"] == "interrupted" else 0


def register(sub) -> None:
    from cmaml_ros.meta.variants import META_ALGOS

    p = sub.add_parser("meta-train", help="C-MAML meta-training, or a baseline")
    p.add_argument("--algo", default=META_ALGOS[0], choices=META_ALGOS)
    p.add_argument("--profile", default="smoke", help="smoke | repro | paper | a YAML path")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override a profile key (repeatable), e.g. --set outer_lr=0.01 --set meta_multiplier=pid",
    )
    p.add_argument("--cost-limit", type=float, help="override the profile's d")
    p.add_argument("--workers", type=int, help="override the profile's worker count")
    p.add_argument("--out", required=True)
    p.add_argument("--force", action="store_true")
    p.add_argument("--resume", action="store_true", help="continue from the run's checkpoint")
    backend_args(p)
    p.add_argument(
        "--critic-init", help="a cost critic from train-critic: the initial meta cost critic"
    )
    p.set_defaults(func=cmd_meta_train)
