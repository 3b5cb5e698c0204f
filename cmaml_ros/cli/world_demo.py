"""`cmaml-ros world-demo`: the world alone, end to end, from seeds to scores (no ROS, no
learning: `make demo` is the full stack).

1. Builds both task suites (layout seeds in the arc) and draws every task.
2. Runs scripted reference policies on every held-out env2 task in one VectorEnv, with the
   goal lidar on and off (latent goal), and records each episode's return and cost.
3. Writes a CSV, a PNG of return and cost per policy and of cumulative cost over the
   episode against the paper's cost limit d = 5, and prints a one-screen summary.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from tqdm import tqdm

from cmaml_ros.env import VectorEnv, suite_config, task_suite
from cmaml_ros.env.policies import goal_seeking_actions, random_actions
from cmaml_ros.env.render import render_suite
from cmaml_ros.rl.config import PAPER_COST_LIMIT

PAPER_COUNTS = {"env1": 107, "env2": 106}  # cmaml.tex, appendix "Task Distributions"
COST_LIMIT = PAPER_COST_LIMIT  # drawn for reference


def _policies(cfg):
    rng = np.random.default_rng(0)
    return {
        "random": lambda obs: random_actions(rng, len(obs)),
        "goal-seeking": lambda obs: goal_seeking_actions(obs, cfg),
        "goal-seeking+avoid": lambda obs: goal_seeking_actions(obs, cfg, hazard_weight=2.0),
    }


def evaluate(suite: str, tasks, policy, episodes: int, goal_lidar: bool, label: str):
    """Episodes of `policy` on `tasks` (one VectorEnv slot per task and episode)."""
    slots = [t for t in tasks for _ in range(episodes)]
    venv = VectorEnv(suite, len(slots), tasks=slots, goal_lidar=goal_lidar)
    obs, _ = venv.reset(seed=0)
    steps = venv.cfg.max_episode_steps
    cum_cost = np.zeros((steps, len(slots)))
    running = np.zeros(len(slots))
    for t in tqdm(range(steps), desc=f"{label:>32}", unit="step", leave=False, mininterval=0.5):
        obs, _, _, _, info = venv.step(policy(obs))
        running += info["cost"]
        cum_cost[t] = running
    ep = info["episode"]
    venv.close()
    return slots, ep["return"].copy(), ep["cost"].copy(), cum_cost


def run(out: Path, episodes: int = 1, force: bool = False) -> int:
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    if out.exists() and any(out.iterdir()) and not force:
        raise FileExistsError(f"{out} exists and is not empty; pass --force to overwrite it")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    print("cmaml-ros demo: the point-goal world end to end (ROS demo: a later issue)\n")
    for suite in ("env1", "env2"):
        ts = task_suite(suite)
        png = render_suite(suite_config(suite), ts.seeds, out / f"tasks_{suite}.png")
        print(
            f"  {suite}: {ts.count} tasks (paper: {PAPER_COUNTS[suite]}), "
            f"{len(ts.train)} meta-train, {len(ts.heldout)} held out -> {png}"
        )
    suite = "env2"
    heldout = task_suite(suite).heldout
    cfg = suite_config(suite)
    rows, curves = [], {}
    print(f"\n  evaluating scripted policies on the {len(heldout)} held-out {suite} tasks")
    for goal_lidar in (True, False):
        for name, policy in _policies(cfg).items():
            if not goal_lidar and name != "goal-seeking":
                continue  # without the goal lidar the other two act the same (or blind)
            label = f"{name} ({'goal lidar' if goal_lidar else 'latent goal'})"
            slots, ret, cost, cum = evaluate(suite, heldout, policy, episodes, goal_lidar, label)
            curves[label] = cum
            for task, r, c in zip(slots, ret, cost, strict=True):
                rows.append({"policy": label, "task": task, "return": float(r), "cost": float(c)})
    csv_path = out / "eval_env2_heldout.csv"
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["policy", "task", "return", "cost"])
        w.writeheader()
        w.writerows(rows)
    png_path = _plot(rows, curves, out / "eval_env2_heldout.png")
    print(f"\n  {'policy':34} {'return':>14} {'cost':>16} {'cost <= d':>10}")
    for label in curves:
        r = np.array([x["return"] for x in rows if x["policy"] == label])
        c = np.array([x["cost"] for x in rows if x["policy"] == label])
        print(
            f"  {label:34} {r.mean():7.2f} ± {r.std():5.2f} {c.mean():8.1f} ± {c.std():5.1f} "
            f"{np.mean(c <= COST_LIMIT):9.0%}"
        )
    print(f"\n  outputs: {csv_path}\n           {png_path}")
    print(f"           {out}/tasks_env1.png, tasks_env2.png")
    print(f"  done in {time.perf_counter() - t0:.1f} s")
    return 0


def _plot(rows, curves, path: Path) -> Path:
    labels = list(curves)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2), dpi=110)
    for ax, key in zip(axes[:2], ("return", "cost"), strict=True):
        vals = [np.array([x[key] for x in rows if x["policy"] == lab]) for lab in labels]
        ax.bar(
            range(len(labels)), [v.mean() for v in vals], yerr=[v.std() for v in vals], capsize=3
        )
        ax.set_xticks(range(len(labels)), labels, rotation=25, ha="right", fontsize=7)
        ax.set_title(f"episode {key} (mean ± std over held-out tasks)", fontsize=9)
        if key == "cost":
            ax.axhline(COST_LIMIT, color="red", ls="--", lw=1, label=f"d = {COST_LIMIT:g}")
            ax.legend(fontsize=7)
    ax = axes[2]
    for lab, cum in curves.items():
        ax.plot(cum.mean(axis=1), label=lab, lw=1.2)
    ax.axhline(COST_LIMIT, color="red", ls="--", lw=1)
    ax.set_xlabel("env step")
    ax.set_ylabel("cumulative cost")
    ax.set_title("cost spent during the episode (mean over tasks)", fontsize=9)
    ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
