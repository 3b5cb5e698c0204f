"""`cmaml-ros bag play DIR`: republish a bag's messages on their topics, with `/clock`.

The recorded bytes go out as they are (serialized publishing: no decode / re-encode), each
topic with the QoS its publishers offered when it was recorded (reliability, durability;
the history depth is at least `min_depth` so a fast replay does not overrun a reliable
reader). Timing follows the log times, scaled by `rate`, or as fast as possible. `/clock`:
the bag's own `/clock` messages if it has them (the sim's time), otherwise one message per
distinct log time, so `use_sim_time` nodes (a learner, the safety monitor) run against the
bag as they would against a live sim.
"""

from __future__ import annotations

import time
from pathlib import Path

import rclpy
import yaml
from rclpy._rclpy_pybind11 import RCLError
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from cmaml_ros.bags.mcap_io import BagError, Channel, iter_messages, open_bag
from cmaml_ros.ros.calls import message_class
from cmaml_ros.ros.session import STOP, close_node

CLOCK = "/clock"


def qos_from_recorded(offered: list[dict], min_depth: int = 1000) -> QoSProfile:
    """A publisher QoS close to what was offered when the topic was recorded.

    Reliable volatile topics are played KEEP_ALL: a reliable KEEP_LAST writer drops a sample
    that a slow reader has not acknowledged once its history is full, while a KEEP_ALL writer
    keeps it and `publish` waits (flow control against the readers' acknowledgements), so
    a KEEP_ALL reader gets every sample at any rate. Latched topics keep their depth (late
    joiners get the last N, as recorded); best-effort ones stay best-effort (depth min_depth).
    """
    # Nothing recorded: reliable, as rosbag2 plays by default (it matches every subscriber).
    # (rosbag2 Jazzy writes the names, older writers the enum numbers: 1 = reliable / latched)
    reliable = not offered or all(q.get("reliability") in ("reliable", 1) for q in offered)
    latched = bool(offered) and all(q.get("durability") in ("transient_local", 1) for q in offered)
    depth = max([int(q.get("depth", 0) or 0) for q in offered] + [1])
    keep_all = reliable and not latched
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if keep_all else HistoryPolicy.KEEP_LAST,
        depth=depth if latched else max(depth, min_depth),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def publish_blocking(pub, data: bytes) -> int:
    """Publish, waiting while a KEEP_ALL writer's history is full of unacknowledged samples
    (DDS answers such a write with a timeout after its max blocking time; we try again until
    it goes or Ctrl-C). Returns how many times the write had to wait."""
    waits = 0
    while True:
        try:
            pub.publish(data)
            return waits
        except RCLError:
            if STOP.requested:
                raise
            waits += 1


def play(
    paths: list[str | Path],
    rate: float = 1.0,
    as_fast_as_possible: bool = False,
    topics: list[str] | None = None,
    clock: bool = True,
    wait_for_subscribers_s: float = 0.0,
    start_delay_s: float = 0.5,
    progress=None,
) -> dict:
    """Publish the bags' messages (inside a ROS session). Returns counts per topic."""

    if not as_fast_as_possible and not rate > 0:
        raise BagError(f"rate must be > 0, got {rate}")
    wanted = set(topics or [])

    def want(ch: Channel) -> bool:
        return not wanted or ch.topic in wanted

    node = rclpy.create_node("bag_player")
    pubs: dict[str, object] = {}
    counts: dict[str, int] = {}
    clock_pub = node.create_publisher(
        Clock,
        CLOCK,
        QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE),
    )
    bag_has_clock = False
    last_clock = None
    t_wall0 = t_log0 = None

    def publisher_for(topic: str, msgtype: str, offered: list[dict]):
        nonlocal bag_has_clock
        if topic == CLOCK:
            bag_has_clock = True
            return clock_pub
        try:
            cls = message_class(msgtype)
        except Exception as e:
            raise BagError(f"cannot replay {topic}: type {msgtype} is unknown ({e})") from None
        return node.create_publisher(cls, topic, qos_from_recorded(offered))

    try:
        # Publishers for every topic metadata.yaml lists, before the first message: subscribers
        # match them all before playback starts (a recovered bag without metadata: on the way).
        for topic, msgtype, offered in _listed_topics(paths):
            if (not wanted or topic in wanted) and topic not in pubs:
                pubs[topic] = publisher_for(topic, msgtype, offered)
                counts.setdefault(topic, 0)
        if wait_for_subscribers_s > 0:
            for topic, pub in pubs.items():
                if topic != CLOCK:
                    _wait_subscribed(pub, topic, wait_for_subscribers_s)
        for ch, log_time, _pub_time, data in iter_messages(paths, want):
            if STOP.requested:
                break
            pub = pubs.get(ch.topic)
            if pub is None:
                pub = pubs[ch.topic] = publisher_for(ch.topic, ch.msgtype, ch.offered_qos)
                counts.setdefault(ch.topic, 0)
                if wait_for_subscribers_s > 0 and ch.topic != CLOCK:
                    waited = _wait_subscribed(pub, ch.topic, wait_for_subscribers_s)
                    time.sleep(start_delay_s)  # the reader's side of the match
                    if t_wall0 is not None:  # keep the schedule: the wait is not bag time
                        t_wall0 += waited + start_delay_s
            if t_wall0 is None:
                time.sleep(start_delay_s)  # discovery of the new publishers
                t_wall0, t_log0 = time.monotonic(), log_time
            if not as_fast_as_possible:
                due = t_wall0 + (log_time - t_log0) / 1e9 / rate
                while (wait := due - time.monotonic()) > 0 and not STOP.requested:
                    time.sleep(min(wait, 0.1))
            if clock and not bag_has_clock and log_time != last_clock:
                sec, nsec = divmod(int(log_time), 1_000_000_000)
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = sec, nsec
                publish_blocking(clock_pub, msg)
                last_clock = log_time
            # serialized bytes, published as they were recorded; waits while a reader lags
            publish_blocking(pub, data)
            counts[ch.topic] += 1
            if progress is not None:
                progress(ch.topic)
        # Reliable readers get everything before teardown: wait (bounded) until they acked.
        from rclpy.duration import Duration

        for pub in {id(p): p for p in pubs.values()}.values():
            if not STOP.requested:
                pub.wait_for_all_acked(Duration(seconds=10))
    finally:
        close_node(node)
    return counts


def _listed_topics(paths) -> list[tuple[str, str, list[dict]]]:
    """(topic, type, offered QoS) of every topic in the bags' metadata.yaml files."""

    out = []
    for p in paths:
        bag = open_bag(p)
        if not bag.has_metadata:
            continue
        for t in bag.metadata.get("topics_with_message_count") or []:
            md = t.get("topic_metadata", {}) if isinstance(t, dict) else {}
            offered = md.get("offered_qos_profiles", [])
            if isinstance(offered, str):  # rosbag2 and rosbags write it as a YAML string
                try:
                    offered = yaml.safe_load(offered) or []
                except yaml.YAMLError:
                    offered = []
            if isinstance(md.get("name"), str) and isinstance(md.get("type"), str):
                out.append((md["name"], md["type"], offered if isinstance(offered, list) else []))
    return out


def _wait_subscribed(pub, topic: str, timeout_s: float) -> float:
    t0 = time.monotonic()
    while pub.get_subscription_count() == 0:
        if time.monotonic() - t0 > timeout_s or STOP.requested:
            raise BagError(f"no subscriber on {topic} within {timeout_s:.0f} s")
        time.sleep(0.05)
    return time.monotonic() - t0
