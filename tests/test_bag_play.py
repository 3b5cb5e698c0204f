"""`cmaml-ros bag play`: a bag played into a real subscriber arrives whole, in order, with
its stamps and a /clock, as fast as possible into a slow reader too; at --rate it keeps the
bag's timing."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from rosproc import next_domain, ros_env_vars, use_domain

from cmaml_ros.msgs_py import contract as C

DT_NS = 20_000_000


def _write_bag(path, steps: int) -> list[int]:
    """A bag of `steps` sim frames on /step plus the sim's /clock, written with rosbags."""
    ts = get_typestore(Stores.ROS2_JAZZY)
    JointState, Header, Time, Clock = (
        ts.types[t]
        for t in (
            "sensor_msgs/msg/JointState",
            "std_msgs/msg/Header",
            "builtin_interfaces/msg/Time",
            "rosgraph_msgs/msg/Clock",
        )
    )
    stamps = [(k + 1) * DT_NS for k in range(steps)]
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        step = w.add_connection("/step", "sensor_msgs/msg/JointState", typestore=ts)
        clock = w.add_connection("/clock", "rosgraph_msgs/msg/Clock", typestore=ts)
        for k, s in enumerate(stamps):
            t = Time(sec=s // 1_000_000_000, nanosec=s % 1_000_000_000)
            values = np.zeros(len(C.STEP_MSG_FIELDS))
            values[0] = k
            msg = JointState(
                header=Header(stamp=t, frame_id=""),
                name=list(C.STEP_MSG_FIELDS),
                position=values,
                velocity=np.zeros(0),
                effort=np.zeros(0),
            )
            log_time = 1_000_000_000_000 + s
            w.write(clock, log_time, ts.serialize_cdr(Clock(clock=t), "rosgraph_msgs/msg/Clock"))
            w.write(step, log_time, ts.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    return stamps


def _receive(domain: int, argv: list[str], expect: int, timeout_s: float = 60.0):
    """Start `bag play`, subscribe here; returns ([step stamps], [clock stamps], wall s, rc)."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from cmaml_ros.msgs_py.convert import stamp_ns
    from cmaml_ros.ros.session import Inbox, ros_session

    use_domain(domain)
    got, clocks, first_at = [], [], None
    with ros_session([]):
        import rclpy

        node = rclpy.create_node("play_listener")
        inbox = Inbox(node)
        # KEEP_ALL readers: a fast replay outruns a Python reader, and a KEEP_LAST history
        # of any depth drops what the reader has not taken yet.
        deep = QoSProfile(
            history=HistoryPolicy.KEEP_ALL, depth=1, reliability=ReliabilityPolicy.RELIABLE
        )
        inbox.subscribe("step", JointState, "/step", deep)
        inbox.subscribe("clock", Clock, "/clock", deep)
        player = subprocess.Popen(
            [sys.executable, "-m", "cmaml_ros.cli", "bag", "play", *argv],
            env=ros_env_vars(domain),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        try:
            end = time.monotonic() + timeout_s
            while len(got) < expect and time.monotonic() < end:
                for key, msg in inbox.wait(0.1):
                    if key == "step":
                        first_at = first_at or time.monotonic()
                        got.append(stamp_ns(msg))
                    else:
                        clocks.append(stamp_ns(msg))
            wall = time.monotonic() - (first_at or time.monotonic())
            rc = player.wait(timeout=30)
            for key, msg in inbox.wait(0.3):
                if key == "clock":
                    clocks.append(stamp_ns(msg))
        finally:
            if player.poll() is None:
                player.kill()
                player.wait()
            out = player.stdout.read()
            player.stdout.close()
        node.destroy_node()
    return got, clocks, wall, rc, out


def test_play_delivers_every_message_in_order_with_its_stamp(tmp_path):
    # As fast as possible (before the reliability work of docs/bags.md a loaded reader lost samples here: the player's
    # KEEP_LAST writers dropped what it had not acknowledged; they are KEEP_ALL now).
    stamps = _write_bag(tmp_path / "bag", 600)
    got, clocks, _, rc, out = _receive(
        next_domain(),
        [str(tmp_path / "bag"), "--as-fast-as-possible", "--wait-for-subscribers", "60"],
        expect=600,
    )
    assert rc == 0, out
    assert got == stamps, out
    assert clocks == stamps  # the bag's own /clock, not a made-up one
    assert "played 1,200 messages on 2 topics" in out


def test_play_at_a_rate_keeps_the_bags_timing(tmp_path):
    stamps = _write_bag(tmp_path / "bag", 100)  # 2 s of sim frames at 50 Hz
    got, _, wall, rc, out = _receive(
        next_domain(),
        [str(tmp_path / "bag"), "--rate", "2", "--topics", "/step", "--wait-for-subscribers", "20"],
        expect=100,
    )
    assert rc == 0, out
    assert got == stamps
    assert wall == pytest.approx((stamps[-1] - stamps[0]) / 1e9 / 2, abs=0.35)


def test_play_refuses_what_is_not_a_bag(tmp_path):
    env = ros_env_vars(next_domain())
    (tmp_path / "x.mcap").write_bytes(b"this is not an mcap file at all")
    r = subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", "bag", "play", str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode != 0
    assert "Traceback" not in r.stderr
    assert "mcap" in (r.stderr + r.stdout).lower()


def test_as_fast_as_possible_into_a_slow_reader_loses_nothing(tmp_path):
    """100,000 messages played as fast as possible into a KEEP_ALL reader that takes them at a
    fraction of the player's speed: every one arrives, in order (the player's KEEP_ALL writers
    wait on the reader's acknowledgements instead of dropping). The bench's measurement."""
    from cmaml_ros.bench.bag import replay_into_slow_reader

    n = 100_000
    got = replay_into_slow_reader(n, tmp_path, domain=next_domain())
    assert got["player_exit"] == 0, got
    assert got["received"] == n and got["lost"] == 0 and got["in_order"], got
