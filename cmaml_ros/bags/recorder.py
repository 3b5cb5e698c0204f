"""Record topics to a rosbag2 directory with MCAP storage: `python -m cmaml_ros.bags.recorder`.

Raw (serialized) subscriptions: the CDR bytes are written as received, never decoded and
re-encoded (log time = when taken, publish time = the sample's source timestamp). Each topic's
QoS is recorded as its publishers offer it (metadata.yaml and MCAP channel metadata, as rosbag2
writes them). Crash-safe (`mcap_io.BagWriter`): completed chunks reach the OS at least every
`flush_s` seconds, so a SIGKILL loses at most that much; SIGINT / SIGTERM close the bag with a
valid footer and `metadata.yaml`.

ROS parameters: `out` (bag directory, must not exist; '' = a new `runs/bag_<timestamp>` per
run, as rosbag2 names its bags: `files.stamped`), `topics` (list; empty = every topic
found), `discover_s` (how often to look for new topics; they join as they appear),
`max_bag_size` (bytes per file, 0 = no split), `max_bag_duration` (seconds per file, 0 = no
split), `compression` ('lz4' | 'zstd' | 'none' = '': MCAP chunk compression), `flush_s` (0.5),
`chunk_size` (bytes, 1 MiB), `batch_s` (0.01: after taking a batch, let the next gather in the
readers' queues (depth 1000) this long; fewer wake-ups, about a third of the CPU at 600 frames/s).

It accounts for itself on `/recorder/status` (latched): per topic the messages received, those
flushed to disk (a SIGKILL loses at most the rest) and the publishers matched, so a test or a
launcher waits for those events instead of sleeping. Its parameters are its node's, answered
from a thread of their own (`session.ParamServer`) while it records.
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C during the imports below still exits cleanly
    from cmaml_ros.ros import boot as _boot

    _boot.install()

import dataclasses
import sys
import time
from pathlib import Path

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.typesys import Stores, get_typestore

from cmaml_ros.bags.mcap_io import BagWriter, qos_dict
from cmaml_ros.files import stamped
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.ros.calls import message_class
from cmaml_ros.ros.params import declare, param
from cmaml_ros.ros.session import (
    READY_LINE,
    STOP,
    NodeConfigError,
    ParamServer,
    TakenByHand,
    close_node,
    exit_now,
    ros_session,
)

SKIP = {"/rosout", "/parameter_events", "/" + C.RECORDER_STATUS}
STATUS_S = 0.5  # how often the status is published while counts change
RECORDER_DEPTH = 1000  # our reader's history: a recorder descheduled for a moment loses nothing


def _qos_for(node, topic: str) -> tuple[QoSProfile, list[dict]]:
    """Subscribe as the publishers offer (reliable / transient-local when all offer it); the
    offered profiles in rosbag2's metadata layout."""
    infos = node.get_publishers_info_by_topic(topic)
    reliable = bool(infos) and all(i.qos_profile.reliability == 1 for i in infos)
    latched = bool(infos) and all(i.qos_profile.durability == 1 for i in infos)
    if latched:
        base = C.LATCHED_QOS
    elif reliable:
        base = QoSProfile(depth=RECORDER_DEPTH, reliability=ReliabilityPolicy.RELIABLE)
    else:
        base = QoSProfile(depth=RECORDER_DEPTH, reliability=ReliabilityPolicy.BEST_EFFORT)
    return base, [qos_dict(i.qos_profile) for i in infos]


def record(
    out: Path,
    topics: list[str],
    discover_s: float = 1.0,
    max_s: float = 0.0,
    *,
    compression: str = "",
    max_bag_size: int = 0,
    max_bag_duration: float = 0.0,
    flush_s: float = 0.5,
    chunk_size: int = 1 << 20,
    batch_s: float = 0.01,
    node=None,
) -> dict:
    """Record until SIGINT / SIGTERM (or max_s); returns the message count per topic.
    node: the recorder's node (its caller's, closed by it); None: one of its own."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    writer = BagWriter(
        out,
        compression=compression,
        chunk_bytes=chunk_size,
        flush_s=flush_s,
        max_bag_size=max_bag_size,
        max_bag_duration_s=max_bag_duration,
        typestore=typestore,
    )
    own = node is None
    node = rclpy.create_node("recorder") if own else node
    taken = TakenByHand()  # read below with a wait set, never by the node's executor
    log = node.get_logger()
    status_pub = node.create_publisher(DiagnosticArray, "/" + C.RECORDER_STATUS, C.LATCHED_QOS)
    last_status: tuple = ()
    last_status_t = -1e9
    print(f"{READY_LINE} recorder", file=sys.stderr, flush=True)
    known: set[str] = set()
    subs: list = []  # (subscription, topic id)
    counts: dict[str, int] = {}
    lost: dict[int, int] = {}  # per topic id: samples DDS reports lost (message-lost events)
    ws = None
    events: list = []
    by_ptr: dict = {}
    t_start = time.monotonic()
    last_discovery = -1e9
    last_t = 0

    def publish_status(now: float) -> None:
        nonlocal last_status, last_status_t
        if now - last_status_t < STATUS_S:
            return
        key = (
            tuple(writer.counts.items()),
            tuple(writer.flushed.items()),
            tuple(lost.items()),
            len(subs),
        )
        matched = [s.get_publisher_count() for s, _tid in subs]
        if (key, matched) == last_status:
            return
        last_status, last_status_t = (key, matched), now
        by_id = {t.id: t.topic for t in writer.topics}
        msg = DiagnosticArray()
        msg.header.stamp = node.get_clock().now().to_msg()
        for (_s, tid), m in zip(subs, matched, strict=True):
            values = {
                "received": writer.counts[tid],
                "flushed": writer.flushed[tid],
                "matched": m,
                "lost": lost[tid],
            }
            msg.status.append(
                DiagnosticStatus(
                    name=by_id[tid],
                    hardware_id="recorder",
                    values=[KeyValue(key=k, value=str(v)) for k, v in values.items()],
                )
            )
        status_pub.publish(msg)

    def discover() -> bool:
        added = False
        for name, types in node.get_topic_names_and_types():
            if name in known or name in SKIP or (topics and name not in topics):
                continue
            if not node.get_publishers_info_by_topic(name):
                continue  # only subscribers so far: subscribe once we know what is offered
            known.add(name)
            msgtype = types[0]
            if msgtype not in typestore.fielddefs:
                log.warning(f"not recording {name}: {msgtype} is not a stock Jazzy type")
                continue
            qos, offered = _qos_for(node, name)
            tid = writer.add_topic(name, msgtype, offered)
            lost[tid] = 0

            def on_lost(info, tid=tid):
                lost[tid] += int(info.total_count_change)

            sub = node.create_subscription(
                _cls(msgtype),
                name,
                lambda _m: None,
                qos,
                raw=True,
                callback_group=taken,
                event_callbacks=SubscriptionEventCallbacks(
                    message_lost=on_lost, use_default_callbacks=False
                ),
            )
            subs.append((sub, tid))
            counts[name] = 0
            added = True
        return added

    try:
        while not STOP.requested and (max_s <= 0 or time.monotonic() - t_start < max_s):
            now = time.monotonic()
            if now - last_discovery > discover_s:
                if discover():
                    ws = None
                last_discovery = now
            publish_status(now)
            if not subs:
                time.sleep(0.05)
                continue
            if ws is None:
                events = [h for s, _tid in subs for h in s.event_handlers]
                ws = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, len(events), node.context.handle)
                by_ptr = {s.handle.pointer: (s, tid) for s, tid in subs}
            ws.clear_entities()
            for s, _tid in subs:
                ws.add_subscription(s.handle)
            for h in events:
                h.add_to_wait_set(ws)
            ws.wait(50_000_000)
            for h in events:  # message-lost events (the only callbacks registered)
                if h.is_ready(ws) and (data := h.take_data()) is not None:
                    h.callback(data)
            for ptr in ws.get_ready_entities("subscription"):
                s, tid = by_ptr[ptr]
                take, typ = s.handle.take_message, s.msg_type
                while (got := take(typ, True)) is not None:
                    raw, info = got
                    t = time.time_ns()
                    if t < last_t:  # keep each file in log-time order even if the clock steps
                        t = last_t
                    last_t = t
                    writer.write(
                        tid,
                        t,
                        raw,
                        info.get("source_timestamp") or t,
                        (info.get("publication_sequence_number") or 0) & 0xFFFFFFFF,
                    )
            writer.tick()
            if batch_s > 0:  # let messages gather in the readers' queues: fewer wake-ups
                time.sleep(batch_s)
    finally:
        by_name = {t.id: t.topic for t in writer.topics}
        writer.custom_data.update(
            {f"dds_lost:{by_name[tid]}": str(n) for tid, n in lost.items() if n}
        )
        writer.close()
        if own:
            close_node(node)
    by_id = {t.id: t.topic for t in writer.topics}
    for tid, n in writer.counts.items():
        counts[by_id[tid]] = n
    return {"counts": counts, "files": [f.path for f in writer.files]}


def _cls(msgtype: str):
    return message_class(msgtype)


@dataclasses.dataclass
class RecorderParams:
    """The recorder's ROS parameters (docs/reference.md is generated from them)."""

    out: str = param(
        "",
        "bag directory (new; an existing one is refused; '': a new "
        "runs/bag_YYYY_MM_DD-HH_MM_SS each run, as rosbag2 names its bags)",
    )
    topics: list = param([""], "topics to record; [''] = all")
    discover_s: float = param(1.0, "how often to look for new topics (s)", lo=0.0)
    max_bag_size: int = param(0, "split at this many bytes; 0: never", lo=0)
    max_bag_duration: float = param(0.0, "split after this many s; 0: never", lo=0.0)
    # lz4 by default: a real recording's chunks 3.7x smaller at the plain writer's speed
    # (zstd 4.5x, 0.9x the speed; `cmaml-ros bench bag`, docs/bags.md)
    compression: str = param(
        "lz4",
        "MCAP chunk compression ('' = 'none')",
        choices=("", "none", "zstd", "lz4"),
    )
    flush_s: float = param(0.5, "close and flush a chunk this often (s; > 0)", lo=0.0)
    chunk_size: int = param(1 << 20, "chunk size (bytes; > 0)", lo=0)
    batch_s: float = param(0.01, "pause after each batch taken (s)", lo=0.0)


def main(argv: list[str] | None = None) -> int:
    with ros_session(argv if argv is not None else sys.argv):
        # One node, whose parameters are the recorder's own: `param get /recorder out` asks it
        node = rclpy.create_node("recorder")
        try:
            prm = declare(node, RecorderParams)
        except NodeConfigError as e:
            print(f"recorder: {e}", file=sys.stderr)
            close_node(node)
            return 2
        p = dataclasses.asdict(prm)
        out = Path(p["out"]) if p["out"] else stamped("runs/bag")
        topics = [t for t in p["topics"] if t]
        compression = "" if p["compression"] in ("", "none") else p["compression"]
        problems = []
        if float(p["flush_s"]) <= 0 or int(p["chunk_size"]) <= 0:
            problems.append("flush_s and chunk_size must be > 0")
        if out.exists():
            problems.append(f"{out} exists; refusing to overwrite a bag")
        if problems:
            print(f"recorder: {'; '.join(problems)}", file=sys.stderr)
            close_node(node)
            return 2
        print(f"recorder: recording to {out}", flush=True)
        served = ParamServer(node)
        try:
            result = record(
                out,
                topics,
                float(p["discover_s"]),
                compression=compression,
                max_bag_size=int(p["max_bag_size"]),
                max_bag_duration=float(p["max_bag_duration"]),
                flush_s=float(p["flush_s"]),
                chunk_size=int(p["chunk_size"]),
                batch_s=float(p["batch_s"]),
                node=node,
            )
        finally:
            served.close()
            close_node(node)
        counts = result["counts"]
        print(
            f"recorder: wrote {sum(counts.values())} messages on {len(counts)} topics to {out} "
            f"({len(result['files'])} file{'s' if len(result['files']) != 1 else ''})",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    exit_now(main())
