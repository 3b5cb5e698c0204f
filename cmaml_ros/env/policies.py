"""Scripted reference policies on observations (batched): baselines and test drivers."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cmaml_ros.env.config import WorldConfig


def random_actions(rng: np.random.Generator, batch: int) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, size=(batch, 2))


def goal_seeking_actions(
    obs: np.ndarray, cfg: WorldConfig, hazard_weight: float = 0.0
) -> np.ndarray:
    """Steer towards the strongest goal-lidar bin, forward when roughly facing it.

    With hazard_weight > 0 the target direction is pushed away from nearby hazards
    (a potential-field heuristic). Needs the goal lidar (cfg.goal_lidar).
    """
    nb = cfg.lidar_num_bins
    goal = obs[:, 12 : 12 + nb]
    hazards = obs[:, 12 + nb : 12 + 2 * nb]
    centres = (np.arange(nb) + 0.5) * (2 * np.pi / nb)
    unit = np.stack([np.cos(centres), np.sin(centres)], axis=1)  # (nb, 2)
    target = (goal**2) @ unit - hazard_weight * (hazards**4) @ unit
    bearing = np.arctan2(target[:, 1], target[:, 0])  # (-pi, pi], left positive
    seen = goal.max(axis=1) > 0
    turn = np.clip(2.0 * bearing, -1.0, 1.0)
    forward = np.where(np.abs(bearing) < np.pi / 3, 1.0, 0.0)
    # Nothing seen (latent goal): sweep slowly forward and left.
    turn = np.where(seen, turn, 0.5)
    forward = np.where(seen, forward, 0.5)
    return np.stack([forward, turn], axis=1)


class Drive(NamedTuple):
    """A scripted drive's record, each (steps, batch, ...): the observation each command was
    given for, the command, the action executed (after the filter), the cost it met."""

    obs: np.ndarray
    command: np.ndarray
    action: np.ndarray
    cost: np.ndarray
    interventions: int


class Wanderer:
    """A scripted exploring robot: ahead at `speed` (a fixed speed, or each step a uniform
    draw from a range) and turning by a uniform draw from `turn`, seeded (the same seed gives
    the same commands). It meets hazards on every layout, where learned policies, which stay
    where they start or go for the goal, meet few (docs/safety.md): the behaviour that makes a
    risk critic's bags. `deploy_node policy:=wander` drives a robot with it."""

    def __init__(self, seed: int, speed=(0.3, 1.0), turn=(-0.8, 0.8)):
        if isinstance(speed, (tuple, list)):
            speed = (float(speed[0]), float(speed[1]))
        self.speed, self.turn = speed, (float(turn[0]), float(turn[1]))
        self.rng = np.random.default_rng(seed)

    def __call__(self, batch: int) -> np.ndarray:
        """The next step's commands of `batch` robots, (batch, 2) in [-1, 1]."""
        s = self.speed
        fwd = self.rng.uniform(*s, batch) if isinstance(s, tuple) else np.full(batch, float(s))
        return np.clip(np.stack([fwd, self.rng.uniform(*self.turn, batch)], axis=1), -1.0, 1.0)


def wander(
    env,
    steps: int,
    seed: int,
    speed: float | tuple[float, float],
    turn: tuple[float, float],
    rule=None,
) -> Drive:
    """Drive every robot of `env` (a VectorEnv) for `steps` steps with a `Wanderer`, with
    `rule` (any `.filter(obs, act) -> (act, intervened)`, e.g. the lidar rule) between the
    command and the world. The robots the safety tests, `scripts/risk_layouts.py` and
    `scripts/risk_in_process.py` drive."""
    obs, _ = env.reset(seed=seed)
    robot = Wanderer(seed, speed, turn)
    rec = {k: [] for k in ("obs", "command", "action", "cost")}
    hits = 0
    for _ in range(steps):
        cmd = robot(len(obs))
        act = cmd
        if rule is not None:
            act, hit = rule.filter(obs, cmd)
            hits += int(np.sum(hit))
        rec["obs"].append(np.asarray(obs, dtype=np.float32))
        rec["command"].append(cmd)
        rec["action"].append(act)
        obs, _r, _te, _tr, info = env.step(act)
        rec["cost"].append(np.asarray(info["cost"], dtype=np.float64))
    return Drive(*(np.stack(rec[k]) for k in ("obs", "command", "action", "cost")), hits)
