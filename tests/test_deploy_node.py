"""The deploy node through real processes: the standard sensor topics, its lifecycle, and every
policy it refuses counted.

Each test has its own ROS_DOMAIN_ID on localhost, ends every process it starts, and every
wait has a timeout."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from rosnodes import (
    LIFECYCLE_T,
    SIM,
    _stats,
)
from rosproc import session, wait_until

from cmaml_ros.msgs_py import contract as C


def test_deploy_from_the_standard_sensor_topics_acts_as_from_the_step_message(ros, tmp_path):
    """Two identical lockstep sims: one deployer reads `step`, the other builds its
    observation from imu, velocimeter, magnetometer and the lidar scans of a sim that does not
    publish `step` at all. Same policy (its mean), same start: the same commands."""
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from cmaml_ros.models import SHIPPED as MODEL
    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    for ns, extra in (("/a", []), ("/b", ["-p", "publish_step:=false"])):
        procs.start("cmaml_ros.sim_node", "--ros-args", "-r", f"__ns:={ns}", *SIM[1:], *extra)
    for ns, observe in (("/a", "step"), ("/b", "sensors")):
        procs.start(
            "cmaml_ros.deploy_node", "--ros-args", "-r", f"__ns:={ns}",
            "-p", f"observe:={observe}", "-p", f"policy:={MODEL}", "-p", "autostart:=true",
        )  # fmt: skip
    n = 150
    with session():
        node = rclpy.create_node("cmd_watch")
        inbox = Inbox(node)
        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)  # keep every one
        for ns in ("/a", "/b"):
            inbox.subscribe(ns, TwistStamped, f"{ns}/{C.CMD_VEL}", deep)
        got: dict[str, dict[int, tuple[float, float]]] = {"/a": {}, "/b": {}}

        def common() -> list[int]:
            for k, m in inbox.poll():  # a command names the frame it answers (its stamp)
                stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                got[k][stamp] = (m.twist.linear.x, m.twist.angular.z)
            return sorted(set(got["/a"]) & set(got["/b"]))

        assert wait_until(lambda: len(common()) >= n, 180), {k: len(v) for k, v in got.items()}
        stamps = common()[:n]
        node.destroy_node()
    a = np.array([got["/a"][s] for s in stamps])
    b = np.array([got["/b"][s] for s in stamps])
    assert np.abs(a).max() > 0.01, "the policy moves the robot"
    assert np.array_equal(a, b), np.abs(a - b).max()


def test_the_deploy_node_is_a_lifecycle_node_that_stops_the_robot_when_deactivated(ros, tmp_path):
    """configure loads the policy (one not signed by a trusted key fails the transition, the
    node stays unconfigured), nothing is commanded while inactive, activate drives the lockstep sim,
    deactivate sends one zero command and then nothing: the sim stops stepping."""
    import rclpy
    from geometry_msgs.msg import TwistStamped

    from cmaml_ros.models import RELEASE_KEYS
    from cmaml_ros.models import SHIPPED as MODEL
    from cmaml_ros.ros.session import Inbox
    from cmaml_ros.signing import new_keypair

    _, procs = ros
    _, stranger = new_keypair(tmp_path / "stranger")
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    good = procs.start(
        "cmaml_ros.deploy_node", "--ros-args", "-p", f"policy:={MODEL}",
        "-p", f"trusted_keys:={RELEASE_KEYS}",
    )  # fmt: skip
    bad = procs.start(  # the shipped model, but trusting only a key that did not sign it
        "cmaml_ros.deploy_node", "--ros-args", "-r", "__node:=deploy_bad",
        "-p", f"policy:={MODEL}", "-p", f"trusted_keys:={stranger}",
    )  # fmt: skip
    procs.wait_ready(good)
    procs.wait_ready(bad)

    from cmaml_ros.cli.graph import tools as clients

    assert clients.lifecycle_get("/deploy", LIFECYCLE_T) == "unconfigured"
    r = subprocess.run(  # the verb as a user types it: a refused transition is exit status 2
        [sys.executable, "-m", "cmaml_ros.cli", "lifecycle", "set", "/deploy", "activate", "--timeout", "30"],
        env=procs.env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2 and "not allowed from 'unconfigured'" in r.stderr, r.stderr
    with pytest.raises(clients.ToolError, match="now 'unconfigured'"):
        clients.lifecycle_set("/deploy_bad", "configure", LIFECYCLE_T)
    procs.stop(bad)
    assert f"configure failed: cannot deploy policy '{MODEL}'" in procs.output(bad)
    assert "which is not trusted" in procs.output(bad)
    assert (
        clients.lifecycle_set("/deploy", "configure", LIFECYCLE_T)
        == "/deploy: unconfigured -> inactive"
    )
    with session():
        assert int(_stats()["steps"]) == 0, "nothing commanded while unconfigured or inactive"
        node = rclpy.create_node("cmd_watch")
        inbox = Inbox(node)
        inbox.subscribe("cmd", TwistStamped, "/" + C.CMD_VEL, C.CMD_QOS)
        assert (
            clients.lifecycle_set("/deploy", "activate", LIFECYCLE_T)
            == "/deploy: inactive -> active"
        )
        assert wait_until(lambda: int(_stats()["steps"]) > 50, 60), "active: the robot is driven"
        assert (
            clients.lifecycle_set("/deploy", "deactivate", LIFECYCLE_T)
            == "/deploy: active -> inactive"
        )
        cmds: list = []
        assert wait_until(
            lambda: (
                cmds.extend(m for _k, m in inbox.poll())
                or (cmds and cmds[-1].twist.linear.x == 0.0 and cmds[-1].twist.angular.z == 0.0)
            ),
            30,
        ), "deactivate ends with a zero command"
        # The sim stops: wait for two sim/stats (1 Hz) that agree, then no step after them.
        seen = [int(_stats()["steps"])]
        assert wait_until(lambda: seen.append(int(_stats()["steps"])) or seen[-1] == seen[-2], 30)
        assert int(_stats()["steps"]) == seen[-1], "inactive: the sim is no longer stepped"
        cmds.extend(m for _k, m in inbox.poll())
        assert cmds[-1].twist.linear.x == 0.0 and cmds[-1].twist.angular.z == 0.0
        node.destroy_node()
    assert procs.stop(good) == 0


def test_the_deploy_node_counts_every_policy_it_refuses_whatever_the_reason(ros, tmp_path):
    """Each rejected message is one more refusal in the deployer's log, in order: a corrupt
    one (SHA-256), one for another observation size, bad magic, an unsigned and a forged one
    (the counter skipped the first three kinds: 3 rejections said "(2 refused so far)")."""
    import rclpy
    from std_msgs.msg import UInt8MultiArray

    from cmaml_ros.models import RELEASE_KEYS
    from cmaml_ros.models import SHIPPED as MODEL
    from cmaml_ros.msgs_py.policy_msg import encode
    from cmaml_ros.rl.nets import GaussianPolicy
    from cmaml_ros.signing import load_signing_key, new_keypair

    _, procs = ros
    key, pub_key = new_keypair(tmp_path / "learner")
    trusted = tmp_path / "trusted.pub"
    trusted.write_text(pub_key.read_text() + RELEASE_KEYS.read_text())
    stranger, _ = new_keypair(tmp_path / "stranger")
    deploy = procs.start(
        "cmaml_ros.deploy_node", "--ros-args", "-p", f"policy:={MODEL}",
        "-p", "autostart:=true", "-p", f"trusted_keys:={trusted}",
    )  # fmt: skip
    procs.wait_ready(deploy)
    flipped = encode(GaussianPolicy(60, 2), 3, signer=load_signing_key(key))
    data = bytearray(flipped.data)
    data[-5] ^= 0x01
    flipped.data = bytes(data)
    junk = UInt8MultiArray()
    junk.data = b"not a policy message at all"
    bad = [
        ("SHA-256 mismatch", flipped),
        ("this node needs 60/2", encode(GaussianPolicy(48, 2), 4, signer=load_signing_key(key))),
        ("bad magic", junk),
        ("unsigned", encode(GaussianPolicy(60, 2), 5)),
        ("not trusted", encode(GaussianPolicy(60, 2), 6, signer=load_signing_key(stranger))),
    ]
    out = procs.outputs[deploy.pid]
    with session():
        node = rclpy.create_node("policy_forger")
        pub = node.create_publisher(UInt8MultiArray, "/" + C.POLICY, C.LATCHED_QOS)
        assert wait_until(lambda: pub.get_subscription_count() >= 1, 60)
        for n, (why, msg) in enumerate(bad, start=1):
            pub.publish(msg)  # the next only once this one is logged (a latched depth of 1)
            assert out.wait_for(f"({n} refused so far)", 60), (why, procs.output(deploy)[-2000:])
        node.destroy_node()
    assert procs.stop(deploy) == 0
    lines = [x for x in procs.output(deploy).splitlines() if "rejected a policy message" in x]
    assert len(lines) == len(bad), lines
    for n, ((why, _msg), line) in enumerate(zip(bad, lines, strict=True), start=1):
        assert why in line and line.endswith(f"({n} refused so far)"), line
    assert "loaded policy update" not in procs.output(deploy)


def _record(procs, out, steps: int, *extra: str) -> dict:
    """launch/record.launch.yaml with policy:=wander (seed 4) on task 1, the gate off: the
    launch's stdout, and the commands the bag holds per topic."""
    from cmaml_ros.bags.dataset import parse_twist_stamped
    from cmaml_ros.bags.mcap_io import iter_messages

    r = subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", "launch", "launch/record.launch.yaml",
         "task:=1", "policy:=wander", "seed:=4", f"steps:={steps}", f"out:={out}",
         "cost_budget:=-1.0", "cost_limit:=1000.0", *extra],
        env=procs.env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert f"max_commands: {steps} commands sent" in r.stdout
    got = {"/cmd_vel": [], "/cmd_vel_raw": []}
    for ch, _t, _p, data in iter_messages(out / "bag", lambda c: c.topic in got):
        got[ch.topic].append(parse_twist_stamped(data)[1])
    return {k: np.array(v) for k, v in got.items()}


def test_the_record_launch_drives_the_scripted_explorer_for_its_steps_and_loses_none(ros, tmp_path):
    """launch/record.launch.yaml with policy:=wander: the deploy node waits for the sim and
    the recorder, sends its `steps` commands, the Wanderer's seeded draws in order, then
    stops the robot and the stack ends 0; the bag holds every command, so its first episode
    is whole. Behind the lidar rule, the rule changes some of them (the executed command is
    what /cmd_vel holds)."""
    from cmaml_ros.bags.dataset import iter_episodes
    from cmaml_ros.env.policies import Wanderer

    _, procs = ros
    steps = 1005
    robot = Wanderer(4)
    expect = np.concatenate([robot(1) for _ in range(steps)])
    got = _record(procs, tmp_path / "off", steps, "record_topics:=['/step', '/cmd_vel']")
    sent = got["/cmd_vel"]
    # every command the node sent, in order, and after them only the stop
    assert steps <= len(sent) <= steps + 1, len(sent)
    np.testing.assert_allclose(sent[:steps], expect, atol=1e-6)
    assert not sent[steps:].any()
    eps = list(iter_episodes(tmp_path / "off" / "bag", complete_only=False))
    assert eps[0].complete and len(eps[0]) == 1000 and eps[0].task == 1, eps[0]
    np.testing.assert_allclose(eps[0].action, expect[:1000], atol=1e-6)
    assert all(not e.complete for e in eps[1:])  # the few past 1000 start one more
    # behind the lidar rule: the commands as sent, the executed ones changed where it acted
    got = _record(procs, tmp_path / "lidar", steps, "filter:=lidar",
                  "record_topics:=['/step', '/cmd_vel', '/cmd_vel_raw']")  # fmt: skip
    raw, executed = got["/cmd_vel_raw"], got["/cmd_vel"]
    np.testing.assert_allclose(raw[:steps], expect, atol=1e-6)
    n = min(len(raw), len(executed))
    assert 0 < np.sum(np.any(np.abs(raw[:n] - executed[:n]) > 1e-6, axis=1)) < n
