"""`cmaml-ros train-critic`: fit a value critic, or the safety filter's risk critic, offline from bags.

Imports inside the functions, on purpose (cli/learn/__init__.py)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from cmaml_ros.cli.common import (
    CliError,
)
from cmaml_ros.env.config import SUITES


def _refuse_existing(out: Path, force: bool) -> None:
    """A critic file (out.json / out.safetensors) is never overwritten without --force."""
    if (out.with_suffix(".json").exists() or out.with_suffix(".safetensors").exists()) and not (
        force
    ):
        raise CliError(f"{out} exists; pass --force to overwrite it")


def _train_risk_critic(args) -> int:
    """`train-critic --target risk`: Q_risk(s, a) from the bags (cmaml_ros/safety/risk.py)."""
    from cmaml_ros.bags.dataset import iter_episodes
    from cmaml_ros.bags.mcap_io import BagError
    from cmaml_ros.env import suite_config
    from cmaml_ros.safety.risk import (
        RiskConfig,
        RiskError,
        plot_risk_report,
        poor_risk_reason,
        save_risk_critic,
        train_risk_critic,
        world_signature,
    )

    out = Path(args.out)
    _refuse_existing(out, args.force)
    cfg = RiskConfig(
        horizon=args.horizon,
        epochs=args.epochs,
        heldout_every=args.heldout_every,
        max_steps=args.max_steps,
        seed=args.seed,
        arch=args.arch,
        heldout_by=args.heldout_by,
    )
    try:
        episodes = list(iter_episodes(args.bags))
        if not episodes:
            raise CliError(f"no complete episodes in {', '.join(args.bags)}")
        # the goal's lidar bins read 0 in a latent-goal world (docs/world.md)
        goal = bool(any(np.any(ep.obs[:, 12:28]) for ep in episodes))
        world = world_signature(suite_config(args.suite, goal_lidar=goal))
        state, report = train_risk_critic(episodes, cfg, world)
    except (BagError, RiskError) as e:
        raise CliError(str(e)) from None
    reason = poor_risk_reason(report)
    if reason and not args.force:
        raise CliError(f"not written: {reason} (--force writes it anyway)")
    if reason:
        print(f"warning: {reason}; written because of --force", file=sys.stderr)
    path = save_risk_critic(out, state)
    figure = plot_risk_report(report, out.with_suffix(".png"))
    r = report
    print(
        f"risk critic (P(a cost event within {r['horizon']} steps | s, a)) from "
        f"{r['episodes_train']} episodes ({r['steps_train']:,} steps fitted, events at "
        f"{100 * r['event_rate_train']:.1f}% of them; {r['steps_calibration']:,} for the "
        f"epoch and the Platt scaling, kept epoch {r['epochs_kept']}), world {world['suite']} "
        f"(goal lidar {'on' if goal else 'off'}; {r['arch']}, {r['layouts_train']} layouts)\n"
        f"  held-out {r['episodes_heldout']} episodes ({r['steps_heldout']:,} steps; "
        + (
            f"{r['layouts_heldout']} layouts not trained on"
            if r["heldout_by"] == "task"
            else "of the layouts trained on"
        )
        + f"): ROC AUC {r['roc_auc_heldout']:.3f}, Brier "
        f"{r['brier_heldout']:.4f} (constant {r['brier_constant_heldout']:.4f})\n"
        f"  wrote {path} and {figure} (calibration, ROC)"
    )
    if args.json:
        print(json.dumps(report))
    return 0


def cmd_train_critic(args) -> int:
    if args.target == "risk":
        return _train_risk_critic(args)
    from cmaml_ros.bags.dataset import iter_episodes
    from cmaml_ros.bags.mcap_io import BagError
    from cmaml_ros.rl.offline import (
        CriticConfig,
        OfflineError,
        poor_fit_reason,
        save_critic,
        train_critic,
    )

    cfg = CriticConfig(
        target=args.target,
        method=args.method,
        gamma=args.gamma,
        lam=args.lam,
        epochs=args.epochs,
        heldout_every=args.heldout_every,
        max_steps=args.max_steps,
        seed=args.seed,
    )
    out = Path(args.out)
    _refuse_existing(out, args.force)

    def progress(r, n, loss):
        print(f"  round {r}/{n}: training loss {loss:.4g}", flush=True)

    try:
        state, report = train_critic(iter_episodes(args.bags), cfg, progress)
    except (BagError, OfflineError) as e:
        raise CliError(str(e)) from None
    reason = poor_fit_reason(report)
    if reason and not args.force:
        raise CliError(f"not written: {reason} (--force writes it anyway)")
    if reason:
        print(f"warning: {reason}; written because of --force", file=sys.stderr)
    path = save_critic(out, state)
    r = report

    def ev(x: float) -> str:
        return f"{x:.3f}" if math.isfinite(x) else "undefined"

    # every count with the steps of the same episodes
    print(
        f"{args.target} critic ({args.method}) from {r['episodes_train']} training episodes "
        f"({r['steps_train']:,} steps): fitted on {r['episodes_fit']} ({r['steps_fit']:,} "
        f"steps), {r['episodes_validation']} for early stopping "
        f"({r['steps_validation']:,} steps); explained variance on {r['episodes_heldout']} "
        f"held-out episodes ({r['steps_heldout']:,} steps): "
        f"{ev(r['explained_variance_heldout'])} (fitted episodes "
        f"{ev(r['explained_variance_train'])})\n  wrote {path} "
        f"(use it with meta-train / finetune --critic-init)"
    )
    if args.json:
        print(json.dumps(report))
    return 0


def register(sub) -> None:

    p = sub.add_parser("train-critic", help="fit a value critic offline from recorded bags")
    p.add_argument("--bags", nargs="+", required=True, help="bag directories (or .mcap files)")
    p.add_argument(
        "--target",
        choices=["cost", "reward", "risk"],
        default="cost",
        help="a state-value critic of the cost or reward, or the risk critic Q_risk(s, a): "
        "P(a cost event within --horizon steps) for a safety filter",
    )
    p.add_argument("--horizon", type=int, default=10, help="risk: steps ahead an event counts")
    p.add_argument("--suite", choices=sorted(SUITES), default="env2", help="risk: the world")
    p.add_argument("--method", choices=["mc", "td"], default="mc", help="Monte-Carlo or TD(lambda)")
    p.add_argument("--gamma", type=float, default=0.99)
    p.add_argument("--lam", type=float, default=0.95, help="TD(lambda)'s lambda")
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--heldout-every", type=int, default=5, help="hold out every k-th episode")
    p.add_argument(
        "--heldout-by",
        choices=["episode", "task"],
        default="episode",
        help="risk: hold out every k-th episode, or every k-th layout's episodes (the figures "
        "a new layout will see; the calibration fold is then other layouts too)",
    )
    p.add_argument(
        "--arch",
        choices=["mlp", "bins"],
        default="mlp",
        help="risk: one net on the whole observation, or one net shared by the lidar's "
        "directions (safety/risk.py BinRiskCritic)",
    )
    p.add_argument("--max-steps", type=int, default=2_000_000, help="transitions kept in memory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="critic file (critic.safetensors + critic.json)")
    p.add_argument(
        "--force",
        action="store_true",
        help="overwrite an existing critic file; write a critic whose held-out explained "
        "variance is below 0",
    )
    p.add_argument("--json", action="store_true", help="also print the report as JSON")
    p.set_defaults(func=cmd_train_critic)
