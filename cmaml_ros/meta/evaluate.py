"""`cmaml-ros eval`: roll a saved policy out on tasks, return and cost per episode, and
optionally a top-down animation of the first episode (ROS-free)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from cmaml_ros.env import PointGoalEnv, suite_config, task_suite
from cmaml_ros.env.animate import animate, snapshot
from cmaml_ros.meta.finetune import load_init
from cmaml_ros.rl.algos import agent_from_state
from cmaml_ros.rl.config import PAPER_COST_LIMIT


def evaluate(
    policy: str,
    suite: str,
    tasks: list[int],
    episodes: int = 1,
    deterministic: bool = True,
    seed: int = 0,
    video: str | Path | None = None,
    cost_limit: float = PAPER_COST_LIMIT,
) -> dict:
    """Rows (task, episode, return, cost, length) of `episodes` per task from the policy in
    `policy` (a run directory, an init / checkpoint path); `video`: the first episode."""
    if episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {episodes}")
    name, state = load_init(policy)
    if state is None:
        raise ValueError("give a saved policy (a run directory or checkpoint), not 'random'")
    cfg = suite_config(suite)
    ts = task_suite(cfg)
    tasks = [ts.check(t) for t in tasks]
    agent = agent_from_state(state, obs_dim=cfg.obs_dim)
    gen = torch.Generator().manual_seed(seed)
    env = PointGoalEnv(suite)
    rows, frames = [], []
    try:
        for t in tasks:
            for e in range(episodes):
                obs, _ = env.reset(seed=seed + e, options={"task": t})
                ret = cost = 0.0
                n = 0
                record = video is not None and not rows and not frames
                if record:
                    frames.append(snapshot(env.world, 0, 0.0))
                while True:  # an episode ends by time-out (1000 steps) at the latest
                    n += 1
                    x = torch.as_tensor(obs, dtype=torch.float32)[None]
                    a, _, _ = agent.policy.act(x, deterministic=deterministic, generator=gen)
                    obs, r, term, trunc, info = env.step(a[0].numpy().astype(np.float64))
                    ret, cost = ret + r, cost + info["cost"]
                    if record:
                        frames.append(snapshot(env.world, 0, cost))
                    if term or trunc:
                        break
                rows.append({"task": t, "episode": e, "return": ret, "cost": cost, "length": n})
    finally:
        env.close()
    out = {"policy": policy, "name": name, "suite": suite, "rows": rows}
    if video is not None:
        out["video"] = str(
            animate(
                cfg,
                tasks[0],
                frames,
                video,
                title=f"{name} on {suite} task {tasks[0]}",
                cost_limit=cost_limit,
            )
        )
    return out
