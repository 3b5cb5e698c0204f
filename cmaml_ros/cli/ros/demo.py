"""`cmaml-ros demo`: the main job: the node stack fine-tuning the shipped meta-policy.

Imports inside the functions, on purpose (cli/ros/__init__.py)."""

from __future__ import annotations

from pathlib import Path


def cmd_demo(args) -> int:
    from cmaml_ros import demo

    given = {
        k: v
        for k, v in (("updates", args.updates), ("steps_per_update", args.steps_per_update))
        if v is not None
    }
    return demo.run(
        Path(args.out),
        force=args.force,
        smoke_meta=args.smoke_meta,
        task=args.task,
        draw_seed=args.draw_seed,
        safety_filter=args.filter,
        critic=args.critic or "",
        threshold=args.threshold,
        init=args.init,
        **given,
    )


def register(sub) -> None:
    p = sub.add_parser(
        "demo", help="the main job (make demo): the ROS 2 node stack fine-tuning a meta-policy"
    )
    p.add_argument("--out", default="runs/demo", help="output directory")
    p.add_argument("--updates", type=int, help="fine-tuning updates (default: demo.run's)")
    p.add_argument("--steps-per-update", type=int, help="env steps per update (demo.run's)")
    p.add_argument(
        "--smoke-meta",
        action="store_true",
        help="meta-train a small smoke-profile policy here instead of the shipped one",
    )
    p.add_argument(
        "--draw-seed",
        type=int,
        default=0,
        help="the env2 test-set task is drawn uniformly with this seed (default 0)",
    )
    p.add_argument("--task", type=int, help="an env2 task id instead of the drawn one")
    p.add_argument(
        "--init",
        help="another initialisation than the shipped C-MAML model: a meta-training's run "
        "directory (e.g. results/noeta-validation/pretrain-s0/meta, a pretrained start)",
    )
    p.add_argument("--force", action="store_true", help="overwrite earlier demo outputs")
    p.add_argument(
        "--filter",
        choices=["none", "lidar", "critic", "critic-lidar"],
        default="none",
        help="the safety_filter node between the learner and the sim (its interventions "
        "printed and drawn): lidar, the rule; critic, a risk critic (--critic); critic-lidar, "
        "the critic decides when, the rule's manoeuvre what",
    )
    p.add_argument(
        "--critic",
        help="--filter critic or critic-lidar: the risk critic file (train-critic --target risk)",
    )
    p.add_argument(
        "--threshold",
        type=float,
        help="--filter critic or critic-lidar: act where a command's risk is above this (the node's 0.5)",
    )
    p.set_defaults(func=cmd_demo)
