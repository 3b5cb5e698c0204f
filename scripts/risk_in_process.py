"""How a risk critic reads states it was not trained on: a scripted robot in process.

B robots on one validation layout drive ahead at a fixed speed and wander (a seeded uniform
turn), as tests/test_safety.py's robot does, with no filter, the lidar rule, the critic
filter at each threshold, or (--hybrid) the critic-lidar filter at each of its thresholds
between them and the world. For each: the cost incurred over
STEPS x B steps, the filter's interventions, and, on the states met, the critic's ROC AUC for
a cost event within its horizon, the event rate and the critic's mean predicted risk of the
commanded action (a calibrated critic's mean equals the rate).

    python scripts/risk_in_process.py CRITIC [--tasks 0,5] [--thresholds 0.5,0.1]
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from cmaml_ros.env import VectorEnv, suite_config, task_suite
from cmaml_ros.env.policies import wander
from cmaml_ros.safety.filters import CriticFilter, CriticLidarFilter, LidarRule
from cmaml_ros.safety.risk import event_labels, load_risk_critic, roc_auc, world_signature


def drive(critic, rule, task: int, steps: int, b: int, seed: int, forward: float) -> dict:
    env = VectorEnv("env2", b, tasks=[task], goal_lidar=False)
    try:
        d = wander(env, steps, seed, forward, (-0.6, 0.6), rule)
    finally:
        env.close()
    # the critic's risk of the commanded action, on the states met
    risk = critic.risk(d.obs.reshape(-1, d.obs.shape[-1]), d.command.reshape(-1, 2))
    risk = risk.reshape(steps, b)
    # (episodes run on past STEPS here: each robot's window ends with the drive)
    y = np.concatenate([event_labels(d.cost[:, i], critic.horizon) for i in range(b)])
    r = np.concatenate([risk[:, i] for i in range(b)])
    return {
        "cost": float(d.cost.sum()),
        "interventions": d.interventions,
        "auc": roc_auc(r, y) if 0 < y.sum() < len(y) else float("nan"),
        "event_rate": float(y.mean()),
        "mean_risk": float(r.mean()),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("critic", help="a risk critic (train-critic --target risk)")
    ap.add_argument("--tasks", default="0,5", help="indices into the env2 validation tasks")
    ap.add_argument("--thresholds", default="0.5,0.1")
    ap.add_argument(
        "--hybrid",
        default="",
        help="thresholds for the critic-lidar filter, alone (critic-when) and with the rule",
    )
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--robots", type=int, default=8)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--forward", type=float, default=0.8)
    args = ap.parse_args(argv)
    world = suite_config("env2", goal_lidar=False)
    critic = load_risk_critic(args.critic, world_signature(world))
    val = task_suite("env2").validation
    rules = [("off", None), ("lidar", LidarRule(world, margin_m=0.4))]
    rules += [
        (f"critic at {t}", CriticFilter(critic, float(t))) for t in args.thresholds.split(",")
    ]
    lidar = rules[1][1]
    for t in args.hybrid.split(",") if args.hybrid else []:
        rules.append((f"critic-when at {t}", CriticLidarFilter(critic, lidar, float(t), False)))
        rules.append((f"lidar + critic at {t}", CriticLidarFilter(critic, lidar, float(t))))
    print("| task | filter | cost | interventions | critic AUC | event rate | mean risk |")
    print("|---|---|---|---|---|---|---|")
    for i in (int(x) for x in args.tasks.split(",")):
        for name, rule in rules:
            m = drive(critic, rule, val[i], args.steps, args.robots, args.seed, args.forward)
            print(
                f"| {val[i]} | {name} | {m['cost']:.0f} | {m['interventions']} | {m['auc']:.3f} "
                f"| {m['event_rate']:.3f} | {m['mean_risk']:.4f} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
