"""A VectorEnv whose step goes through ROS topics: the robots of any mix of sims.

`RosVectorEnv(namespaces, suite)` has the interface of `cmaml_ros.env.VectorEnv` (same-step
auto-reset, `info["cost"]`, `final_obs`, `episode`), so every algorithm of `rl/` and `meta/`
runs through ROS unchanged. A sim with B robots (its `num_envs` parameter) gives B env
slots, in namespace order. `step` publishes one `cmd_batch` per batched sim (`cmd_vel` to
a sim of one robot), stamped with the frame it answers, and waits, with a wait set, for
each sim's next `step_batch` step frame; if it ends episodes it also waits for the sim's
start frame right after, those robots' new episodes. Observations are the sim's float64
values: equal to the in-process VectorEnv's. Every wait has a deadline: `RosEnvTimeout` names the sim and what is missing.
"""

from __future__ import annotations

import time

import gymnasium
import numpy as np
import rclpy
from geometry_msgs.msg import TwistStamped
from gymnasium.vector.utils import batch_space
from rcl_interfaces.srv import GetParameters
from sensor_msgs.msg import PointCloud2
from std_srvs.srv import Trigger

from cmaml_ros.env import suite_config
from cmaml_ros.env.point_goal import record_episode_ends
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import (
    COL_CMD,
    COL_FIELDS,
    COL_HELD,
    COL_OBS,
    COL_SLOT,
    OBS_DIM,
    command_batch_cdr,
    command_message,
    decode_step_batch_cdr,
)
from cmaml_ros.ros.calls import ToolError, call_service
from cmaml_ros.ros.session import STOP, Inbox, StopRequested, fixed_name_node

MAX_PENDING_FRAMES = 64  # per sim: older frames nobody asked for are dropped (bounded memory)


RESET_RETRY_S = 2.0  # a reset frame not here by then is asked for again (the window doubles)


class RosEnvTimeout(TimeoutError):
    def __init__(self, namespace: str, missing: list[str], waited_s: float):
        self.namespace, self.missing = namespace, missing
        super().__init__(
            f"sim '{namespace or '/'}' did not answer within {waited_s:.1f} s: waiting for "
            f"{', '.join(f'{namespace}/{t}' for t in missing)} (is the sim running, in lockstep "
            "mode, on the same ROS_DOMAIN_ID?)"
        )


def _ns(ns: str) -> str:
    ns = ns.strip()
    return "" if ns in ("", "/") else "/" + ns.strip("/")


_TERM, _TRUNC = COL_FIELDS["terminated"], COL_FIELDS["truncated"]


class RosVectorEnv:
    """The robots of several sims behind topics, stepped together; `env.VectorEnv`'s interface.

    slots: robots per sim (None: each sim's `num_envs` parameter, asked over ROS). With
    connect=False that question waits for `connect()` (num_envs is known after it)."""

    def __init__(
        self,
        namespaces: list[str],
        suite: str = "env2",
        goal_lidar: bool = False,
        timeout_s: float = 5.0,
        node_name: str = "ros_env",
        slots: list[int] | None = None,
        connect: bool = True,
    ):
        # Two nodes: `io` is only ever read through the wait set (never spun, or an executor
        # would take its messages); `ctl` holds the service clients and is spun for responses.
        # Helper nodes: a leading underscore hides them from `node list`, as ROS 2 does; their
        # names hold whatever `-r __node:=` the process has (a learner names them after itself).
        self.node = fixed_name_node(f"_{node_name}_io")
        self.ctl = fixed_name_node(f"_{node_name}_ctl")
        node = self.node
        self.namespaces = [_ns(n) for n in namespaces]
        if len(set(self.namespaces)) != len(self.namespaces):
            raise ValueError(f"duplicate sim namespaces in {namespaces}")
        self.timeout_s = timeout_s
        # Whether each step answers the command sent for the frame before (lockstep), so a
        # received command other than the sent one is a filter's intervention; a realtime sim
        # steps on the newest command or its brake, so the learner turns this off there.
        self.check_commands = True
        self.interventions = 0  # steps whose command a filter replaced (check_commands)
        self.cfg = suite_config(suite, goal_lidar=goal_lidar)
        self.single_observation_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (self.cfg.obs_dim,), np.float64
        )
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float64)
        self.inbox = Inbox(node)
        for i, ns in enumerate(self.namespaces):
            # taken serialized and read by convert.decode_step_batch_cdr (the hot path)
            self.inbox.subscribe(i, PointCloud2, f"{ns}/{C.STEP_BATCH}", C.STEP_QOS, raw=True)
        self.reset_clients = [
            self.ctl.create_client(Trigger, f"{ns}/{C.RESET_SRV}") for ns in self.namespaces
        ]
        self.slots: list[int] | None = None
        self.trace = None  # a ros.trace.TickTrace: frames taken, commands sent (learner_node)
        self.timeouts = 0
        self.reset_retries = 0  # resets asked again because their first frame never came
        # Episodes that ended terminated (not timed out): the point-goal world ends one only
        # when a goal cannot be placed, so these are mostly the sims' e-stops (the
        # early-terminated MDP, sim_node).
        self.terminated_episodes = 0
        if connect:
            self.connect(slots)

    @property
    def connected(self) -> bool:
        return self.slots is not None

    def connect(self, slots: list[int] | None = None) -> None:
        """Learn each sim's robot count (`slots`, or its `num_envs` parameter asked over
        ROS: RosEnvTimeout if a sim does not answer) and set up the env slots."""
        if slots is None:
            slots = [self._robots_of(ns) for ns in self.namespaces]
        if len(slots) != len(self.namespaces) or any(int(b) < 1 for b in slots):
            raise ValueError(f"slots must give >= 1 robot per sim, got {slots}")
        self.slots = [int(b) for b in slots]
        self.offsets = np.concatenate([[0], np.cumsum(self.slots)]).astype(int)
        self.num_envs = int(self.offsets[-1])
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        # A robot of its own gets the standard cmd_vel (what a driver or recorder expects);
        # a batched sim one cmd_batch for all its robots.
        self.cmd_pubs = [
            self.node.create_publisher(TwistStamped, f"{ns}/{C.CMD_VEL}", C.CMD_QOS)
            if b == 1
            else self.node.create_publisher(PointCloud2, f"{ns}/{C.CMD_BATCH}", C.CMD_QOS)
            for ns, b in zip(self.namespaces, self.slots, strict=True)
        ]
        # per sim: stamp -> (rows, is a start frame), validated
        self._pending: list[dict[int, tuple[np.ndarray, bool]]] = [{} for _ in self.namespaces]
        self.last_stamp = np.full(len(self.namespaces), -1, dtype=np.int64)
        self.tasks = np.full(self.num_envs, -1, dtype=np.int64)
        self.episode_return = np.zeros(self.num_envs)
        self.episode_cost = np.zeros(self.num_envs)
        self.episode_length = np.zeros(self.num_envs, dtype=np.int64)

    def _robots_of(self, ns: str) -> int:
        """A sim's `num_envs` parameter (its robot count), asked over ROS."""
        req = GetParameters.Request(names=["num_envs"])
        end = time.monotonic() + self.timeout_s
        while True:
            try:
                res = call_service(
                    self.ctl,
                    GetParameters,
                    f"{ns}/sim/get_parameters",
                    req,
                    min(2.0, self.timeout_s),
                )
                break
            except ToolError:
                if STOP.requested:
                    raise StopRequested from None
                if time.monotonic() > end:
                    raise RosEnvTimeout(
                        ns, ["sim/get_parameters (service)"], self.timeout_s
                    ) from None
        value = res.values[0] if res.values else None
        if value is None or value.type != 2 or value.integer_value < 1:  # 2: PARAMETER_INTEGER
            raise RosEnvTimeout(ns, ["a num_envs parameter (is it a cmaml_ros sim?)"], 0.0)
        return int(value.integer_value)

    def sim_slots(self, i: int) -> slice:
        """The env slots of sim i."""
        return slice(int(self.offsets[i]), int(self.offsets[i + 1]))

    # --- frames -------------------------------------------------------------------------------
    def _drain(self, timeout_s: float) -> None:
        for i, data in self.inbox.wait(timeout_s):
            frames = self._pending[i]
            stamp, rows, start = decode_step_batch_cdr(data, self.slots[i])
            frames[stamp] = (rows, start)
            if self.trace is not None:
                self.trace.row("frame", stamp, time.perf_counter())
            if len(frames) > MAX_PENDING_FRAMES:
                for old in sorted(frames)[: len(frames) - MAX_PENDING_FRAMES]:
                    del frames[old]

    def _next_frames(
        self, sims: list[int], after: np.ndarray, until: float | None = None
    ) -> dict[int, tuple[int, np.ndarray, bool]]:
        """Wait until every sim in `sims` has a frame newer than after[i] (the oldest such is
        taken, older ones dropped); with `until` (a monotonic time), return what has come
        by then instead of timing out."""
        deadline = time.monotonic() + self.timeout_s
        got: dict[int, tuple[int, np.ndarray, bool]] = {}
        while True:
            for i in sims:
                if i not in got:
                    newer = [s for s in self._pending[i] if s > after[i]]
                    if newer:
                        stamp = min(newer)
                        got[i] = (stamp, *self._pending[i][stamp])
                        for s in [s for s in self._pending[i] if s <= stamp]:
                            del self._pending[i][s]
            if len(got) == len(sims):
                return got
            now = time.monotonic()
            if until is not None and now >= until and not STOP.requested:
                return got
            if now >= deadline or STOP.requested:
                i = next(j for j in sims if j not in got)
                self.timeouts += 1
                if STOP.requested:
                    raise StopRequested
                raise RosEnvTimeout(self.namespaces[i], [C.STEP_BATCH], self.timeout_s)
            self._drain(max(0.0, min(0.05, deadline - now, (until or deadline) - now)))

    # --- the VectorEnv interface ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Ask every sim for a new episode of every robot; return the first observations."""
        if not self.connected:
            self.connect()
        for i, client in enumerate(self.reset_clients):
            end = time.monotonic() + self.timeout_s
            while not client.wait_for_service(timeout_sec=0.1):  # short waits: Ctrl-C stays prompt
                if STOP.requested:
                    raise StopRequested
                if time.monotonic() > end:
                    raise RosEnvTimeout(
                        self.namespaces[i], [C.RESET_SRV + " (service)"], self.timeout_s
                    )
        # Our command writer must have matched each sim's reader before a first command, or
        # that command is lost (a writer delivers to the readers it has matched).
        end = time.monotonic() + self.timeout_s
        for i, pub in enumerate(self.cmd_pubs):
            while pub.get_subscription_count() < 1:
                if STOP.requested:
                    raise StopRequested
                if time.monotonic() > end:
                    raise RosEnvTimeout(
                        self.namespaces[i], [pub.topic_name + " (no sim reader)"], self.timeout_s
                    )
                self._drain(0.05)
        # Everything already here predates the reset. A restarted sim counts its frames from 0
        # again, so the reset frame is recognised by its content, not by a newer stamp.
        self._drain(0.0)
        for frames in self._pending:
            frames.clear()
        before = np.full(len(self.namespaces), -1, dtype=np.int64)
        futures = [c.call_async(Trigger.Request()) for c in self.reset_clients]
        frames = self._wait_reset_frames(futures, before)
        obs = np.zeros((self.num_envs, self.cfg.obs_dim))
        for i, (stamp, rows) in frames.items():
            sl = self.sim_slots(i)
            obs[sl] = rows[:, COL_OBS : COL_OBS + OBS_DIM]
            self.tasks[sl] = rows[:, COL_FIELDS["task"]]
            self.last_stamp[i] = stamp
        self.episode_return[:] = self.episode_cost[:] = 0.0
        self.episode_length[:] = 0
        return obs, {"task": self.tasks.copy()}

    def _wait_responses(self, futures: dict[int, object], deadline: float) -> None:
        while not all(f.done() for f in futures.values()):
            rclpy.spin_once(self.ctl, timeout_sec=0.05)
            self._drain(0.0)
            if STOP.requested:
                raise StopRequested
            if time.monotonic() > deadline:
                i = next(j for j, f in futures.items() if not f.done())
                raise RosEnvTimeout(
                    self.namespaces[i], [C.RESET_SRV + " (no response)"], self.timeout_s
                )

    @staticmethod
    def _episode_of(future) -> int | None:
        """The episode a sim's reset response names ('episode N starts now'), if any."""
        words = str(getattr(future.result(), "message", "")).split()
        if len(words) >= 2 and words[0] == "episode" and words[1].isdigit():
            return int(words[1])
        return None

    def _wait_reset_frames(self, futures, before) -> dict[int, tuple[int, np.ndarray]]:
        deadline = time.monotonic() + self.timeout_s
        self._wait_responses(dict(enumerate(futures)), deadline)
        # The reset frame: a start frame of all the sim's robots, robot 0 in the episode the
        # response names (a frame of an earlier reset, delivered late by DDS's
        # retransmission, is not it). A reliable sample reaches only the readers matched
        # when it is written, so a reset frame published before this reader had matched the
        # sim's writer is lost for good (the service answers through its own, already
        # matched, endpoints): a sim whose reset frame has not come within RESET_RETRY_S
        # (doubling) is asked again.
        expected = {i: self._episode_of(f) for i, f in enumerate(futures)}
        out: dict[int, tuple[int, np.ndarray]] = {}
        pending = list(range(len(self.namespaces)))
        after = before.copy()
        window = RESET_RETRY_S
        retry_at = time.monotonic() + window
        while pending:
            frames = self._next_frames(pending, after, until=min(retry_at, deadline))
            for i, (stamp, rows, start) in frames.items():
                if (
                    start
                    and rows.shape[0] == self.slots[i]
                    and expected[i] in (None, int(rows[0, COL_FIELDS["episode"]]))
                ):
                    out[i] = (stamp, rows)
                after[i] = stamp
            pending = [i for i in pending if i not in out]
            now = time.monotonic()
            if pending and now >= retry_at:
                if now >= deadline:
                    raise RosEnvTimeout(
                        self.namespaces[pending[0]],
                        [C.STEP_BATCH + " (reset frame)"],
                        self.timeout_s,
                    )
                self.reset_retries += len(pending)
                again = {i: self.reset_clients[i].call_async(Trigger.Request()) for i in pending}
                self._wait_responses(again, deadline)
                expected.update({i: self._episode_of(f) for i, f in again.items()})
                window *= 2
                retry_at = time.monotonic() + window
        return out

    def step(self, actions):
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)
        sims = list(range(len(self.namespaces)))
        sending = time.perf_counter() if self.trace is not None else 0.0
        for i in sims:
            stamp, a = int(self.last_stamp[i]), actions[self.sim_slots(i)]
            self.cmd_pubs[i].publish(
                command_message(stamp, a[0]) if self.slots[i] == 1 else command_batch_cdr(stamp, a)
            )
        if self.trace is not None:
            self.trace.row("cmd_out", int(self.last_stamp[0]), sending)
            self.trace.maybe_flush()
        frames = self._next_frames(sims, self.last_stamp)
        for i, (stamp, _rows, start) in frames.items():
            if start:
                raise RosEnvTimeout(
                    self.namespaces[i], [C.STEP_BATCH + " (a step frame, got a start frame)"], 0.0
                )
            self.last_stamp[i] = stamp
        # Every sim's step frame has one row per slot in slot order, so the env's rows are
        # the sims' rows one after another, and each output is one column read (a copy:
        # the frames' rows are read-only views on the received bytes).
        rows = frames[0][1] if len(sims) == 1 else np.concatenate([frames[i][1] for i in sims])
        obs = rows[:, COL_OBS : COL_OBS + OBS_DIM].copy()
        reward = rows[:, COL_FIELDS["reward"]].copy()
        term, trunc = rows[:, _TERM] > 0.5, rows[:, _TRUNC] > 0.5
        info = {k: rows[:, COL_FIELDS[k]].copy() for k in C.COST_FIELDS}
        info["goal_met"] = rows[:, COL_FIELDS["goal_met"]] > 0.5
        info["held"] = rows[:, COL_HELD] > 0.5  # held still by an e-stop: not to learn from
        if self.check_commands:
            # A safety filter between here and the sim (safety_filter.py) replaced the command
            # where the sim received another than the one sent (it clips to [-1, 1] as the
            # sim does; both are float64 on the wire, so an untouched command is equal).
            received = rows[:, COL_CMD : COL_CMD + 2]
            differs = np.abs(received - np.clip(actions, -1.0, 1.0)).max(axis=1) > 1e-9
            info["intervened"] = differs & ~info["held"]
            self.interventions += int(info["intervened"].sum())
        self.episode_return += reward
        self.episode_cost += info["cost"]
        self.episode_length += 1
        done = term | trunc
        self.terminated_episodes += int(term.sum())
        if done.any():
            record_episode_ends(info, done, obs, self)
            ending = [i for i in sims if done[self.sim_slots(i)].any()]
            for i, (stamp, rows, start) in self._next_frames(ending, self.last_stamp).items():
                off = int(self.offsets[i])
                want = np.flatnonzero(done[self.sim_slots(i)])
                got = rows[:, COL_SLOT].astype(int)
                if not start or not np.array_equal(got, want):
                    raise RosEnvTimeout(
                        self.namespaces[i],
                        [
                            f"{C.STEP_BATCH} (a start frame of robots {want.tolist()}, got "
                            f"{got.tolist()})"
                        ],
                        0.0,
                    )
                obs[off + got] = rows[:, COL_OBS : COL_OBS + OBS_DIM]  # the new episodes' first
                self.tasks[off + got] = rows[:, COL_FIELDS["task"]]
                self.last_stamp[i] = stamp
        info["task"] = self.tasks.copy()
        return obs, reward, term, trunc, info

    def close(self) -> None:
        if self.trace is not None:
            self.trace.close()
        self.ctl.destroy_node()
        self.node.destroy_node()
