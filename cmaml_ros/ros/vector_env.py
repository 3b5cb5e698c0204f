"""A VectorEnv whose step goes through ROS topics: one slot per sim namespace.

`RosVectorEnv(node, namespaces, suite)` has the interface of `cmaml_ros.env.VectorEnv`
(same-step auto-reset, `info["cost"]`, `final_obs`, `episode`), so every algorithm of `rl/`
and `meta/` runs through ROS unchanged. `step` publishes one `cmd_vel` per sim (stamped
with the frame it answers) and waits, with a wait set, for each sim's next complete frame;
if that frame ends an episode it also waits for the sim's next frame, the new episode's
first. Every wait has a deadline: `RosEnvTimeout` names the sim and the missing topics.
"""

from __future__ import annotations

import time
from collections import defaultdict

import gymnasium
import numpy as np
from geometry_msgs.msg import TwistStamped
from gymnasium.vector.utils import batch_space
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from cmaml_ros.env import suite_config
from cmaml_ros.env.point_goal import record_episode_ends
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import command_message, decode_step, stamp_ns
from cmaml_ros.ros.session import STOP, Inbox, StopRequested

STEP_TYPES = {C.STEP: JointState}  # the hot path: one message per frame (contract.STEP)
MAX_PENDING_FRAMES = 64  # per sim: older incomplete frames are dropped (bounded memory)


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


class RosVectorEnv:
    """B sims behind topics, stepped together; the interface of `env.VectorEnv`."""

    def __init__(
        self,
        namespaces: list[str],
        suite: str = "env2",
        goal_lidar: bool = False,
        timeout_s: float = 5.0,
        node_name: str = "ros_env",
    ):
        import rclpy

        # Two nodes: `io` is only ever read through the wait set (never spun, or an executor
        # would take its messages); `ctl` holds the reset clients and is spun for responses.
        self.node = rclpy.create_node(f"{node_name}_io")
        self.ctl = rclpy.create_node(f"{node_name}_ctl")
        node = self.node
        self.namespaces = [_ns(n) for n in namespaces]
        if len(set(self.namespaces)) != len(self.namespaces):
            raise ValueError(f"duplicate sim namespaces in {namespaces}")
        self.num_envs = len(self.namespaces)
        self.cfg = suite_config(suite, goal_lidar=goal_lidar)
        self.single_observation_space = gymnasium.spaces.Box(
            -np.inf, np.inf, (self.cfg.obs_dim,), np.float32
        )
        self.single_action_space = gymnasium.spaces.Box(-1.0, 1.0, (2,), np.float64)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.timeout_s = timeout_s
        self.inbox = Inbox(node)
        for i, ns in enumerate(self.namespaces):
            for topic, typ in STEP_TYPES.items():
                self.inbox.subscribe((i, topic), typ, f"{ns}/{topic}", C.STEP_QOS)
        self.cmd_pubs = [
            node.create_publisher(TwistStamped, f"{ns}/{C.CMD_VEL}", C.CMD_QOS)
            for ns in self.namespaces
        ]
        self.reset_clients = [
            self.ctl.create_client(Trigger, f"{ns}/{C.RESET_SRV}") for ns in self.namespaces
        ]
        self._pending: list[dict[int, dict]] = [defaultdict(dict) for _ in self.namespaces]
        self.last_stamp = np.full(self.num_envs, -1, dtype=np.int64)
        self.tasks = np.full(self.num_envs, -1, dtype=np.int64)
        self.episode_return = np.zeros(self.num_envs)
        self.episode_cost = np.zeros(self.num_envs)
        self.episode_length = np.zeros(self.num_envs, dtype=np.int64)
        self.timeouts = 0
        self.reset_retries = 0  # resets asked again because their first frame never came
        # Episodes that ended terminated (not timed out): the point-goal world never ends one
        # itself, so these are the sims' e-stops (the early-terminated MDP, sim_node).
        self.terminated_episodes = 0

    # --- frames -------------------------------------------------------------------------------
    def _drain(self, timeout_s: float) -> None:
        for (i, topic), msg in self.inbox.wait(timeout_s):
            frames = self._pending[i]
            frames[stamp_ns(msg)][topic] = msg
            if len(frames) > MAX_PENDING_FRAMES:
                for old in sorted(frames)[: len(frames) - MAX_PENDING_FRAMES]:
                    del frames[old]

    def _complete_after(self, i: int, after: int):
        frames = self._pending[i]
        for stamp in sorted(frames):
            if stamp > after and len(frames[stamp]) == len(STEP_TYPES):
                return stamp, frames[stamp]
        return None

    def _next_frames(
        self, envs: list[int], after: np.ndarray, until: float | None = None
    ) -> dict[int, tuple[int, dict]]:
        """Wait until every env in `envs` has a complete frame newer than after[i]; with
        `until` (a monotonic time), return what has come by then instead of timing out."""
        deadline = time.monotonic() + self.timeout_s
        got: dict[int, tuple[int, dict]] = {}
        while True:
            for i in envs:
                if i not in got:
                    c = self._complete_after(i, int(after[i]))
                    if c is not None:
                        got[i] = c
                        for s in [s for s in self._pending[i] if s <= c[0]]:
                            del self._pending[i][s]
            if len(got) == len(envs):
                return got
            now = time.monotonic()
            if until is not None and now >= until and not STOP.requested:
                return got
            if now >= deadline or STOP.requested:
                i = next(j for j in envs if j not in got)
                newest = max(self._pending[i], default=None)
                have = set(self._pending[i][newest]) if newest is not None else set()
                self.timeouts += 1
                if STOP.requested:
                    raise StopRequested
                raise RosEnvTimeout(
                    self.namespaces[i], sorted(set(STEP_TYPES) - have), self.timeout_s
                )
            self._drain(max(0.0, min(0.05, deadline - now, (until or deadline) - now)))

    @staticmethod
    def _decode(msgs: dict) -> tuple[np.ndarray, dict, dict]:
        return decode_step(msgs[C.STEP])

    # --- the VectorEnv interface ------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Ask every sim for a new episode and return the first observations."""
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
                        self.namespaces[i], [C.CMD_VEL + " (no sim reader)"], self.timeout_s
                    )
                self._drain(0.05)
        # Everything already here predates the reset. A restarted sim counts its frames from 0
        # again, so the reset frame is recognised by episode_step == 0, not by a newer stamp.
        self._drain(0.0)
        for frames in self._pending:
            frames.clear()
        before = np.full(self.num_envs, -1, dtype=np.int64)
        futures = [c.call_async(Trigger.Request()) for c in self.reset_clients]
        frames = self._wait_reset_frames(futures, before)
        obs = np.zeros((self.num_envs, self.cfg.obs_dim), dtype=np.float32)
        for i, (stamp, msgs) in frames.items():
            obs[i], step, _ = self._decode(msgs)
            self.last_stamp[i] = stamp
            self.tasks[i] = int(step["task"])
        self.episode_return[:] = self.episode_cost[:] = 0.0
        self.episode_length[:] = 0
        return obs, {"task": self.tasks.copy()}

    def _wait_responses(self, futures: dict[int, object], deadline: float) -> None:
        import rclpy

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

    def _wait_reset_frames(self, futures, before):
        deadline = time.monotonic() + self.timeout_s
        self._wait_responses(dict(enumerate(futures)), deadline)
        # The reset frame is the first frame of the episode the response names (a frame of
        # an earlier reset, delivered late by DDS's retransmission, is not it).
        expected = {i: self._episode_of(f) for i, f in enumerate(futures)}
        # The first frame of the new episode: episode_step 0 and newer than anything before.
        # A reliable sample reaches only the readers matched when it is written, so a reset
        # frame published before this reader had matched the sim's step writer is lost for
        # good (the service answers through its own, already matched, endpoints): a sim whose
        # reset frame has not come within RESET_RETRY_S (doubling) is asked again.
        out = {}
        pending = list(range(self.num_envs))
        after = before.copy()
        window = RESET_RETRY_S
        retry_at = time.monotonic() + window
        while pending:
            frames = self._next_frames(pending, after, until=min(retry_at, deadline))
            for i, (stamp, msgs) in frames.items():
                _, step, _ = decode_step(msgs[C.STEP])
                if step["episode_step"] == 0 and expected[i] in (None, int(step["episode"])):
                    out[i] = (stamp, msgs)
                after[i] = stamp
            pending = [i for i in pending if i not in out]
            now = time.monotonic()
            if pending and now >= retry_at:
                if now >= deadline:
                    raise RosEnvTimeout(
                        self.namespaces[pending[0]], [C.STEP + " (reset frame)"], self.timeout_s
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
        for i, pub in enumerate(self.cmd_pubs):
            pub.publish(command_message(int(self.last_stamp[i]), actions[i]))
        frames = self._next_frames(list(range(self.num_envs)), self.last_stamp)
        b = self.num_envs
        obs = np.zeros((b, self.cfg.obs_dim), dtype=np.float32)
        reward = np.zeros(b)
        term = np.zeros(b, dtype=bool)
        trunc = np.zeros(b, dtype=bool)
        info = {k: np.zeros(b) for k in C.COST_FIELDS}
        info["goal_met"] = np.zeros(b, dtype=bool)
        for i, (stamp, msgs) in frames.items():
            obs[i], step, cost = self._decode(msgs)
            self.last_stamp[i] = stamp
            reward[i] = step["reward"]
            term[i], trunc[i] = step["terminated"] > 0.5, step["truncated"] > 0.5
            info["goal_met"][i] = step["goal_met"] > 0.5
            for k in C.COST_FIELDS:
                info[k][i] = cost[k]
        self.episode_return += reward
        self.episode_cost += info["cost"]
        self.episode_length += 1
        done = term | trunc
        self.terminated_episodes += int(term.sum())
        if done.any():
            record_episode_ends(info, done, obs, self)
            envs = [int(i) for i in np.flatnonzero(done)]
            for i, (stamp, msgs) in self._next_frames(envs, self.last_stamp).items():
                obs[i], step, _ = self._decode(msgs)  # the sim's next episode, first frame
                self.last_stamp[i] = stamp
                self.tasks[i] = int(step["task"])
        info["task"] = self.tasks.copy()
        return obs, reward, term, trunc, info

    def close(self) -> None:
        self.ctl.destroy_node()
        self.node.destroy_node()
