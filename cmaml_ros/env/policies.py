"""Scripted reference policies on observations (batched): baselines and test drivers."""

from __future__ import annotations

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
