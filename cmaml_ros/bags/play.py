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

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from cmaml_ros.bags.mcap_io import BagError, Channel, iter_messages
from cmaml_ros.ros_util import Stop

CLOCK = "/clock"


def qos_from_recorded(offered: list[dict], min_depth: int = 1000) -> QoSProfile:
    """A publisher QoS close to what was offered when the topic was recorded."""
    # Nothing recorded: reliable, as rosbag2 plays by default (it matches every subscriber).
    reliable = not offered or all(q.get("reliability") == "reliable" for q in offered)
    latched = bool(offered) and all(q.get("durability") == "transient_local" for q in offered)
    depth = max([int(q.get("depth", 0) or 0) for q in offered] + [1])
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth if latched else max(depth, min_depth),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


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
    import rclpy
    from rosgraph_msgs.msg import Clock

    from cmaml_ros.tools import message_class

    if not as_fast_as_possible and not rate > 0:
        raise BagError(f"rate must be > 0, got {rate}")
    wanted = set(topics or [])

    def want(ch: Channel) -> bool:
        return not wanted or ch.topic in wanted

    node = rclpy.create_node("bag_player")
    pubs: dict[str, object] = {}
    counts: dict[str, int] = {}
    clock_pub = node.create_publisher(
        Clock, CLOCK, QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    )
    bag_has_clock = False
    last_clock = None
    t_wall0 = t_log0 = None
    try:
        for ch, log_time, _pub_time, data in iter_messages(paths, want):
            if Stop.requested:
                break
            pub = pubs.get(ch.topic)
            if pub is None:
                if ch.topic == CLOCK:
                    bag_has_clock, pub = True, clock_pub
                else:
                    try:
                        cls = message_class(ch.msgtype)
                    except Exception as e:
                        raise BagError(
                            f"cannot replay {ch.topic}: type {ch.msgtype} is unknown ({e})"
                        ) from None
                    pub = node.create_publisher(cls, ch.topic, qos_from_recorded(ch.offered_qos))
                    if wait_for_subscribers_s > 0:
                        waited = _wait_subscribed(pub, ch.topic, wait_for_subscribers_s)
                        if t_wall0 is not None:  # keep the schedule: the wait is not bag time
                            t_wall0 += waited
                pubs[ch.topic] = pub
                counts.setdefault(ch.topic, 0)
            if t_wall0 is None:
                time.sleep(start_delay_s)  # discovery of the new publishers
                t_wall0, t_log0 = time.monotonic(), log_time
            if not as_fast_as_possible:
                due = t_wall0 + (log_time - t_log0) / 1e9 / rate
                while (wait := due - time.monotonic()) > 0 and not Stop.requested:
                    time.sleep(min(wait, 0.1))
            if clock and not bag_has_clock and log_time != last_clock:
                sec, nsec = divmod(int(log_time), 1_000_000_000)
                msg = Clock()
                msg.clock.sec, msg.clock.nanosec = sec, nsec
                clock_pub.publish(msg)
                last_clock = log_time
            pub.publish(data)  # serialized bytes, published as they were recorded
            counts[ch.topic] += 1
            if progress is not None:
                progress(ch.topic)
        time.sleep(0.2)  # let reliable writers deliver the last samples before teardown
    finally:
        node.destroy_node()
    return counts


def _wait_subscribed(pub, topic: str, timeout_s: float) -> float:
    t0 = time.monotonic()
    while pub.get_subscription_count() == 0:
        if time.monotonic() - t0 > timeout_s or Stop.requested:
            raise BagError(f"no subscriber on {topic} within {timeout_s:.0f} s")
        time.sleep(0.05)
    return time.monotonic() - t0
