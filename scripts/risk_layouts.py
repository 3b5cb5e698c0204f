"""How a risk critic trained on N layouts reads layouts it has not seen: scripted robots in
process, the same trainer as `train-critic --target risk`.

Data: on each of the first N env2 meta-train layouts, 4 robots x STEPS steps in each of three
behaviours (drive ahead at a random speed and turn at random; the same under the lidar rule;
random commands, reverse too); the same on the first 6 validation layouts, which no critic
here is trained on. The critic is fitted by `safety.risk.train_risk_critic` (its held-out
episodes are of its own layouts), then judged on the unseen layouts: ROC AUC, the event rate
against the mean predicted risk, and the Brier score against the constant predictor's (the
training base rate). One row per (arch, N):

    python scripts/risk_layouts.py [--layouts 6,24] [--arch mlp,bins] [--steps 1000]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from cmaml_ros.env import VectorEnv, suite_config, task_suite
from cmaml_ros.env.policies import wander
from cmaml_ros.safety.filters import LidarRule
from cmaml_ros.safety.risk import (
    RiskConfig,
    event_labels,
    load_risk_critic,
    roc_auc,
    save_risk_critic,
    train_risk_critic,
    world_signature,
)

WORLD = suite_config("env2", goal_lidar=False)
BEHAVIOURS = (("wander", (0.3, 1.0), False), ("wander + lidar rule", (0.3, 1.0), True),
              ("random", (-1.0, 1.0), False))  # fmt: skip


def episodes(task: int, steps: int, robots: int, seed: int) -> list[SimpleNamespace]:
    rule = LidarRule(WORLD, margin_m=0.4)
    out = []
    for k, (_name, speed, ruled) in enumerate(BEHAVIOURS):
        env = VectorEnv("env2", robots, tasks=[task], goal_lidar=False)
        try:
            d = wander(env, steps, seed + k, speed, (-0.8, 0.8), rule if ruled else None)
        finally:
            env.close()
        out += [
            SimpleNamespace(obs=d.obs[:, i], action=d.action[:, i], cost=d.cost[:, i], task=task)
            for i in range(robots)
        ]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--layouts", default="6,24", help="numbers of meta-train layouts")
    ap.add_argument("--arch", default="mlp,bins", help="critic architectures (safety.risk)")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--epochs", type=int, default=20)
    args = ap.parse_args(argv)
    sizes = [int(x) for x in args.layouts.split(",")]
    archs = [x.strip() for x in args.arch.split(",")]
    suite = task_suite("env2")
    if max(sizes) > len(suite.meta_train):
        ap.error(f"--layouts: at most {len(suite.meta_train)} meta-train layouts")
    t0 = time.monotonic()
    train_all = {t: episodes(t, args.steps, 4, 10 * j) for j, t in
                 enumerate(suite.meta_train[: max(sizes)])}  # fmt: skip
    unseen = [e for j, t in enumerate(suite.validation[:6])
              for e in episodes(t, args.steps, 4, 1000 + 10 * j)]  # fmt: skip
    print(f"(data: {time.monotonic() - t0:.0f} s)", file=sys.stderr, flush=True)
    y = np.concatenate([event_labels(e.cost, args.horizon) for e in unseen])
    print("| critic | layouts trained on | own layouts' held-out AUC | unseen layouts: AUC "
          "| event rate | mean risk | Brier | constant's Brier |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    world = world_signature(WORLD)
    for arch in archs:
        for n in sizes:
            eps = [e for t in suite.meta_train[:n] for e in train_all[t]]
            cfg = RiskConfig(horizon=args.horizon, epochs=args.epochs, arch=arch)
            state, rep = train_risk_critic(eps, cfg, world)
            with tempfile.TemporaryDirectory() as d:  # the critic as a filter would load it
                critic = load_risk_critic(save_risk_critic(Path(d) / "c", state), world)
            r = np.concatenate([critic.risk(e.obs, e.action) for e in unseen])
            base = rep["event_rate_train"]
            print(
                f"| {arch} | {n} | {rep['roc_auc_heldout']:.3f} | {roc_auc(r, y):.3f} | "
                f"{y.mean():.4f} | {r.mean():.4f} | {np.mean((r - y) ** 2):.4f} | "
                f"{np.mean((base - y) ** 2):.4f} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
