"""The recorder through real processes: it closes its bag on a signal, and writes a bag that
rosbags and mcap read.

Each test has its own ROS_DOMAIN_ID on localhost, ends every process it starts, and every
wait has a timeout."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np
import pytest
from rosnodes import (
    SIM,
    TASK,
    _env,
)
from rosproc import session, wait_recorded, wait_recorder_matched

from cmaml_ros.msgs_py import contract as C


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_bag_record_closes_its_bag_and_exits_0_on_a_signal_to_its_pid(ros, tmp_path, sig):
    """What launch tools, systemd and scripts send: the signal to the CLI's own PID."""
    from mcap.reader import make_reader

    _, procs = ros
    rec = procs.start("cmaml_ros.cli", "bag", "record", "-o", str(tmp_path / "bag"))
    procs.wait_ready(rec)
    rec.send_signal(sig)
    assert rec.wait(timeout=60) == 0, procs.output(rec)[-2000:]
    assert (tmp_path / "bag" / "metadata.yaml").exists()
    with next((tmp_path / "bag").glob("*.mcap")).open("rb") as f:
        assert make_reader(f).get_summary() is not None  # the footer was written


def test_recorder_writes_a_bag_that_rosbags_and_mcap_read(ros, tmp_path):
    from mcap.reader import make_reader

    from cmaml_ros.bags.info import bag_info

    _, procs = ros
    procs.start("cmaml_ros.sim_node", *SIM)
    mon = procs.start("cmaml_ros.safety_monitor")  # its status is in the Foxglove layout
    rec = procs.start(
        "cmaml_ros.bags.recorder",
        "--ros-args",
        "-p",
        f"out:={tmp_path / 'bag'}",
        "-p",
        "discover_s:=0.3",
    )
    procs.wait_ready(mon)
    procs.wait_ready(rec)
    with session():
        env = _env()
        wait_recorder_matched(env)  # both ways, on /step and our /cmd_vel
        env.reset()
        for a in np.random.default_rng(2).uniform(-1, 1, (300, 1, 2)):
            env.step(a)
        got = wait_recorded(env.node, {"/cmd_vel": 300, "/step": 301})
        assert got["/cmd_vel"]["received"] == 300, got
        env.close()
    assert procs.stop(rec) == 0, "SIGINT closes the bag cleanly"
    info = bag_info(tmp_path / "bag")
    assert info["topics"]["/step"]["count"] >= 300 and info["topics"]["/cmd_vel"]["count"] == 300
    assert info["tasks"] == [TASK]
    mcap_file = next((tmp_path / "bag").glob("*.mcap"))
    with mcap_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == info["messages"]
    # The shipped Foxglove layout opens this bag: every topic it names is there, of its type.
    layout = json.loads((Path(__file__).parents[1] / "config/foxglove/cmaml_ros.json").read_text())
    named = set()
    for cfg in layout["configById"].values():
        named |= set(cfg.get("topics", {}))
        named |= {p["value"].split(".")[0] for p in cfg.get("paths", [])}
        if "topicPath" in cfg:
            named.add(cfg["topicPath"].split(".")[0])
    want = {
        "/markers": "visualization_msgs/msg/MarkerArray",
        "/pose": "geometry_msgs/msg/PoseStamped",
        "/odom": "nav_msgs/msg/Odometry",
        "/cost": "sensor_msgs/msg/JointState",
        "/reward": "sensor_msgs/msg/JointState",
        "/safety/status": "diagnostic_msgs/msg/DiagnosticArray",
        "/episode": "diagnostic_msgs/msg/DiagnosticArray",
        "/robot_description": "std_msgs/msg/String",
        **{f"/{t}": "sensor_msgs/msg/LaserScan" for t in C.LIDAR_TOPICS},
    }
    # the safety filter's markers: in the layout, in a bag only where a filter ran (not here)
    assert named == {*want, "/" + C.SAFETY_FILTER_MARKERS}, named
    assert {t: info["topics"][t]["type"] for t in want if t in info["topics"]} == want
    # the frame tree is recorded too: a bag's scans are placed in 3D as live ones are
    assert {info["topics"][t]["type"] for t in (C.TF, C.TF_STATIC)} == {"tf2_msgs/msg/TFMessage"}
