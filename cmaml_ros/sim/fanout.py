"""The sim's outputs: every topic a frame goes out on, and who listens.

A frame is one row per robot (msgs_py/convert's batch layout). It goes out as the batch
message, and on each robot's standard topics (step, lidar, imu, pose, odom, ...) only while
someone listens to them; /tf, /clock and the layout markers likewise. One robot's topics are
made at start, in the sim's namespace (as a robot driver's would be); a batched sim makes
robot i's under `robot<i>/` once the graph shows someone subscribing. The URDF and the static
frames are latched once.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import (
    COL_FIELDS,
    COL_OBS,
    COL_SLOT,
    FRAME_TOPIC_TYPES,
    OBS_DIM,
    Frame,
    clock_message,
    episode_message,
    frame_messages,
    layout_markers,
    step_batch_cdr,
    to_time,
)
from cmaml_ros.msgs_py.tf import frame_prefixes, tf_message, tf_static_message
from cmaml_ros.msgs_py.urdf import robot_urdf

# The per-robot topics of a batched sim are made when a subscriber appears on the graph;
# the graph is looked at this often (and the subscription counts refreshed).
LISTEN_REFRESH_S = 0.5
_F = COL_FIELDS  # column of each step and cost field in a batch row


class FrameFanout:
    def __init__(self, node, io, num_envs: int, publish_step: Callable[[], bool], trace=None):
        """node: the sim's node (latched and status topics); io: its helper node (the frame
        topics); publish_step: whether the `step` message goes out (a parameter)."""
        self.node, self.io, self.num_envs = node, io, num_envs
        self._publish_step, self.trace = publish_step, trace
        self.env = None  # the VectorEnv whose frames go out (set by the sim at each rebuild)
        self.frame = 0
        b = num_envs
        # (slot, topic) -> publisher (topics: FRAME_TOPIC_TYPES, EPISODE, MARKERS)
        self.pubs: dict[tuple[int, str], object] = {}
        self.robot_ns = [""] if b == 1 else [C.ROBOT_NS.format(i) + "/" for i in range(b)]
        self._wanted: dict[str, tuple[int, str]] = {}
        for i, pre in enumerate(self.robot_ns):
            for t in (*FRAME_TOPIC_TYPES, C.EPISODE, C.MARKERS):
                self._wanted[io.resolve_topic_name(pre + t)] = (i, t)
        if b == 1:
            for key in self._wanted.values():
                self._make_pub(key)
        self.batch_pub = io.create_publisher(PointCloud2, C.STEP_BATCH, C.STEP_PUB_QOS)
        self.clock_pub = io.create_publisher(Clock, C.CLOCK, C.STEP_PUB_QOS)
        self._markers_at: list = [None] * b  # per robot: the goal and vases last published
        # the robot's URDF, latched (robot_state_publisher's topic): RViz / Foxglove draw it
        self.description_pub = node.create_publisher(String, C.ROBOT_DESCRIPTION, C.LATCHED_QOS)
        self.description_pub.publish(String(data=robot_urdf()))
        # the frame tree (msgs_py/tf.py): static once, latched; odom -> base_link per frame
        # while /tf has a reader
        self.tf_prefixes = frame_prefixes(b)
        self.tf_pub = io.create_publisher(TFMessage, C.TF, C.TF_QOS)
        self.tf_static_pub = node.create_publisher(TFMessage, C.TF_STATIC, C.TF_STATIC_QOS)
        self.tf_static_pub.publish(tf_static_message(to_time(0), self.tf_prefixes))
        self.published_at: dict[int, float] = {}  # stamp -> when its frame went out
        self._listened_at = -1.0
        self._listened_robots: dict[int, list[str]] = {}
        self._batch_listened = self._clock_listened = self._tf_listened = False

    @property
    def stamp(self) -> int:
        """The newest frame's stamp (ns of sim time)."""
        return round(self.frame * self.env.cfg.dt_s * 1e9)

    def relisten(self) -> None:
        """Look at the graph again before the next frame (an episode's first frame goes to
        every reader there is now)."""
        self._listened_at = -1.0

    def step_readers(self) -> int:
        """Readers matched by robot 0's `step` writer (DDS delivers a reliable sample only to
        readers matched when it is written: a recorder waits for this, not a sleep)."""
        pub = self.pubs.get((0, C.STEP))
        return pub.get_subscription_count() if pub is not None else 0

    def _make_pub(self, key: tuple[int, str]):
        i, t = key
        name = self.robot_ns[i] + t
        if t == C.EPISODE:
            pub = self.io.create_publisher(DiagnosticArray, name, C.STATUS_QOS)
        elif t == C.MARKERS:
            pub = self.io.create_publisher(MarkerArray, name, C.LATCHED_QOS)
        else:
            pub = self.io.create_publisher(FRAME_TOPIC_TYPES[t], name, C.STEP_PUB_QOS)
        self.pubs[key] = pub
        if t == C.MARKERS and self.env is not None:
            self.markers(i, force=True)
        return pub

    def _listened(self) -> dict[int, list[str]]:
        """Per robot, the frame topics with subscribers (refreshed every LISTEN_REFRESH_S):
        nobody listening, nothing built. A batched sim makes a robot's publisher when the
        graph first shows that topic (someone subscribed)."""
        now = time.monotonic()
        if now - self._listened_at > LISTEN_REFRESH_S:
            if self.num_envs > 1:
                for name, _types in self.io.get_topic_names_and_types():
                    key = self._wanted.get(name)
                    if key is not None and key not in self.pubs:
                        self._make_pub(key)
            listened: dict[int, list[str]] = {}
            for (i, t), pub in self.pubs.items():
                if t in FRAME_TOPIC_TYPES and pub.get_subscription_count() > 0:
                    if t != C.STEP or self._publish_step():
                        listened.setdefault(i, []).append(t)
            self._listened_robots = listened
            self._batch_listened = self.batch_pub.get_subscription_count() > 0
            self._clock_listened = self.clock_pub.get_subscription_count() > 0
            self._tf_listened = self.tf_pub.get_subscription_count() > 0
            self._listened_at = now
        return self._listened_robots

    def episode_event(self, i: int, event: str, info: dict) -> None:
        pub = self.pubs.get((i, C.EPISODE))
        if pub is not None:
            pub.publish(episode_message(self.stamp, event, info))

    def _vases(self, i: int) -> np.ndarray:
        w = self.env.world
        qp = w.index.vase_qpos
        return w.qpos[i][qp[:, :3]] if len(qp) else np.zeros((0, 3))  # x, y, yaw

    def markers(self, i: int, force: bool = False) -> None:
        """Robot i's layout on `markers` (latched): at every reset, and when the goal
        respawns or a vase has moved more than 1 cm since the last message."""
        pub = self.pubs.get((i, C.MARKERS))
        if pub is None:
            return
        w, cfg = self.env.world, self.env.cfg
        goal, vases = w.goal_xy[i].copy(), self._vases(i)
        if not force and self._markers_at[i] is not None:
            g0, v0 = self._markers_at[i]
            if np.array_equal(goal, g0) and (
                not len(vases) or np.abs(vases[:, :2] - v0[:, :2]).max() <= 0.01
            ):
                return
        self._markers_at[i] = (goal, vases)
        pub.publish(
            layout_markers(
                self.stamp,
                w.hazards_xy[i],
                cfg.hazard_size_m,
                vases,
                cfg.vase_half_size_m,
                goal,
                cfg.goal_size_m,
            )
        )

    def publish(self, rows: np.ndarray, poses, velocities) -> None:
        """One frame (a new stamp): the batch message and each listened robot's topics.
        poses, velocities: functions giving every robot's (B, 3) pose (x, y, yaw) and
        velocity, called only when some robot's topics or /tf are listened to."""
        self.frame += 1
        stamp = self.stamp
        listened = self._listened()
        published = time.perf_counter()  # (the command latency counts from here)
        if self._batch_listened:
            self.batch_pub.publish(step_batch_cdr(stamp, rows))  # serialized (convert.py)
        max_dist = self.env.cfg.lidar_max_dist_m
        if listened or self._tf_listened:
            poses, velocities = poses(), velocities()
        if self._tf_listened:
            robots = [int(r) for r in rows[:, COL_SLOT]]
            self.tf_pub.publish(tf_message(to_time(stamp), poses, self.tf_prefixes, robots))
        if listened:
            for row in rows:
                i = int(row[COL_SLOT])
                topics = listened.get(i)
                if not topics:
                    continue
                f = Frame(
                    row[COL_OBS : COL_OBS + OBS_DIM],
                    float(row[_F["reward"]]),
                    {k: float(row[_F[k]]) for k in C.COST_FIELDS},
                    bool(row[_F["terminated"]]),
                    bool(row[_F["truncated"]]),
                    int(row[_F["episode_step"]]),
                    int(row[_F["episode"]]),
                    int(row[_F["task"]]),
                    bool(row[_F["goal_met"]]),
                    tuple(float(v) for v in poses[i]),
                    tuple(float(v) for v in velocities[i]),
                )
                for topic, msg in frame_messages(f, stamp, max_dist, topics).items():
                    self.pubs[(i, topic)].publish(msg)
        if self._clock_listened:
            self.clock_pub.publish(clock_message(stamp))
        self.published_at[stamp] = published
        if self.trace is not None:
            self.trace.row("pub", stamp, published)
        if len(self.published_at) > 256:
            self.published_at.pop(next(iter(self.published_at)))
