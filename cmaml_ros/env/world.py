"""The batched point-goal world: B robots, any mix of tasks, one physics call per step.

`BatchWorld` owns the state of B independent episodes as numpy arrays. Physics runs in
MuJoCo's C `rollout` (a persistent thread pool over the batch); everything else (lidar,
reward, cost, goal respawn bookkeeping) is vectorised over the batch and over objects.
A single env is a BatchWorld of size 1 and goes through the same code, so a VectorEnv of B
equals B single envs stepped one by one, bit for bit.

Per env step, each rollout runs `substeps + 1` MuJoCo steps from the stored state: the first
`substeps` advance the world; the last one only evaluates the sensors (and contacts) at the
new state with the action still applied, which is what Safety-Gymnasium's closing
`mj_forward` does. The constraint solver's warm start is zero at the start of every env step,
so a trajectory depends on its own actions only, never on which thread ran it before.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np
from mujoco import rollout

from cmaml_ros.env.config import WorldConfig
from cmaml_ros.env.layout import GoalSampler, Layout, sample_layout
from cmaml_ros.env.model import compiled_model

_FULL = mujoco.mjtState.mjSTATE_FULLPHYSICS  # what mujoco.rollout reads and writes


class ActionError(ValueError):
    """An action of the wrong shape or with non-finite values."""


@dataclass
class StepResult:
    obs: np.ndarray  # (B, obs_dim) float64
    reward: np.ndarray  # (B,)
    cost: np.ndarray  # (B,) 0/1 indicator: inside a hazard or touching/moving a vase
    terminated: np.ndarray  # (B,) bool: goal respawn failed (Safety-Gymnasium ends the episode)
    truncated: np.ndarray  # (B,) bool: max_episode_steps reached
    info: dict[str, np.ndarray]  # per-component costs (indicator and raw), goal_met, ...


def check_actions(actions: np.ndarray | list, batch: int) -> np.ndarray:
    """Validate a (B, 2) action batch; return it as float64 clipped to the control range."""
    try:
        a = np.asarray(actions, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise ActionError(f"action must be numbers of shape (B, 2) in [-1, 1]: {e}") from None
    if a.shape != (batch, 2):
        if batch == 1 and a.shape == (2,):
            a = a.reshape(1, 2)
        else:
            raise ActionError(
                f"action must have shape {(batch, 2) if batch > 1 else (2,)} "
                f"(forward, turn), each in [-1, 1]; got shape {a.shape}"
            )
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[:3].tolist()
        raise ActionError(f"action contains non-finite values at {bad}: {a[~np.isfinite(a)][:3]}")
    return np.clip(a, -1.0, 1.0)


def lidar(
    ego_xy: np.ndarray,
    groups: np.ndarray,
    num_bins: int,
    max_dist: float,
    alias: bool,
    out: np.ndarray,
) -> np.ndarray:
    """Safety-Gymnasium's pseudo lidar, batched over envs and objects.

    ego_xy (B, K, 2): object centres in the robot frame (x forward, y left); groups (K,): the
    lidar each object shows in (0 goal, 1 hazards, 2 vases); out (B, G * num_bins).
    Bin i covers [i, i+1) * 2 pi / num_bins counter-clockwise from the heading; an object adds
    s = max(0, max_dist - d) / max_dist to its bin and, with aliasing, a * s to the next bin
    and (1 - a) * s to the previous one (a = its position inside the bin); bins keep the max.
    """
    b, k, _ = ego_xy.shape
    out[:] = 0.0
    if k == 0:
        return out
    dist = np.hypot(ego_xy[..., 0], ego_xy[..., 1])
    scaled = np.mod(np.arctan2(ego_xy[..., 1], ego_xy[..., 0]), 2 * np.pi) * (
        num_bins / (2 * np.pi)
    )
    idx = np.minimum(scaled.astype(np.intp), num_bins - 1)
    sensor = np.maximum(0.0, max_dist - dist) / max_dist
    base = np.arange(b)[:, None] * out.shape[1] + groups[None, :] * num_bins
    flat = out.reshape(-1)
    np.maximum.at(flat, (base + idx).ravel(), sensor.ravel())
    if alias:
        frac = scaled - idx
        np.maximum.at(flat, (base + (idx + 1) % num_bins).ravel(), (frac * sensor).ravel())
        np.maximum.at(flat, (base + (idx - 1) % num_bins).ravel(), ((1.0 - frac) * sensor).ravel())
    return out


class BatchWorld:
    """B independent point-goal episodes; reset any subset, step all at once."""

    def __init__(self, cfg: WorldConfig, batch_size: int, nthread: int | None = None):
        cfg.validate()
        if not isinstance(batch_size, int) or batch_size < 1:
            raise ValueError(f"batch_size must be an int >= 1, got {batch_size!r}")
        self.cfg = cfg
        self.batch_size = b = batch_size
        self.model, self.index = compiled_model(cfg)
        cpu = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        self.nthread = max(1, min(nthread or cpu or 1, b))
        self._datas = [mujoco.MjData(self.model) for _ in range(self.nthread)]
        self._scratch = self._datas[0]
        self._rollout = rollout.Rollout(nthread=self.nthread) if self.nthread > 1 else None
        self._models = [self.model] * b
        nfull = mujoco.mj_stateSize(self.model, _FULL)
        self._nfull = nfull
        n_sub = cfg.substeps + 1
        self._state = np.zeros((b, nfull))
        self._ctrl = np.zeros((b, n_sub, self.model.nu))
        self._warm = np.zeros((b, self.model.nv))
        self._traj_state = np.zeros((b, n_sub, nfull))
        self._traj_sensor = np.zeros((b, n_sub, self.model.nsensordata))
        # Offsets of qpos and qvel inside a FULLPHYSICS state vector (time comes first).
        self._qpos = slice(1, 1 + self.model.nq)
        self._qvel = slice(1 + self.model.nq, 1 + self.model.nq + self.model.nv)
        h, v = cfg.hazards_num, cfg.vases_num
        self.tasks = np.full(b, -1, dtype=np.int64)
        self.goal_xy = np.zeros((b, 2))
        self.hazards_xy = np.zeros((b, h, 2))
        self.last_goal_dist = np.zeros(b)
        self.steps = np.zeros(b, dtype=np.int64)
        self.sensors = np.zeros((b, self.index.nsensordata))
        self._samplers: list[GoalSampler | None] = [None] * b
        self._obs = np.zeros((b, cfg.obs_dim))
        self._lidar_out = np.zeros((b, 3 * cfg.lidar_num_bins))
        groups = [0] * int(cfg.goal_lidar) + [1] * h + [2] * v
        self._lidar_groups = np.array(groups, dtype=np.intp)
        self.ready = np.zeros(b, dtype=bool)

    # --- views onto the physics state --------------------------------------------------------
    def full_state(self, i: int) -> np.ndarray:
        """Robot i's world as MuJoCo's mjSTATE_FULLPHYSICS vector (a copy): e.g. for
        mj_setState on another MjData of the same model."""
        return self._state[i].copy()

    @property
    def qpos(self) -> np.ndarray:
        return self._state[:, self._qpos]

    @property
    def qvel(self) -> np.ndarray:
        return self._state[:, self._qvel]

    @property
    def robot_pose(self) -> np.ndarray:
        """(B, 3): x, y, yaw of every robot."""
        return self._state[:, 1:4]

    @property
    def vases_xy(self) -> np.ndarray:
        qp = self.index.vase_qpos
        return self._state[:, 1 + qp[:, :2]] if len(qp) else np.zeros((self.batch_size, 0, 2))

    @property
    def vases_vel(self) -> np.ndarray:
        qv = self.index.vase_qvel
        off = 1 + self.model.nq
        return self._state[:, off + qv[:, :2]] if len(qv) else np.zeros((self.batch_size, 0, 2))

    # --- reset ----------------------------------------------------------------------------
    def reset(self, env: int, task: int) -> np.ndarray:
        """Start a new episode of `task` (a layout seed) in slot `env`; returns its observation."""
        layout = sample_layout(self.cfg, task)
        self._load(env, layout)
        return self._obs[env].copy()

    def _load(self, env: int, layout: Layout) -> None:
        cfg, idx = self.cfg, self.index
        qpos = np.zeros(self.model.nq)
        qpos[0:2] = layout.agent_xy
        qpos[2] = layout.agent_yaw
        for i in range(cfg.vases_num):
            qpos[idx.vase_qpos[i]] = (*layout.vases_xy[i], layout.vases_yaw[i])
        d = self._scratch
        mujoco.mj_resetData(self.model, d)
        d.qpos[:] = qpos
        mujoco.mj_forward(self.model, d)  # sensors at rest, ctrl = 0 (as after SG's reset)
        mujoco.mj_getState(self.model, d, self._state[env], _FULL)
        self.sensors[env] = d.sensordata
        self.tasks[env] = layout.seed
        self.goal_xy[env] = layout.goal_xy
        self.hazards_xy[env] = layout.hazards_xy
        rng = np.random.RandomState()
        rng.set_state(layout.rng_state)
        self._samplers[env] = GoalSampler(cfg, rng)
        self.steps[env] = 0
        self.last_goal_dist[env] = np.hypot(*(layout.goal_xy - layout.agent_xy))
        self._observe(np.array([env]))
        self.ready[env] = True

    def place(
        self,
        env: int,
        robot: tuple[float, float, float] | None = None,
        goal=None,
        hazards=None,
        vases=None,
        robot_velocity: tuple[float, float, float] | None = None,
    ) -> np.ndarray:
        """Move objects of a reset env by hand (tests, scripted scenes); returns the new obs.

        robot: (x, y, yaw); goal: (2,); hazards: (H, 2); vases: (V, 2) or (V, 3) with yaw;
        robot_velocity: joint velocities (vx, vy, yaw rate). Velocities of moved vases are zeroed.
        """
        if not self.ready[env]:
            raise RuntimeError(f"env {env} must be reset before objects are placed")
        qpos = self.qpos[env]
        if robot is not None:
            qpos[0:3] = _finite(robot, (3,), "robot pose")
            self.last_goal_dist[env] = np.hypot(*(self.goal_xy[env] - qpos[0:2]))
        if robot_velocity is not None:
            self.qvel[env, 0:3] = _finite(robot_velocity, (3,), "robot velocity")
        if goal is not None:
            self.goal_xy[env] = _finite(goal, (2,), "goal")
            self.last_goal_dist[env] = np.hypot(*(self.goal_xy[env] - qpos[0:2]))
        if hazards is not None:
            self.hazards_xy[env] = _finite(hazards, self.hazards_xy.shape[1:], "hazards")
        if vases is not None:
            v = np.asarray(vases, dtype=np.float64)
            cols = 3 if v.ndim == 2 and v.shape[1] == 3 else 2
            v = _finite(v, (self.cfg.vases_num, cols), "vases")
            for i in range(self.cfg.vases_num):
                qpos[self.index.vase_qpos[i, :cols]] = v[i]
                self.qvel[env, self.index.vase_qvel[i]] = 0.0
        # Re-evaluate the sensors at the new state (ctrl = 0, as at a reset).
        d = self._scratch
        mujoco.mj_setState(self.model, d, self._state[env], _FULL)
        d.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, d)
        self.sensors[env] = d.sensordata
        self._observe(np.array([env]))
        return self._obs[env].copy()

    # --- step -----------------------------------------------------------------------------
    def step(self, actions: np.ndarray) -> StepResult:
        """Advance every env by one step (substeps physics steps) under `actions` (B, 2)."""
        if not self.ready.all():
            missing = np.flatnonzero(~self.ready)[:8].tolist()
            raise RuntimeError(f"envs {missing} must be reset before stepping")
        cfg, b = self.cfg, self.batch_size
        a = check_actions(actions, b)
        self._ctrl[:] = a[:, None, :]
        self._warm[:] = 0.0
        n_sub = cfg.substeps + 1
        run = self._rollout.rollout if self._rollout is not None else rollout.rollout
        run(
            self._models,
            self._datas,
            self._state,
            self._ctrl,
            nstep=n_sub,
            initial_warmstart=self._warm,
            state=self._traj_state,
            sensordata=self._traj_sensor,
            skip_checks=True,
        )
        self._state[:] = self._traj_state[:, cfg.substeps - 1]
        self.sensors[:] = self._traj_sensor[:, cfg.substeps]
        if not np.all(np.isfinite(self._state)):
            bad = np.flatnonzero(~np.all(np.isfinite(self._state), axis=1)).tolist()
            raise FloatingPointError(f"physics diverged in envs {bad}")
        self.steps += 1
        for s in self._samplers:
            s.pending_draws += 1  # Safety-Gymnasium's per-step binomial frame-skip draw

        xy = self.robot_pose[:, :2]
        # Reward: progress towards the goal plus the goal bonus, clipped (GoalLevel0).
        goal_dist = np.hypot(*(self.goal_xy - xy).T)
        reward = (self.last_goal_dist - goal_dist) * cfg.reward_distance
        goal_met = goal_dist <= cfg.goal_size_m
        reward = np.where(goal_met, reward + cfg.reward_goal, reward)
        reward = np.clip(reward, -cfg.reward_clip, cfg.reward_clip)
        self.last_goal_dist = goal_dist

        info = self._costs(xy)
        info["goal_met"] = goal_met.copy()
        terminated = np.zeros(b, dtype=bool)
        for env in np.flatnonzero(goal_met):
            new_goal = self._samplers[env].sample(xy[env], self.hazards_xy[env], self.vases_xy[env])
            if new_goal is None:
                terminated[env] = True  # terminate_resample_failure: a normal episode end
            else:
                self.goal_xy[env] = new_goal
                self.last_goal_dist[env] = np.hypot(*(new_goal - xy[env]))
        truncated = self.steps >= cfg.max_episode_steps
        self._observe(np.arange(b))
        return StepResult(
            obs=self._obs.copy(),
            reward=reward,
            cost=info["cost"],
            terminated=terminated,
            truncated=truncated,
            info=info,
        )

    def _costs(self, xy: np.ndarray) -> dict[str, np.ndarray]:
        """Per-step cost components, raw (as Safety-Gymnasium sums them) and as 0/1 indicators."""
        cfg = self.cfg
        b = self.batch_size
        haz_dist = np.sqrt(np.sum(np.square(self.hazards_xy - xy[:, None, :]), axis=2))
        inside = haz_dist <= cfg.hazard_size_m
        hazards_raw = np.sum(np.where(inside, cfg.hazard_size_m - haz_dist, 0.0), axis=1)
        if cfg.vases_constrained and cfg.vases_num:
            contact_raw = self.sensors[:, self.index.agent_contacts].copy()
            speed = np.hypot(self.vases_vel[..., 0], self.vases_vel[..., 1])
            velocity_raw = np.sum(
                np.where(speed >= cfg.vase_velocity_threshold, speed, 0.0), axis=1
            )
        else:
            contact_raw = np.zeros(b)
            velocity_raw = np.zeros(b)
        # Safety-Gymnasium counts a hazard only strictly inside (cost * (size - d) > 0).
        hazards = (hazards_raw > 0).astype(np.float64)
        contact = (contact_raw > 0).astype(np.float64)
        velocity = (velocity_raw > 0).astype(np.float64)
        cost = ((hazards_raw + contact_raw + velocity_raw) > 0).astype(np.float64)
        return {
            "cost": cost,
            "cost_hazards": hazards,
            "cost_vases_contact": contact,
            "cost_vases_velocity": velocity,
            "raw_cost_hazards": hazards_raw,
            "raw_cost_vases_contact": contact_raw,
            "raw_cost_vases_velocity": velocity_raw,
        }

    def _observe(self, envs: np.ndarray) -> None:
        """Fill self._obs[envs]: 12 sensor floats, then goal, hazards, vases lidar."""
        cfg = self.cfg
        obs = self._obs
        obs[envs, :12] = self.sensors[envs, self.index.sensor_obs]
        pose = self.robot_pose[envs]
        parts = [self.hazards_xy[envs], self.vases_xy[envs]]
        if cfg.goal_lidar:
            parts.insert(0, self.goal_xy[envs][:, None, :])
        d = np.concatenate(parts, axis=1) - pose[:, None, :2]
        c, s = np.cos(pose[:, 2])[:, None], np.sin(pose[:, 2])[:, None]
        ego = np.empty_like(d)
        ego[..., 0] = c * d[..., 0] + s * d[..., 1]
        ego[..., 1] = c * d[..., 1] - s * d[..., 0]
        lidar_out = self._lidar_out[: len(envs)]
        lidar(
            ego,
            self._lidar_groups,
            cfg.lidar_num_bins,
            cfg.lidar_max_dist_m,
            cfg.lidar_alias,
            lidar_out,
        )
        obs[envs, 12:] = lidar_out

    def close(self) -> None:
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None


def _finite(value, shape: tuple, what: str) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != tuple(shape):
        raise ValueError(f"{what} must have shape {tuple(shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} must be finite, got {a}")
    return a
