"""Layouts from seeds: Safety-Gymnasium 1.0.0's placement sampler, draw for draw.

A task is a layout seed. `sample_layout(cfg, seed)` consumes `np.random.RandomState(seed)` in
exactly the order Safety-Gymnasium's `Builder.reset(seed=seed)` does, so seed k here is the
paper's seed k (same robot pose, goal, hazards and vases, up to float rounding):

1. `RandomGenerator.build_layout`: up to 10000 attempts of `sample_layout`, which places, in
   order, agent, goal, hazard0..H-1, vase0..V-1, each with up to 100 uniform draws
   (x then y, inside the extents shrunk by the object's keepout) until it keeps
   `other_keepout + margin + keepout` from every object already placed.
2. `BaseTask._build_world_config`: the agent's yaw, uniform(0, 2 pi); then one rotation per
   object (goal, hazards, vases), uniform(0, 2 pi).
3. `GoalLevel0.update_world` -> `build_goal_position`: the goal is drawn again (up to 10000
   tries) against the agent, hazards and vases; this second goal is the one used.

After that, every env step draws once more (`binomial(10, 1.0)` for the frame skip consumes
one double), and a goal respawn repeats step 3 against the objects' current positions.
`GoalSampler` reproduces both, so goal respawns also match Safety-Gymnasium's.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from cmaml_ros.env.config import WorldConfig

LAYOUT_ATTEMPTS = 10_000  # RandomGenerator.build_layout
OBJECT_ATTEMPTS = 100  # RandomGenerator.sample_layout
GOAL_ATTEMPTS = 10_000  # BaseTask.build_goal_position


class ResamplingError(RuntimeError):
    """No placement satisfying every keepout was found."""


@dataclass(frozen=True)
class Layout:
    seed: int
    agent_xy: np.ndarray  # (2,)
    agent_yaw: float  # rad, world frame
    goal_xy: np.ndarray  # (2,)
    hazards_xy: np.ndarray  # (H, 2)
    vases_xy: np.ndarray  # (V, 2)
    vases_yaw: np.ndarray  # (V,)
    rng_state: tuple  # RandomState.get_state() after the layout: goal respawns continue it

    @property
    def goal_bearing_deg(self) -> float:
        """Bearing of the goal from the robot's initial heading, in (-180, 180], left positive."""
        d = self.goal_xy - self.agent_xy
        c, s = math.cos(self.agent_yaw), math.sin(self.agent_yaw)
        ex, ey = c * d[0] + s * d[1], -s * d[0] + c * d[1]
        return math.degrees(math.atan2(ey, ex))


def _layout_params(cfg: WorldConfig) -> tuple:
    """The config fields a layout depends on (goal lidar and rewards do not matter)."""
    return (
        tuple(cfg.extents_m),
        cfg.placement_margin_m,
        cfg.agent_keepout_m,
        cfg.goal_keepout_m,
        cfg.hazards_num,
        cfg.hazard_keepout_m,
        cfg.vases_num,
        cfg.vase_keepout_m,
    )


def _draw(rng: np.random.RandomState, extents: tuple, keepout: float) -> np.ndarray:
    xmin, ymin, xmax, ymax = extents
    # Two scalar draws, x then y, as RandomGenerator.draw_placement does.
    return np.array(
        [rng.uniform(xmin + keepout, xmax - keepout), rng.uniform(ymin + keepout, ymax - keepout)]
    )


def _clear(
    xy: np.ndarray, placed_xy: list, placed_keepout: list, keepout: float, margin: float
) -> bool:
    if not placed_xy:
        return True
    others = np.asarray(placed_xy)
    dist = np.sqrt(np.sum(np.square(xy - others), axis=1))
    return bool(np.all(dist >= np.asarray(placed_keepout) + margin + keepout))


@functools.lru_cache(maxsize=4096)
def _sample_layout_cached(params: tuple, seed: int) -> Layout:
    extents, margin, k_agent, k_goal, n_haz, k_haz, n_vase, k_vase = params
    rng = np.random.RandomState(seed)
    keepouts = [k_agent, k_goal] + [k_haz] * n_haz + [k_vase] * n_vase
    for _ in range(LAYOUT_ATTEMPTS):
        placed: list[np.ndarray] = []
        ok = True
        for k in keepouts:
            for _ in range(OBJECT_ATTEMPTS):
                xy = _draw(rng, extents, k)
                if _clear(xy, placed, keepouts[: len(placed)], k, margin):
                    break
            else:
                ok = False
                break
            placed.append(xy)
        if ok:
            break
    else:
        raise ResamplingError(f"seed {seed}: failed to sample a layout in {LAYOUT_ATTEMPTS} tries")

    agent_yaw = rng.uniform(0, 2 * np.pi)
    rots = [rng.uniform(0, 2 * np.pi) for _ in range(1 + n_haz + n_vase)]
    agent_xy = placed[0]
    hazards_xy = np.array(placed[2 : 2 + n_haz]).reshape(n_haz, 2)
    vases_xy = np.array(placed[2 + n_haz :]).reshape(n_vase, 2)
    goal = GoalSampler(params, rng).sample(agent_xy, hazards_xy, vases_xy)
    if goal is None:
        raise ResamplingError(f"seed {seed}: failed to place the goal in {GOAL_ATTEMPTS} tries")
    for a in (agent_xy, goal, hazards_xy, vases_xy):
        a.setflags(write=False)
    vases_yaw = np.array(rots[1 + n_haz :])
    vases_yaw.setflags(write=False)
    return Layout(
        seed=seed,
        agent_xy=agent_xy,
        agent_yaw=float(agent_yaw),
        goal_xy=goal,
        hazards_xy=hazards_xy,
        vases_xy=vases_xy,
        vases_yaw=vases_yaw,
        rng_state=rng.get_state(),
    )


def sample_layout(cfg: WorldConfig, seed: int) -> Layout:
    """The layout of seed `seed` in a world of `cfg` (cached: a seed is sampled once)."""
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ValueError(f"a layout seed must be an int >= 0, got {seed!r}")
    return _sample_layout_cached(_layout_params(cfg), int(seed))


class GoalSampler:
    """Goal (re)placement with Safety-Gymnasium's keepouts, continuing a task's RandomState."""

    def __init__(self, params_or_cfg: tuple | WorldConfig, rng: np.random.RandomState):
        params = (
            _layout_params(params_or_cfg)
            if isinstance(params_or_cfg, WorldConfig)
            else params_or_cfg
        )
        self.extents, self.margin, self.k_agent, self.k_goal, _, self.k_haz, _, self.k_vase = params
        self.rng = rng
        self.pending_draws = 0  # env steps since the last sync: one double each (frame skip)

    def sample(
        self, agent_xy: np.ndarray, hazards_xy: np.ndarray, vases_xy: np.ndarray
    ) -> np.ndarray | None:
        """A new goal clear of the given objects, or None after GOAL_ATTEMPTS rejections."""
        if self.pending_draws:
            self.rng.random_sample(self.pending_draws)
            self.pending_draws = 0
        others = np.concatenate([np.reshape(agent_xy, (1, 2)), hazards_xy, vases_xy], axis=0)
        min_dist = np.concatenate(
            [
                [self.k_agent],
                np.full(len(hazards_xy), self.k_haz),
                np.full(len(vases_xy), self.k_vase),
            ]
        )
        min_dist = min_dist + self.margin + self.k_goal
        for _ in range(GOAL_ATTEMPTS):
            xy = _draw(self.rng, self.extents, self.k_goal)
            if np.all(np.sqrt(np.sum(np.square(xy - others), axis=1)) >= min_dist):
                return xy
        return None
