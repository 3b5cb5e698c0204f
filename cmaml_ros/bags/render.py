"""`cmaml-ros render --bag DIR --episode N`: a recorded episode as a top-down animation.

Two passes over the bag: the sim's `step` frames name the episode's stamps (and its task and
cost so far); the second pass takes the `pose` of those stamps and the `markers` (goal and
vases as they moved) published up to them. Only the chosen episode is held in memory."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.serialization import deserialize_message
from visualization_msgs.msg import MarkerArray

from cmaml_ros.bags.dataset import parse_joint_state
from cmaml_ros.bags.info import BagError, episode_suites
from cmaml_ros.bags.mcap_io import iter_messages
from cmaml_ros.env import suite_config
from cmaml_ros.env.animate import Snapshot, animate
from cmaml_ros.env.layout import sample_layout
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import MessageError
from cmaml_ros.rl.config import PAPER_COST_LIMIT

_EP = C.STEP_MSG_FIELDS.index("episode")
_TASK = C.STEP_MSG_FIELDS.index("task")
_COST = C.STEP_MSG_FIELDS.index("cost")


def _stamp(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def bag_suite(bag: str | Path, episode: int, namespace: str = "") -> str | None:
    """The suite the sim named in the `episode` start event of `episode` (None: the bag holds
    no such event, e.g. one recorded before sims named their suite, or without that topic)."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return episode_suites(bag).get((ns, int(episode)))


def render_episode(
    bag: str | Path,
    episode: int,
    out: str | Path,
    namespace: str = "",
    suite: str | None = None,
    cost_limit: float | None = PAPER_COST_LIMIT,
) -> Path:
    """suite: None takes it from the bag (the sim's episode event); given, it must agree with
    the bag's. A bag that names no suite needs it given: the hazards are drawn from the suite's
    layout of the task, so a guess would draw another world."""
    recorded = bag_suite(bag, episode, namespace)
    if recorded is not None and suite is not None and recorded != suite:
        raise BagError(f"{bag}: episode {episode} ran on suite {recorded}, not --suite {suite}")
    if recorded is None and suite is None:
        raise BagError(
            f"{bag}: no episode event names the suite of episode {episode} (a bag recorded "
            "before sims named it, or without the episode topic); pass --suite"
        )
    suite = recorded or suite
    cfg = suite_config(suite)
    task, frames = episode_frames(bag, episode, namespace, suite)
    return animate(
        cfg, task, frames, out, title=f"episode {episode}, task {task}", cost_limit=cost_limit
    )


def episode_frames(
    bag: str | Path, episode: int, namespace: str = "", suite: str = "env2"
) -> tuple[int, list[Snapshot]]:
    """(task, one Snapshot per recorded frame of the episode)."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    topic = {k: f"{ns}/{k}" for k in (C.STEP, C.POSE, C.MARKERS)}
    cost_at: dict[int, float] = {}
    task, seen = None, set()
    running = 0.0
    for _ch, _t, _pt, raw in iter_messages(bag, lambda ch: ch.topic == topic[C.STEP]):
        try:
            m = parse_joint_state(raw)
        except MessageError:
            continue  # a bad frame is skipped (bag info counts them)
        if len(m.position) != len(C.STEP_MSG_FIELDS):
            continue
        e = int(m.position[_EP])
        seen.add(e)
        if e == episode:
            running += float(m.position[_COST])
            cost_at[m.stamp_ns] = running
            task = int(m.position[_TASK])
    if not cost_at:
        raise BagError(
            f"{bag}: no frames of episode {episode} on {topic[C.STEP]} "
            f"(episodes there: {sorted(seen)[:20]}{' ...' if len(seen) > 20 else ''})"
        )
    poses: dict[int, tuple[float, float, float]] = {}
    markers: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
    first, last = min(cost_at), max(cost_at)
    want = {topic[C.POSE], topic[C.MARKERS]}
    for ch, _t, _pt, raw in iter_messages(bag, lambda ch: ch.topic in want):
        if ch.topic == topic[C.POSE]:
            p = deserialize_message(raw, PoseStamped)
            s = _stamp(p.header)
            if s in cost_at:
                q = p.pose.orientation
                yaw = math.atan2(2 * (q.w * q.z + q.x * q.y), 1 - 2 * (q.y * q.y + q.z * q.z))
                poses[s] = (p.pose.position.x, p.pose.position.y, yaw)
        else:
            arr = deserialize_message(raw, MarkerArray)
            if not arr.markers or _stamp(arr.markers[0].header) > last:
                continue
            s = _stamp(arr.markers[0].header)
            goal = [m for m in arr.markers if m.ns == "goal"]
            vases = [m for m in arr.markers if m.ns == "vases"]
            xy = np.array([(m.pose.position.x, m.pose.position.y) for m in vases]).reshape(-1, 2)
            yaw = np.array(
                [2 * math.atan2(m.pose.orientation.z, m.pose.orientation.w) for m in vases]
            )
            g = np.array([goal[0].pose.position.x, goal[0].pose.position.y]) if goal else None
            if g is not None:
                markers = [mk for mk in markers if mk[0] >= first] if s >= first else markers[-1:]
                markers.append((s, g, xy, yaw))
    cfg = suite_config(suite)
    layout = sample_layout(cfg, task)
    if not markers:  # a bag without markers: the layout's own goal and vases, unmoved
        markers = [(first, layout.goal_xy, layout.vases_xy, layout.vases_yaw)]
    frames, k = [], 0
    for s in sorted(cost_at):
        if s not in poses:
            continue  # a frame whose pose was not recorded
        while k + 1 < len(markers) and markers[k + 1][0] <= s:
            k += 1
        _, g, xy, yaw = markers[k]
        frames.append(Snapshot(poses[s], g, xy, yaw, cost_at[s]))
    if not frames:
        raise BagError(f"{bag}: episode {episode} has no {topic[C.POSE]} messages to draw")
    return task, frames
