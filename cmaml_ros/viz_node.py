"""Live Foxglove view of a sim: `python -m cmaml_ros.viz_node [--ros-args -p port:=8765 ...]`.

A Foxglove WebSocket server (the `foxglove-sdk` library) that streams the sim's topics as they
come, for the Foxglove app's "Open connection -> Foxglove WebSocket" (ws://127.0.0.1:8765):
every topic in `topics` (relative to `sim_namespace`; /tf and /tf_static are absolute, as
tf2 names them), forwarded as it is on the wire (CDR with its ros2msg schema, as
foxglove_bridge and an MCAP bag carry it), so the app decodes pose, odometry, the three lidar
scans, cost, the scene markers, the robot's URDF, the frame tree (map -> odom -> base_link ->
lidar: the 3D panel follows the robot and draws the scans where the lidar is) and the safety
status with its own ROS readers.
`config/foxglove/cmaml_ros.json` is a layout for it (and for bags). The server binds to
`host` (127.0.0.1: this machine only; the stream is not authenticated, docs/trust.md); port
0 picks a free port, and the bound one is in the log line "foxglove server on ws://...".
Each client's outgoing queue is bounded (`backlog` messages, oldest dropped first). A
WebSocket channel keeps no history, so the latched topics (scene, URDF, e-stop) are sent again
to each client that subscribes to them, as a transient-local ROS reader would get them.
A client must offer the WebSocket subprotocol `foxglove.sdk.v1` (or `foxglove.sdk.v1.1`): the
SDK refuses one that offers only the older `foxglove.websocket.v1` (HTTP 400), and offers no
setting to accept it (SUBPROTOCOLS below).
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C during the imports below still exits cleanly
    from cmaml_ros.ros import boot as _boot

    _boot.install()

import threading
from dataclasses import dataclass

import rclpy
import rclpy.executors
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState, LaserScan
from std_msgs.msg import Bool, String
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from cmaml_ros.msgs_py import contract as C
from cmaml_ros.ros.params import declare, param
from cmaml_ros.ros.session import STOP, NodeConfigError, exit_now, node_main

# The WebSocket subprotocols the SDK's server accepts (foxglove-sdk 0.30: its handshake
# knows only these two, and nothing in `start_server` adds another). A client that offers only
# the older ws-protocol name REFUSED_SUBPROTOCOL (older Foxglove Studio builds, the
# `foxglove-websocket` / ws-protocol clients) is refused with HTTP 400 "Missing expected
# sec-websocket-protocol header"; one that offers both gets foxglove.sdk.v1, whose frames are
# the same protocol's. tests/test_viz.py checks both against a real server.
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.sdk.v1.1")
REFUSED_SUBPROTOCOL = "foxglove.websocket.v1"

# What each forwardable topic is, and the QoS a reader of it needs (latched topics are
# transient-local: a late viewer still gets the scene, the URDF and the static frames).
TOPIC_TYPES = {
    C.TF: (TFMessage, C.TF_QOS),
    C.TF_STATIC: (TFMessage, C.TF_STATIC_QOS),
    C.POSE: (PoseStamped, C.STEP_QOS),
    C.ODOM: (Odometry, C.STEP_QOS),
    **{t: (LaserScan, C.STEP_QOS) for t in C.LIDAR_TOPICS},
    C.COST: (JointState, C.STEP_QOS),
    C.REWARD: (JointState, C.STEP_QOS),
    C.MARKERS: (MarkerArray, C.LATCHED_QOS),
    C.ROBOT_DESCRIPTION: (String, C.LATCHED_QOS),
    C.EPISODE: (DiagnosticArray, C.STATUS_QOS),
    C.ESTOP: (Bool, C.LATCHED_QOS),
    C.SAFETY_STATUS: (DiagnosticArray, C.STATUS_QOS),
    C.SAFETY_FILTER: (DiagnosticArray, C.STATUS_QOS),
    C.SAFETY_FILTER_MARKERS: (MarkerArray, C.STATUS_QOS),
    C.SIM_STATS: (DiagnosticArray, C.STATUS_QOS),
}
DEFAULT_TOPICS = [
    C.TF,
    C.TF_STATIC,
    C.POSE,
    C.ODOM,
    *C.LIDAR_TOPICS,
    C.COST,
    C.MARKERS,
    C.ROBOT_DESCRIPTION,
    C.ESTOP,
    C.SAFETY_STATUS,
    C.SAFETY_FILTER,
    C.SAFETY_FILTER_MARKERS,
]


@dataclass
class VizParams:
    host: str = param("127.0.0.1", "address to bind (127.0.0.1: this machine only)")
    port: int = param(
        8765, "WebSocket port (Foxglove's default 8765; 0: any free port)", lo=0, hi=65535
    )
    sim_namespace: str = param("", "the sim to view ('' = root)")
    topics: list = param(
        list(DEFAULT_TOPICS),
        "topics to stream (relative to sim_namespace; /tf and /tf_static absolute); any of "
        + ", ".join(TOPIC_TYPES),
    )
    backlog: int = param(1024, "outgoing messages queued per client before the oldest drop", lo=1)


def msg_definition(type_name: str) -> bytes:
    """The ros2msg text of a ROS type with its dependencies (the MCAP/rosbag2 schema form)."""
    from rosbags.typesys import Stores, get_typestore  # its type store loads when first asked

    text, _ = get_typestore(Stores.ROS2_JAZZY).generate_msgdef(type_name, ros_version=2)
    return text.encode()


def type_name(msg_type) -> str:
    """`sensor_msgs/msg/LaserScan` from the Python class."""
    module = msg_type.__module__.split(".")  # sensor_msgs.msg._laser_scan
    return f"{module[0]}/msg/{msg_type.__name__}"


class _Resubscribed:
    """foxglove ServerListener: note the channels a client subscribed to (called on the SDK's
    thread; the node's loop re-sends their latched message)."""

    def __init__(self):
        self.lock = threading.Lock()
        self.topics: set[str] = set()

    def on_subscribe(self, _client, channel) -> None:
        with self.lock:
            self.topics.add(channel.topic)

    def on_unsubscribe(self, _client, _channel) -> None:
        return None

    def take(self) -> set[str]:
        with self.lock:
            out, self.topics = self.topics, set()
        return out


class VizNode:
    def __init__(self):
        import foxglove  # the Foxglove SDK loads only when the viz node is made

        self.node = rclpy.create_node("viz")
        self.params = p = declare(self.node, VizParams)
        unknown = [t for t in p.topics if t not in TOPIC_TYPES]
        if unknown:
            raise NodeConfigError(f"viz: unknown topics {unknown}; valid: {', '.join(TOPIC_TYPES)}")
        self.ctx = foxglove.Context()  # this node's channels only, not the process-wide ones
        self.subscribed = _Resubscribed()
        try:
            self.server = foxglove.start_server(
                name="cmaml_ros",
                host=p.host,
                port=p.port,
                context=self.ctx,
                message_backlog_size=p.backlog,
                server_listener=self.subscribed,
            )
        except Exception as e:  # the SDK raises its own error type for a bind failure
            raise NodeConfigError(f"viz: cannot serve on {p.host}:{p.port}: {e}") from None
        ns = p.sim_namespace.rstrip("/")
        self.channels = {}
        self.latched: dict[str, tuple[object, bytes]] = {}  # channel topic -> (channel, last)
        for topic in p.topics:
            msg_type, qos = TOPIC_TYPES[topic]
            name = topic if topic.startswith("/") else (f"{ns}/{topic}" if ns else f"/{topic}")
            tname = type_name(msg_type)
            ch = foxglove.Channel(
                name,
                message_encoding="cdr",
                schema=foxglove.Schema(name=tname, encoding="ros2msg", data=msg_definition(tname)),
                context=self.ctx,
            )
            self.channels[topic] = ch
            # raw: the CDR bytes as they came, forwarded without a decode/encode round trip
            key = name if qos is C.LATCHED_QOS else None  # latched: kept for late clients
            self.node.create_subscription(
                msg_type, name, lambda b, ch=ch, k=key: self._forward(ch, b, k), qos, raw=True
            )
        self.forwarded = 0
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.node.get_logger().info(
            f"foxglove server on ws://{p.host}:{self.server.port} ({len(self.channels)} topics; "
            f"WebSocket subprotocol {' or '.join(SUBPROTOCOLS)}: a client offering only "
            f"{REFUSED_SUBPROTOCOL} is refused, HTTP 400)"
        )

    def _now(self) -> int:
        return self.node.get_clock().now().nanoseconds

    def _forward(self, channel, data: bytes, latched_as: str | None = None) -> None:
        data = bytes(data)
        if latched_as is not None:
            self.latched[latched_as] = (channel, data)
        channel.log(data, log_time=self._now())
        self.forwarded += 1

    def run(self):
        while not STOP.requested and rclpy.ok():
            self.executor.spin_once(timeout_sec=0.1)
            for topic in self.subscribed.take():
                if topic in self.latched:
                    channel, data = self.latched[topic]
                    channel.log(data, log_time=self._now())

    def close(self):
        self.server.stop()
        self.executor.remove_node(self.node)
        self.node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    return node_main(VizNode, argv)


if __name__ == "__main__":
    exit_now(main())
