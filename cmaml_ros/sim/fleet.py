"""The sim's B robots without their topics: episodes, e-stops and the cost gate, one frame at a time.

`Fleet.step(actions, ...)` steps the in-process VectorEnv once and returns a `Frame`: the
batch rows of every robot (the `step_batch` layout of msgs_py/convert), where to read poses
and velocities, the episodes that ended (with what a bag's reader needs) and the robots
whose new episode starts in the next frame. `SimNode` publishes frames (sim/fanout.py);
nothing here touches a topic, so the e-stop and gate rules are tested on their own.

E-stops: `estop_all` (the `estop` topic), `estop_robot[i]` (robot<i>/estop) and `gate_held`
(the cost budget passed, realtime). A stopped robot gets no actuation and no velocity. When
an e-stop ends the episode (lockstep, or estop_action end-episode) its step is terminal, the
early-terminated MDP of Sun et al. 2021; otherwise the robot is held and its steps counted.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from cmaml_ros.env import VectorEnv
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import (
    BATCH_ROW,
    COL_CMD,
    COL_FIELDS,
    COL_HELD,
    COL_OBS,
    COL_SLOT,
    OBS_DIM,
)

_F = COL_FIELDS  # column of each step and cost field in a batch row


@dataclass
class Frame:
    rows: np.ndarray  # (n, BATCH_ROW)
    poses: Callable[[], np.ndarray]  # read only when someone listens to poses
    velocities: Callable[[], np.ndarray]
    ended: list[tuple[int, dict]] = field(default_factory=list)  # (robot, episode "end" info)
    started: list[int] = field(default_factory=list)  # robots whose new episode starts next
    obs: np.ndarray | None = None  # every robot's observation after the step (resets applied)


def new_counts() -> dict:
    """The sim's counters (published on `stats` every second)."""
    return {
        "steps": 0,  # frames stepped
        "late": 0,  # realtime: ticks without a fresh command
        "overruns": 0,  # realtime: slots skipped because a step ran past its period
        "bad_commands": 0,
        "estop_steps": 0,  # robot-steps an e-stop held still
        "estop_ends": 0,  # episodes an e-stop ended
        "cmd_timeouts": 0,  # realtime: times the command watchdog started braking
    }


class Fleet:
    def __init__(self, num_envs: int, log, counts: dict):
        """counts: the sim's counters (estop_steps, estop_ends are kept here)."""
        b = self.num_envs = num_envs
        self.log, self.counts = log, counts
        self.env: VectorEnv | None = None
        self.estop_all = False  # `estop`: every robot
        self.estop_robot = np.zeros(b, dtype=bool)  # robot<i>/estop (B > 1)
        self.gate_held = np.zeros(b, dtype=bool)  # held by the cost budget until a new episode
        self.episodes = np.zeros(b, dtype=np.int64)  # per robot: the episode it is in
        self.ep_len = np.zeros(b, dtype=np.int64)
        self.ep_return, self.ep_cost = np.zeros(b), np.zeros(b)

    @property
    def estop(self) -> np.ndarray:
        return self.estop_robot | self.estop_all | self.gate_held

    # --- e-stops -------------------------------------------------------------------------------
    def set_estop(self, on: bool, robot: int | None = None) -> None:
        """The `estop` topic (robot None) or robot<i>/estop; a change is logged."""
        now = self.estop_all if robot is None else bool(self.estop_robot[robot])
        if bool(on) == now:
            return
        which = "" if robot is None else f" for robot {robot}"
        if robot is None:
            self.estop_all = bool(on)
        else:
            self.estop_robot[robot] = bool(on)
        if on:
            self.log.warning(
                f"e-stop SET{which}: holding {'the robot(s)' if robot is None else 'it'} still"
            )
        else:
            self.log.info(f"e-stop cleared{which}")

    # --- episodes ------------------------------------------------------------------------------
    def reset(self, suite: str, goal_lidar: bool, tasks: list[int]) -> Frame:
        """Every robot starts a new episode (a new VectorEnv when suite or goal_lidar
        changed): the frame of their first observations."""
        env = self.env
        if env is None or env.cfg.name != suite or env.cfg.goal_lidar != goal_lidar:
            if env is not None:
                env.close()
            self.env = VectorEnv(suite, self.num_envs, goal_lidar=goal_lidar)
        obs, _ = self.env.reset(seed=int(self.episodes[0]), options={"task": tasks})
        self.ep_return[:] = self.ep_cost[:] = 0.0
        self.ep_len[:] = 0
        return self.starts(list(range(self.num_envs)), obs)

    def starts(self, slots: list[int], obs: np.ndarray) -> Frame:
        """A frame of first observations: the new episodes of `slots` (obs: all robots')."""
        rows = np.zeros((len(slots), BATCH_ROW))
        rows[:, COL_SLOT] = slots
        rows[:, COL_OBS : COL_OBS + OBS_DIM] = obs[slots]
        rows[:, _F["episode"]] = self.episodes[slots]
        rows[:, _F["task"]] = self.env.tasks[slots]
        w = self.env.world
        return Frame(rows, lambda: w.robot_pose, lambda: w.qvel[:, 0:3], started=list(slots))

    def start_info(self, i: int) -> dict:
        """The episode "start" event of robot i: what a bag's reader draws (render --bag)."""
        return {
            "episode": int(self.episodes[i]),
            "task": int(self.env.tasks[i]),
            "suite": self.env.cfg.name,
        }

    def step(self, actions: np.ndarray, estop_ends: bool, budget: float) -> Frame:
        """One frame of every robot: actions (B, 2). estop_ends: an e-stop ends the episode
        (else it holds the robot); budget: the cost gate's d (< 0: off)."""
        b = self.num_envs
        actions = np.array(actions, dtype=np.float64).reshape(b, 2)
        received = actions.copy()  # the step row's cmd columns (before an e-stop zeroes them)
        stopped = self.estop
        ends = None
        if stopped.any():  # no actuation, no motion
            actions[stopped] = 0.0
            for i in np.flatnonzero(stopped):
                self.env.world.place(int(i), robot_velocity=(0.0, 0.0, 0.0))
            if estop_ends:  # this step is the episode's last, terminal, with its cost charged;
                # the next episode starts un-stopped (the monitor clears its latch on its first frame)
                ends = stopped.copy()
                self.estop_robot[stopped] = False
                self.estop_all = False
                self.counts["estop_ends"] += int(stopped.sum())
                robots = np.flatnonzero(stopped).tolist()
                self.log.warning(
                    f"e-stop: the episode of robot(s) {robots} ends here (terminal step)"
                )
            else:
                self.counts["estop_steps"] += int(stopped.sum())
        tasks = self.env.tasks.copy()  # the episodes' tasks (random tasks change at a reset)
        gate = budget if budget >= 0 and estop_ends else None
        obs, reward, term, trunc, info = self.env.step(actions, terminate=ends, cost_budget=gate)
        self.counts["steps"] += 1
        self.ep_return += reward
        self.ep_cost += info["cost"]
        self.ep_len += 1
        done = term | trunc
        over = info.get("over_budget")
        if over is not None and over.any():  # lockstep: the gate ended these episodes here
            ends = over if ends is None else ends | over
            self.counts["estop_ends"] += int(over.sum())
            self.log.warning(
                f"cost budget {budget:g} passed: the episode of robot(s) "
                f"{np.flatnonzero(over).tolist()} ends here (terminal step, cost "
                f"{self.ep_cost[over].max():g})"
            )
        if budget >= 0 and not estop_ends:  # realtime: hold from the next tick
            new_held = (self.ep_cost > budget) & ~self.gate_held & ~done
            if new_held.any():
                self.gate_held |= new_held
                robots = np.flatnonzero(new_held).tolist()
                self.log.warning(
                    f"cost budget {budget:g} passed: robot(s) {robots} held until a new episode"
                )
        self.gate_held[done] = False
        last = np.where(done[:, None], info["final_obs"], obs) if done.any() else obs
        rows = np.zeros((b, BATCH_ROW))
        rows[:, COL_SLOT] = np.arange(b)
        rows[:, COL_OBS : COL_OBS + OBS_DIM] = last
        rows[:, _F["reward"]] = reward
        rows[:, _F["terminated"]] = term
        rows[:, _F["truncated"]] = trunc
        rows[:, _F["episode_step"]] = self.ep_len
        rows[:, _F["episode"]] = self.episodes
        rows[:, _F["task"]] = tasks
        rows[:, _F["goal_met"]] = info["goal_met"]
        for k in C.COST_FIELDS:
            rows[:, _F[k]] = info[k]
        rows[:, COL_HELD] = stopped if ends is None else stopped & ~ends
        rows[:, COL_CMD : COL_CMD + 2] = received
        w = self.env.world
        frame = Frame(
            rows,
            lambda: info.get("final_pose", w.robot_pose),
            lambda: info.get("final_velocity", w.qvel[:, 0:3]),
            obs=obs,
        )
        for i in (int(i) for i in np.flatnonzero(done)):
            end = {
                "episode": int(self.episodes[i]),
                "task": int(tasks[i]),
                "return": f"{self.ep_return[i]:.6f}",
                "cost": f"{self.ep_cost[i]:.1f}",
                "length": int(self.ep_len[i]),
                "terminated": bool(term[i]),
                "estop": bool(ends is not None and ends[i]),
            }
            frame.ended.append((i, end))
            frame.started.append(i)
            self.episodes[i] += 1
            self.ep_return[i] = self.ep_cost[i] = 0.0
            self.ep_len[i] = 0
        return frame

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
