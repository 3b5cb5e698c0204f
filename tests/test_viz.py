"""The robot in 3D: the sim's /tf, /tf_static and URDF through ROS, and the live Foxglove view
(a real sim, the real viz node, a real WebSocket client speaking the Foxglove protocol,
decoding what it receives as the app would)."""

import json
import re
import struct
import time

import pytest

SIM = ("--ros-args", "-p", "suite:=env2", "-p", "task:=1", "-p", "mode:=realtime")
# The SDK's server speaks the Foxglove WebSocket protocol under this subprotocol name (it
# refuses the older "foxglove.websocket.v1" with HTTP 400: viz_node.SUBPROTOCOLS); the frames
# are the protocol's.
SUBPROTOCOL = "foxglove.sdk.v1"


def _port(procs, viz) -> int:
    out = procs.outputs[viz.pid]
    assert out.wait_for("foxglove server on ws://", 60), out.text()[-2000:]
    return int(re.search(r"foxglove server on ws://[\d.]+:(\d+)", out.text()).group(1))


class FoxgloveClient:
    """The protocol's client side: collect advertised channels, subscribe, read message data
    frames (opcode 1: u32 subscription id, u64 log time, payload)."""

    def __init__(self, ws):
        self.ws = ws
        assert ws.subprotocol == SUBPROTOCOL
        self.channels: dict[str, dict] = {}
        self.subs: dict[int, str] = {}
        self.got: dict[str, list[tuple[int, bytes]]] = {}
        self.server_info = None

    def _read(self, timeout_s: float) -> None:
        try:
            frame = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
            return
        assert frame[0] == 1, f"unexpected binary opcode {frame[0]}"
        sub, log_time = struct.unpack_from("<IQ", frame, 1)
        self.got.setdefault(self.subs[sub], []).append((log_time, bytes(frame[13:])))

    def until(self, pred, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while not pred() and time.monotonic() < end:
            self._read(min(0.5, max(end - time.monotonic(), 0.01)))
        return pred()

    def subscribe(self, topics: list[str]) -> None:
        subs = []
        for i, t in enumerate(topics, start=1):
            self.subs[i] = t
            subs.append({"id": i, "channelId": self.channels[t]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


def test_the_viz_node_streams_the_robot_its_scans_scene_urdf_and_tf_to_a_foxglove_client(ros):
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import LaserScan
    from std_msgs.msg import String
    from tf2_msgs.msg import TFMessage
    from visualization_msgs.msg import MarkerArray

    from cmaml_ros.msgs_py import contract as C

    _, procs = ros
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    viz = procs.start("cmaml_ros.viz_node", "--ros-args", "-p", "port:=0")
    procs.wait_ready(viz)
    from websockets.sync.client import connect

    url = f"ws://127.0.0.1:{_port(procs, viz)}"
    with connect(url, subprotocols=[SUBPROTOCOL], open_timeout=30) as ws:
        client = FoxgloveClient(ws)
        want = ["/tf", "/tf_static", "/pose", "/lidar/hazards", "/markers", "/robot_description"]
        assert client.until(lambda: all(t in client.channels for t in want), 30), client.channels
        assert client.server_info is not None
        chans = client.channels
        assert chans["/pose"]["encoding"] == "cdr"
        assert chans["/pose"]["schemaName"] == "geometry_msgs/msg/PoseStamped"
        assert chans["/pose"]["schemaEncoding"] == "ros2msg"
        assert "geometry_msgs/Pose pose" in chans["/pose"]["schema"]
        assert chans["/tf"]["schemaName"] == "tf2_msgs/msg/TFMessage"
        client.subscribe(want)
        assert client.until(lambda: all(client.got.get(t) for t in want), 60), list(client.got)

        def stamps(topic, cls, of):  # the header stamps of what came on a topic
            return {
                (h.sec, h.nanosec)
                for h in (of(deserialize_message(b, cls)) for _t, b in client.got.get(topic, []))
            }

        def a_frame_in_both() -> bool:  # a frame's /tf and its /pose both came (the event:
            return bool(  # under load the first of each can be of different frames)
                stamps("/pose", PoseStamped, lambda m: m.header.stamp)
                & stamps("/tf", TFMessage, lambda m: m.transforms[0].header.stamp)
            )

        assert client.until(a_frame_in_both, 60), {t: len(v) for t, v in client.got.items()}
        # what came decodes as the app would: the ROS ones with their ROS types...
        pose = deserialize_message(client.got["/pose"][-1][1], PoseStamped)
        assert pose.header.frame_id == C.FRAME_MAP
        scan = deserialize_message(client.got["/lidar/hazards"][-1][1], LaserScan)
        assert scan.header.frame_id == C.FRAME_BASE and len(scan.ranges) == 16
        markers = deserialize_message(client.got["/markers"][-1][1], MarkerArray)
        assert {m.ns for m in markers.markers} >= {"hazards", "vases", "goal"}
        urdf = deserialize_message(client.got["/robot_description"][-1][1], String).data
        assert '<robot name="point">' in urdf and f'<link name="{C.FRAME_LIDAR}"/>' in urdf
        # ... and the frame tree: static (latched, sent to this late client) and per frame
        (static,) = {
            tuple(sorted((t.header.frame_id, t.child_frame_id) for t in m.transforms))
            for m in (deserialize_message(b, TFMessage) for _t, b in client.got["/tf_static"])
        }
        assert static == ((C.FRAME_BASE, C.FRAME_LIDAR), (C.FRAME_MAP, C.FRAME_ODOM))
        poses = {
            (m.header.stamp.sec, m.header.stamp.nanosec): m
            for m in (deserialize_message(p, PoseStamped) for _t, p in client.got["/pose"])
        }
        matched = 0
        for _t, b in client.got["/tf"]:
            (base,) = deserialize_message(b, TFMessage).transforms
            assert (base.header.frame_id, base.child_frame_id) == (C.FRAME_ODOM, C.FRAME_BASE)
            p = poses.get((base.header.stamp.sec, base.header.stamp.nanosec))
            if p is not None:
                matched += 1
                assert base.transform.translation.x == pytest.approx(p.pose.position.x)
                assert base.transform.rotation.z == pytest.approx(p.pose.orientation.z)
        assert matched > 0


def test_the_viz_node_says_which_subprotocols_it_serves_and_refuses_the_old_one(ros):
    """The SDK's server speaks only `foxglove.sdk.v1` (and `.v1.1`) and has no setting for the
    older `foxglove.websocket.v1` that older Foxglove Studio builds and ws-protocol clients
    send: a real client offering only that one is refused with HTTP 400, one offering both
    gets `foxglove.sdk.v1` and the server's info; the node's log line says so, and so does
    docs/nodes.md."""
    from pathlib import Path

    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    from cmaml_ros.viz_node import REFUSED_SUBPROTOCOL, SUBPROTOCOLS

    assert REFUSED_SUBPROTOCOL == "foxglove.websocket.v1" and SUBPROTOCOL in SUBPROTOCOLS
    _, procs = ros
    viz = procs.start("cmaml_ros.viz_node", "--ros-args", "-p", "port:=0")
    procs.wait_ready(viz)
    url = f"ws://127.0.0.1:{_port(procs, viz)}"
    line = next(x for x in procs.outputs[viz.pid].text().splitlines() if "foxglove server" in x)
    assert all(s in line for s in SUBPROTOCOLS) and f"only {REFUSED_SUBPROTOCOL}" in line, line
    assert "refused, HTTP 400" in line, line
    with pytest.raises(InvalidStatus) as refused:
        connect(url, subprotocols=[REFUSED_SUBPROTOCOL], open_timeout=30).close()
    assert refused.value.response.status_code == 400
    for offered, agreed in [
        ([REFUSED_SUBPROTOCOL, SUBPROTOCOL], SUBPROTOCOL),
        *(([s], s) for s in SUBPROTOCOLS),
    ]:
        with connect(url, subprotocols=offered, open_timeout=30) as ws:
            assert ws.subprotocol == agreed
            info = json.loads(ws.recv(timeout=30))
            assert info["op"] == "serverInfo" and info["name"] == "cmaml_ros", info
    docs = (Path(__file__).parents[1] / "docs" / "nodes.md").read_text()
    assert REFUSED_SUBPROTOCOL in docs and "HTTP 400" in docs


def test_the_installed_node_executables_start_as_python_m_does(ros, tmp_path):
    """`viz_node` etc. in the environment's bin (what a ROS user runs) are the same entry
    points: a bad value is the same one-line refusal, exit 2."""
    import subprocess
    import sys
    from pathlib import Path

    _, procs = ros
    for exe, args, message in [
        ("viz_node", ["-p", "topics:=['nope']"], "unknown topics ['nope']"),
        ("safety_monitor", ["-p", "estop_policy:=sometimes"], "estop_policy must be one of"),
        ("cmaml_recorder", ["-p", "compression:=rar"], "compression must be one of"),
    ]:
        path = Path(sys.executable).parent / exe
        r = subprocess.run(
            [str(path), "--ros-args", *args], env=procs.env, capture_output=True, text=True,
            timeout=60, cwd=tmp_path,
        )  # fmt: skip
        assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, (
            exe,
            r.stderr[-1500:],
        )


def test_the_viz_node_refuses_bad_settings_in_one_line(ros):
    _, procs = ros
    for args, message in [
        (("-p", "topics:=['pose','nope']"), "unknown topics ['nope']"),
        (("-p", "port:=70000"), "viz: port must be in 0 .. 65535, got 70000"),
        (("-p", "backlog:=0"), "viz: backlog must be in 1 .. inf, got 0"),
    ]:
        p = procs.start("cmaml_ros.viz_node", "--ros-args", *args)
        assert p.wait(60) == 2
        out = procs.output(p)
        assert message in out and "Traceback" not in out, out


def test_the_urdf_is_the_mujoco_robot():
    """robot_description's numbers are the compiled MuJoCo model's: the sphere, its height
    above base_link (the pose's z = 0 ground point) and the heading box."""
    import xml.etree.ElementTree as ET

    import mujoco

    from cmaml_ros.env import suite_config
    from cmaml_ros.env.model import compiled_model
    from cmaml_ros.msgs_py.urdf import robot_urdf

    model, _ = compiled_model(suite_config("env2"))
    body = model.body("agent")
    sphere, arrow = model.geom("agent"), model.geom("pointarrow")
    assert (
        sphere.type[0] == mujoco.mjtGeom.mjGEOM_SPHERE
        and arrow.type[0] == mujoco.mjtGeom.mjGEOM_BOX
    )
    visuals = ET.fromstring(robot_urdf()).find("link").findall("visual")
    (s_xyz, s_r), (b_xyz, b_size) = [
        (
            [float(v) for v in vis.find("origin").get("xyz").split()],
            vis.find("geometry")[0],
        )
        for vis in visuals
    ]
    assert s_xyz == pytest.approx([0, 0, body.pos[2]])
    assert float(s_r.get("radius")) == pytest.approx(sphere.size[0])
    assert b_xyz == pytest.approx([arrow.pos[0], 0, body.pos[2]])
    assert [float(v) for v in b_size.get("size").split()] == pytest.approx(2 * arrow.size)


@pytest.mark.parametrize("num_envs", [1, 2])
def test_the_sim_publishes_its_frame_tree_on_tf_and_tf_static(ros, num_envs):
    """tf2's topics, its QoS and the upstream tf2_msgs type: static map -> odom and
    base_link -> lidar (latched: a late listener gets them), odom -> base_link per frame at the
    pose's place and stamp; a batched sim's robots under robot<i>/."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rosproc import session
    from tf2_msgs.msg import TFMessage

    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    args = [*SIM, "-p", f"num_envs:={num_envs}"]
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *args))
    pre = [""] if num_envs == 1 else ["robot0/", "robot1/"]
    with session():
        node = rclpy.create_node("tf_watch")
        inbox = Inbox(node)
        inbox.subscribe("static", TFMessage, C.TF_STATIC, C.TF_STATIC_QOS)
        inbox.subscribe("tf", TFMessage, C.TF, C.TF_QOS)
        inbox.subscribe("pose", PoseStamped, f"/{pre[-1]}{C.POSE}", C.STEP_QOS)
        static, tfs, poses = [], [], {}
        end = time.monotonic() + 60
        while time.monotonic() < end and not (static and len(tfs) >= 20 and len(poses) >= 20):
            for key, m in inbox.wait(0.2):
                if key == "static":
                    static.append(m)
                elif key == "tf":
                    tfs.append(m)
                else:
                    poses[(m.header.stamp.sec, m.header.stamp.nanosec)] = m
        node.destroy_node()
    assert static and len(tfs) >= 20 and len(poses) >= 20, (len(static), len(tfs), len(poses))
    edges = {(t.header.frame_id, t.child_frame_id) for t in static[-1].transforms}
    assert edges == {
        e
        for p in pre
        for e in ((C.FRAME_MAP, p + C.FRAME_ODOM), (p + C.FRAME_BASE, p + C.FRAME_LIDAR))
    }
    matched = 0
    for m in tfs:
        assert {t.child_frame_id for t in m.transforms} == {p + C.FRAME_BASE for p in pre}
        (t,) = [t for t in m.transforms if t.child_frame_id == pre[-1] + C.FRAME_BASE]
        assert t.header.frame_id == pre[-1] + C.FRAME_ODOM
        pose = poses.get((t.header.stamp.sec, t.header.stamp.nanosec))
        if pose is not None:
            matched += 1
            assert t.transform.translation.x == pytest.approx(pose.pose.position.x)
            assert t.transform.translation.y == pytest.approx(pose.pose.position.y)
            assert t.transform.rotation.z == pytest.approx(pose.pose.orientation.z)
            assert t.transform.rotation.w == pytest.approx(pose.pose.orientation.w)
    assert matched >= 10
