"""Record topics to a rosbag2 directory with MCAP storage: `python -m cmaml_ros.bags.recorder`.

Raw (serialized) subscriptions: the CDR bytes are written as received, never decoded and
re-encoded. Each topic's QoS is recorded as offered. SIGINT / SIGTERM close the bag with a
valid footer and `metadata.yaml`. Arguments (ROS parameters): `out` (bag directory, must not
exist), `topics` (list; empty = every topic found), `discover_s` (how long to look for
topics before and while recording, new topics join as they appear).
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C during the imports below still exits cleanly
    from cmaml_ros import _boot

    _boot.install()

import sys
import time
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.qos import QoSProfile
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cmaml_ros.msgs_py import contract as C
from cmaml_ros.ros_util import Inbox, Stop, exit_now, ros_session

SKIP = {"/rosout", "/parameter_events"}


def _qos_for(node, topic: str) -> tuple[QoSProfile, list[Qos]]:
    """Subscribe as the publisher offers (reliable / transient-local when all offer it)."""
    infos = node.get_publishers_info_by_topic(topic)
    reliable = bool(infos) and all(i.qos_profile.reliability == 1 for i in infos)
    latched = bool(infos) and all(i.qos_profile.durability == 1 for i in infos)
    base = (
        C.LATCHED_QOS
        if latched
        else (C.STEP_QOS if reliable else QoSProfile(depth=100, reliability=2))
    )
    offered = [
        Qos(
            history=QosHistory.KEEP_LAST,
            depth=int(i.qos_profile.depth),
            reliability=QosReliability.RELIABLE
            if i.qos_profile.reliability == 1
            else QosReliability.BEST_EFFORT,
            durability=QosDurability.TRANSIENT_LOCAL
            if i.qos_profile.durability == 1
            else QosDurability.VOLATILE,
            deadline=QosTime(0, 0),
            lifespan=QosTime(0, 0),
            liveliness=QosLiveliness.AUTOMATIC,
            liveliness_lease_duration=QosTime(0, 0),
            avoid_ros_namespace_conventions=False,
        )
        for i in infos
    ]
    return base, offered


def record(out: Path, topics: list[str], discover_s: float = 2.0, max_s: float = 0.0) -> dict:
    typestore = get_typestore(Stores.ROS2_JAZZY)
    node = rclpy.create_node("recorder")
    inbox = Inbox(node)
    conns = {}
    counts: dict[str, int] = {}
    writer = Writer(out, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    t_start = time.monotonic()
    last_discovery = -1e9

    def discover():
        for name, types in node.get_topic_names_and_types():
            if name in conns or name in SKIP or (topics and name not in topics):
                continue
            msgtype = types[0]
            if msgtype not in typestore.fielddefs:
                node.get_logger().warning(
                    f"not recording {name}: {msgtype} is not a stock Jazzy type"
                )
                conns[name] = None
                continue
            qos, offered = _qos_for(node, name)
            conns[name] = writer.add_connection(
                name, msgtype, typestore=typestore, offered_qos_profiles=offered
            )
            counts[name] = 0
            sub = node.create_subscription(_cls(msgtype), name, lambda _m: None, qos, raw=True)
            inbox.subs.append(sub)
            inbox.keys.append(name)
            inbox._ws = None

    try:
        while not Stop.requested and (max_s <= 0 or time.monotonic() - t_start < max_s):
            if time.monotonic() - last_discovery > discover_s:
                rclpy.spin_once(node, timeout_sec=0.0)
                discover()
                last_discovery = time.monotonic()
            if not inbox.subs:
                time.sleep(0.05)
                continue
            for topic, raw in inbox.wait(0.05):
                conn = conns.get(topic)
                if conn is not None:
                    writer.write(conn, time.time_ns(), raw)
                    counts[topic] += 1
    finally:
        writer.close()
        node.destroy_node()
    return counts


def _cls(msgtype: str):
    from cmaml_ros.tools import message_class

    return message_class(msgtype)


def main(argv: list[str] | None = None) -> int:
    with ros_session(argv if argv is not None else sys.argv):
        node = rclpy.create_node("recorder_params")
        node.declare_parameter(
            "out", "runs/bag", ParameterDescriptor(description="bag directory (new)")
        )
        node.declare_parameter(
            "topics", [""], ParameterDescriptor(description="topics; [''] = all")
        )
        node.declare_parameter(
            "discover_s", 1.0, ParameterDescriptor(description="discovery period")
        )
        out = Path(node.get_parameter("out").value)
        topics = [t for t in node.get_parameter("topics").value if t]
        discover_s = float(node.get_parameter("discover_s").value)
        node.destroy_node()
        if out.exists():
            print(f"recorder: {out} exists; refusing to overwrite a bag", file=sys.stderr)
            return 2
        counts = record(out, topics, discover_s)
        print(
            f"recorder: wrote {sum(counts.values())} messages on {len(counts)} topics to {out}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    exit_now(main())
