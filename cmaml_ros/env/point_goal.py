"""Gymnasium API over the batched world: `PointGoalEnv` (one robot) and `VectorEnv` (B robots)."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector.utils import batch_space

from cmaml_ros.env.config import WorldConfig, suite_config
from cmaml_ros.env.tasks import TaskSuite, task_suite
from cmaml_ros.env.world import BatchWorld

RANDOM_TASK = "random"  # a task argument: a fresh layout every episode


def record_episode_ends(info: dict, done: np.ndarray, obs: np.ndarray, stats) -> None:
    """Same-step auto-reset bookkeeping shared by VectorEnv and RosVectorEnv: the finished
    episodes' last observations and statistics go into `info`; `stats` (an object with
    episode_return / episode_cost / episode_length arrays) restarts those envs' counters."""
    info["final_obs"] = obs.copy()
    info["_final_obs"] = done.copy()
    info["episode"] = {
        "return": np.where(done, stats.episode_return, 0.0),
        "cost": np.where(done, stats.episode_cost, 0.0),
        "length": np.where(done, stats.episode_length, 0),
    }
    info["_episode"] = done.copy()
    stats.episode_return[done] = 0.0
    stats.episode_cost[done] = 0.0
    stats.episode_length[done] = 0


def _world_config(suite: str | WorldConfig, goal_lidar: bool | None, overrides: dict | None):
    changes = dict(overrides or {})
    if goal_lidar is not None:
        changes["goal_lidar"] = bool(goal_lidar)
    return suite_config(suite, **changes)


def _spaces(cfg: WorldConfig) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Box]:
    obs = gymnasium.spaces.Box(-np.inf, np.inf, shape=(cfg.obs_dim,), dtype=np.float64)
    act = gymnasium.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float64)
    return obs, act


def _task_option(options: dict | None) -> Any:
    if options is None:
        return None
    if not isinstance(options, dict):
        raise TypeError(f"options must be a dict like {{'task': 17}}, got {type(options).__name__}")
    unknown = sorted(set(options) - {"task"})
    if unknown:
        raise ValueError(f"unknown reset option(s) {unknown}; valid: ['task']")
    return options.get("task")


class PointGoalEnv(gymnasium.Env):
    """The point robot in a goal world with hazards and vases; a task is a layout seed.

    `reset(seed=..., options={"task": k})` starts an episode of task k (one of the suite's
    seeds); without a task option the current task is kept (the first reset picks one with
    the env's seeded `np_random`). `step` returns (obs, reward, terminated, truncated, info)
    with `info["cost"]` (0/1) and its components.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        suite: str | WorldConfig = "env1",
        task: int | None = None,
        goal_lidar: bool | None = None,
        config: dict | None = None,
        render_mode: str | None = None,
    ):
        self.cfg = _world_config(suite, goal_lidar, config)
        self.suite: TaskSuite = task_suite(self.cfg)
        self.observation_space, self.action_space = _spaces(self.cfg)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.world = BatchWorld(self.cfg, 1, nthread=1)
        self.task = None if task is None else self.suite.check(task)
        self._done = True

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        task = _task_option(options)
        if task is not None:
            self.task = self.suite.check(task)
        elif self.task is None:
            self.task = int(self.np_random.choice(self.suite.seeds))
        obs = self.world.reset(0, self.task)
        self._done = False
        return obs, {"task": self.task}

    def step(self, action):
        if self._done:
            raise RuntimeError("the episode has ended (or never started): call reset() first")
        r = self.world.step(action)
        info = {k: (bool(v[0]) if v.dtype == bool else float(v[0])) for k, v in r.info.items()}
        info["task"] = self.task
        terminated, truncated = bool(r.terminated[0]), bool(r.truncated[0])
        self._done = terminated or truncated
        return r.obs[0], float(r.reward[0]), terminated, truncated, info

    def render(self):
        # matplotlib loads only when this runs (the module imports without it)
        from cmaml_ros.env.render import render_state

        return render_state(self.world, 0)

    def close(self):
        self.world.close()


class VectorEnv(gymnasium.vector.VectorEnv):
    """B point-goal envs stepped in one call, any mix of tasks, auto-reset in the same step.

    Each slot has a task; when its episode ends the slot restarts the same task and the
    returned observation is the new episode's first one. The finished episode's last
    observation is in `info["final_obs"]` and its statistics in `info["episode"]`
    (`return`, `cost`, `length`), each with a boolean mask `info["_episode"]`.
    With `tasks="random"` every episode of every slot draws a fresh task from the suite
    (`np_random`, seeded by `reset(seed=...)`), as Safety-Gymnasium draws a fresh layout.
    """

    metadata = {"autoreset_mode": gymnasium.vector.AutoresetMode.SAME_STEP}

    def __init__(
        self,
        suite: str | WorldConfig = "env1",
        num_envs: int = 16,
        tasks: list[int] | None = None,
        goal_lidar: bool | None = None,
        config: dict | None = None,
        nthread: int | None = None,
    ):
        self.cfg = _world_config(suite, goal_lidar, config)
        self.suite: TaskSuite = task_suite(self.cfg)
        if not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(self.cfg)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.world = BatchWorld(self.cfg, num_envs, nthread=nthread)
        self.tasks = np.full(num_envs, -1, dtype=np.int64)
        self.random_tasks = False
        if tasks is not None:
            self.set_tasks(tasks)
        self.episode_return = np.zeros(num_envs)
        self.episode_cost = np.zeros(num_envs)
        self.episode_length = np.zeros(num_envs, dtype=np.int64)
        self._started = False

    def set_tasks(self, tasks) -> None:
        """Assign a task to every slot (B seeds, one seed for all, or "random": a fresh task
        every episode); applies at reset."""
        if isinstance(tasks, str):
            if tasks != RANDOM_TASK:
                raise ValueError(f"tasks must be seeds or {RANDOM_TASK!r}, got {tasks!r}")
            self.random_tasks = True
            self.tasks[:] = -1
            return
        self.random_tasks = False
        arr = np.atleast_1d(np.asarray(tasks))
        if arr.ndim != 1 or arr.size not in (1, self.num_envs):
            raise ValueError(
                f"tasks must be one seed or {self.num_envs} seeds, got shape {arr.shape}"
            )
        checked = [self.suite.check(t.item()) for t in arr]
        self.tasks[:] = checked if arr.size == self.num_envs else checked[0]

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None or self._np_random is None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(seed)
        task = _task_option(options)
        if task is not None:
            self.set_tasks(task)
        unset = np.ones(self.num_envs, dtype=bool) if self.random_tasks else self.tasks < 0
        if unset.any():
            self.tasks[unset] = self.np_random.choice(self.suite.seeds, size=int(unset.sum()))
        obs = np.stack([self.world.reset(i, int(t)) for i, t in enumerate(self.tasks)])
        self.episode_return[:] = 0.0
        self.episode_cost[:] = 0.0
        self.episode_length[:] = 0
        self._started = True
        return obs, {"task": self.tasks.copy()}

    def step(
        self,
        actions,
        terminate: np.ndarray | None = None,
        cost_budget: float | None = None,
    ):
        """One step of every slot. `terminate` (B bools) ends those slots' episodes with this
        step, terminal (an e-stop: the early-terminated MDP). `cost_budget`: a slot whose
        episode cost passes it with this step ends its episode here, terminal, with this
        step's cost charged (the sim's command gate; info["over_budget"] marks them); each
        step costs at most 1, so such an episode ends at most 1 above the budget.
        A finished episode's last robot pose and velocity are in info["final_pose"] and
        info["final_velocity"] (for the sim's per-robot topics)."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        r = self.world.step(actions)
        if terminate is not None:
            r.terminated = r.terminated | np.asarray(terminate, dtype=bool)
        self.episode_return += r.reward
        self.episode_cost += r.cost
        self.episode_length += 1
        over = None
        if cost_budget is not None:
            over = (self.episode_cost > cost_budget) & ~r.terminated & ~r.truncated
            r.terminated = r.terminated | over
        info: dict[str, Any] = dict(r.info)
        if over is not None:
            info["over_budget"] = over
        done = r.terminated | r.truncated
        obs = r.obs
        if done.any():
            info["final_pose"] = self.world.robot_pose.copy()
            info["final_velocity"] = self.world.qvel[:, 0:3].copy()
            record_episode_ends(info, done, obs, self)
            for i in np.flatnonzero(done):
                if self.random_tasks:
                    self.tasks[i] = self.np_random.choice(self.suite.seeds)
                obs[i] = self.world.reset(int(i), int(self.tasks[i]))
        info["task"] = self.tasks.copy()
        return obs, r.reward, r.terminated, r.truncated, info

    def close_extras(self, **kwargs):
        self.world.close()
