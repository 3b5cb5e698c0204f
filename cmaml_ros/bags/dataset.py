"""Episodes and transitions from recorded bags: what the learner saw and did, exactly.

The sim publishes one `<ns>/step` frame per env step (sensor_msgs/JointState, contract
STEP_MSG_FIELDS); the learner answers the frame stamped s with a `<ns>/cmd_vel` stamped s (the
action a_s); the next frame carries the reward, cost and flags of that action and obs_{s+1}. At
an episode's end the sim publishes the final frame (terminated / truncated set) and then the
next episode's first frame, which no command answers in between. So transition k of an episode
is (frame k's obs, command stamped with frame k's stamp, frame k+1's reward / cost / flags /
obs), for k = 0 .. final - 1.

`iter_episodes(paths)` streams: each bag's messages are read in log-time order (several bags
are read one after another, each its own run: their sims are never merged, whatever their
namespaces; a bag's split files follow each other; bags whose recorder was killed are
recovered, with a warning), and only the open episodes of each namespace are held in memory. Frames and commands
are matched by stamp, not by arrival order, and an episode is closed only after the next
one has begun and a command newer than its frames has been read (see LAG_FRAMES), so a
command that reached the recorder after later frames still counts. `complete_only=True`
yields only episodes from the first frame (episode_step 0) to a
terminated / truncated frame with every frame and command present; `complete_only=False` also
yields partial ones (every transition whose two frames and command were recorded).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from geometry_msgs.msg import TwistStamped
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState

from cmaml_ros.bags.mcap_io import Channel, iter_messages
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import OBS_DIM, MessageError, decode_step

JOINT_STATE = "sensor_msgs/msg/JointState"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
# An episode closes once LAG_FRAMES frames of a newer one have come and a command for a frame
# newer than its own has been read: one learner's commands reach the recorder in order, so
# every command of the episode is in by then, however the recorder batched its reads (it
# drains one topic's queue, then the next: a command can be logged many frames after its
# frame). MAX_LAG_FRAMES bounds the wait where no such command ever comes (no learner).
LAG_FRAMES = 3
MAX_LAG_FRAMES = 2_000
MAX_PENDING_COMMANDS = 100_000  # per namespace; commands no recorded frame claims are dropped


@dataclass
class JointStateView:
    """The fields of a JointState that `convert.decode_step` and the dataset read."""

    stamp_ns: int
    name: list | tuple
    position: np.ndarray


def _deserialize(raw: bytes, msg_type):
    """rclpy's CDR deserializer (the one the nodes use; faster than rosbags' and than our old
    hand parser for JointState); MessageError for bytes that are not a `msg_type`."""
    try:
        return deserialize_message(bytes(raw), msg_type)
    except Exception as e:  # rclpy raises RMWError (or a TypeError) on bytes that do not fit
        raise MessageError(
            f"not a valid {msg_type.__name__} (CDR): {type(e).__name__}: {e}"
        ) from None


def _stamp(m) -> int:
    return int(m.header.stamp.sec) * 1_000_000_000 + int(m.header.stamp.nanosec)


def parse_joint_state(raw: bytes) -> JointStateView:
    """A serialized sensor_msgs/JointState's stamp, names and positions."""
    m = _deserialize(raw, JointState)
    return JointStateView(_stamp(m), m.name, np.frombuffer(m.position, dtype=np.float64).copy())


def parse_twist_stamped(raw: bytes) -> tuple[int, np.ndarray]:
    """(stamp ns, [linear.x, angular.z]) of a serialized geometry_msgs/TwistStamped."""
    m = _deserialize(raw, TwistStamped)
    return _stamp(m), np.array([m.twist.linear.x, m.twist.angular.z], dtype=np.float64)


@dataclass
class Episode:
    """One episode of one sim (namespace) as the learner saw it; T transitions."""

    namespace: str  # "" for a sim in the root namespace, else e.g. "/robot1"
    task: int
    episode: int  # the sim's episode counter
    obs: np.ndarray  # (T, 60) float32: obs_k (frame k)
    action: np.ndarray  # (T, 2) float64: the command answering frame k, as sent
    reward: np.ndarray  # (T,) float64: of that action (frame k+1)
    cost: np.ndarray  # (T,) float64: the cost indicator of that action (frame k+1)
    terminated: np.ndarray  # (T,) bool (frame k+1)
    truncated: np.ndarray  # (T,) bool (frame k+1)
    next_obs: np.ndarray  # (T, 60) float32: obs_{k+1}; the final frame's obs at the end
    stamps: np.ndarray  # (T,) int64 ns: frame k's stamp (= its command's stamp)
    complete: bool = True  # first frame to terminated / truncated, nothing missing

    def __len__(self) -> int:
        return len(self.reward)


@dataclass
class _Frame:
    stamp: int
    obs: np.ndarray
    reward: float
    cost: float
    terminated: bool
    truncated: bool


class _EpisodeBuf:
    __slots__ = ("episode", "final", "frames", "idle", "newest", "task")

    def __init__(self, episode: int, task: int):
        self.episode, self.task = episode, task
        self.frames: dict[int, _Frame] = {}
        self.final: int | None = None
        self.idle = 0
        self.newest = -1  # the newest frame stamp


class _Namespace:
    """Assembles the episodes of one sim from its frames and commands."""

    def __init__(self, namespace: str, complete_only: bool):
        self.namespace, self.complete_only = namespace, complete_only
        self.open: dict[int, _EpisodeBuf] = {}
        self.cmds: dict[int, np.ndarray] = {}
        self.newest_cmd = -1  # the newest stamp a command answered

    def command(self, stamp: int, action: np.ndarray) -> None:
        self.cmds[stamp] = action
        self.newest_cmd = max(self.newest_cmd, stamp)
        if len(self.cmds) > MAX_PENDING_COMMANDS:
            del self.cmds[next(iter(self.cmds))]

    def frame(self, obs: np.ndarray, step: dict, cost: dict, stamp: int) -> list[Episode]:
        out = []
        ep, k = int(step["episode"]), int(step["episode_step"])
        buf = self.open.get(ep)
        if buf is not None and k == 0 and 0 in buf.frames:  # a restarted sim reuses the number
            out.append(self._close(self.open.pop(ep)))
            buf = None
        if buf is None:
            buf = self.open[ep] = _EpisodeBuf(ep, int(step["task"]))
        term, trunc = step["terminated"] > 0.5, step["truncated"] > 0.5
        buf.frames[k] = _Frame(stamp, obs, step["reward"], cost["cost"], term, trunc)
        buf.newest = max(buf.newest, stamp)
        buf.idle = 0
        if term or trunc:
            buf.final = k if buf.final is None else min(buf.final, k)
        for other in list(self.open.values()):
            if other is not buf:
                other.idle += 1
                answered = self.newest_cmd > other.newest
                if (other.idle > LAG_FRAMES and answered) or other.idle > MAX_LAG_FRAMES:
                    out.append(self._close(self.open.pop(other.episode)))
        return [e for e in out if e is not None]

    def close_all(self) -> list[Episode]:
        out = [self._close(b) for b in self.open.values()]
        self.open.clear()
        return [e for e in out if e is not None]

    def _close(self, buf: _EpisodeBuf) -> Episode | None:
        frames, cmds = buf.frames, self.cmds
        actions = {k: cmds.pop(f.stamp) for k, f in frames.items() if f.stamp in cmds}
        final = buf.final
        last = final if final is not None else max(frames)
        ks = [k for k in range(last) if k in frames and k + 1 in frames and k in actions]
        complete = final is not None and len(ks) == final
        if not ks or (self.complete_only and not complete):
            return None
        nxt = [frames[k + 1] for k in ks]
        return Episode(
            namespace=self.namespace,
            task=buf.task,
            episode=buf.episode,
            obs=np.stack([frames[k].obs for k in ks]),
            action=np.stack([actions[k] for k in ks]),
            reward=np.array([f.reward for f in nxt], dtype=np.float64),
            cost=np.array([f.cost for f in nxt], dtype=np.float64),
            terminated=np.array([f.terminated for f in nxt], dtype=bool),
            truncated=np.array([f.truncated for f in nxt], dtype=bool),
            next_obs=np.stack([f.obs for f in nxt]),
            stamps=np.array([frames[k].stamp for k in ks], dtype=np.int64),
            complete=complete,
        )


def _norm_ns(ns: str) -> str:
    ns = ns.strip()
    return "" if ns in ("", "/") else "/" + ns.strip("/")


def _split(topic: str) -> tuple[str, str]:
    ns, _, leaf = topic.rpartition("/")
    return ns, leaf


def iter_episodes(
    paths, namespace: str | None = None, complete_only: bool = True
) -> Iterator[Episode]:
    """Episodes of one or several bags (directories or .mcap files), streamed in log-time
    order; memory holds only the open episodes of each namespace. See the module doc."""
    want_ns = None if namespace is None else _norm_ns(namespace)

    def want(ch: Channel) -> bool:
        ns, leaf = _split(ch.topic)
        if want_ns is not None and ns != want_ns:
            return False
        return (leaf == C.STEP and ch.msgtype == JOINT_STATE) or (
            leaf == C.CMD_VEL and ch.msgtype == TWIST_STAMPED
        )

    bad: dict[str, int] = {}
    # One bag at a time: two recordings are two runs, whose sims may share a namespace and
    # stamps (every run starts at frame 0); merged, their frames would be taken for one sim's.
    for path in [paths] if isinstance(paths, str | Path) else list(paths):
        sims: dict[str, _Namespace] = {}
        for ch, _t, _pt, raw in iter_messages([path], want):
            ns, leaf = _split(ch.topic)
            sim = sims.get(ns)
            if sim is None:
                sim = sims[ns] = _Namespace(ns, complete_only)
            try:
                if leaf == C.CMD_VEL:
                    sim.command(*parse_twist_stamped(raw))
                    continue
                msg = parse_joint_state(raw)
                obs, step, cost = decode_step(msg)
            except MessageError:
                bad[ch.topic] = bad.get(ch.topic, 0) + 1
                continue
            yield from sim.frame(obs, step, cost, msg.stamp_ns)
        for sim in sims.values():
            yield from sim.close_all()
    for topic, n in bad.items():
        warnings.warn(
            f"{topic}: {n} messages are not valid contract messages; skipped", stacklevel=2
        )


FIELDS = ("obs", "action", "reward", "cost", "terminated", "truncated", "next_obs", "stamps")


def transitions(
    paths, namespace: str | None = None, complete_only: bool = True
) -> dict[str, np.ndarray]:
    """Every transition of `iter_episodes(...)` concatenated: the Episode fields, plus
    `episode` and `task` (int64) per transition."""
    parts: dict[str, list] = {k: [] for k in (*FIELDS, "episode", "task")}
    for e in iter_episodes(paths, namespace, complete_only):
        for k in FIELDS:
            parts[k].append(getattr(e, k))
        parts["episode"].append(np.full(len(e), e.episode, dtype=np.int64))
        parts["task"].append(np.full(len(e), e.task, dtype=np.int64))
    empty = {
        "obs": np.zeros((0, OBS_DIM), np.float32),
        "next_obs": np.zeros((0, OBS_DIM), np.float32),
        "action": np.zeros((0, 2)),
        "reward": np.zeros(0),
        "cost": np.zeros(0),
        "terminated": np.zeros(0, bool),
        "truncated": np.zeros(0, bool),
        "stamps": np.zeros(0, np.int64),
        "episode": np.zeros(0, np.int64),
        "task": np.zeros(0, np.int64),
    }
    return {k: np.concatenate(v) if v else empty[k] for k, v in parts.items()}
