"""`cmaml-ros bench ros`: lockstep through RosEnv against a bare wait-set ping-pong, and realtime.

All in one run, in a private ROS domain on localhost:
- pingpong: a responder process answers every `cmd_vel` with one prebuilt `step` message
  (what the sim sends when only a learner listens), taken with a wait set: the transport's
  ceiling for this message exchange;
- lockstep: `RosVectorEnv` against a real `sim_node` (env step, message building, checks);
- realtime: the sim at 50 Hz on its own clock for `realtime_s`, the learner answering each
  frame; the sim reports command latency (frame published -> its command received) and the
  ticks without a fresh command (missed steps).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from cmaml_ros.ros.procs import ros_env_vars as _env
from cmaml_ros.ros.procs import stop


def pong_main() -> int:
    """The responder: answer each command with one step message (stamp echoed)."""
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from sensor_msgs.msg import JointState

    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.msgs_py.convert import Frame, step_message, to_time
    from cmaml_ros.ros.session import STOP, Inbox, ros_session

    with ros_session([]):
        node = rclpy.create_node("pong")
        inbox = Inbox(node)
        inbox.subscribe("cmd", TwistStamped, C.CMD_VEL, C.CMD_QOS)
        pub = node.create_publisher(JointState, C.STEP, C.STEP_QOS)
        frame = Frame(
            np.zeros(60),
            0.0,
            dict.fromkeys(C.COST_FIELDS, 0.0),
            False,
            False,
            0,
            0,
            0,
            False,
            (0, 0, 0),
            (0, 0, 0),
        )
        msg = step_message(frame, to_time(0))
        n = 0
        while not STOP.requested:
            for _k, _cmd in inbox.wait(0.05):
                n += 1
                msg.header.stamp = to_time(n)
                pub.publish(msg)
        node.destroy_node()
    return 0


def _pingpong(steps: int) -> float:
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from sensor_msgs.msg import JointState

    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.msgs_py.convert import command_message
    from cmaml_ros.ros.session import Inbox

    node = rclpy.create_node("ping")
    inbox = Inbox(node)
    inbox.subscribe("step", JointState, C.STEP, C.STEP_QOS)
    pub = node.create_publisher(TwistStamped, C.CMD_VEL, C.CMD_QOS)
    cmd = command_message(0, np.zeros(2))
    end = time.monotonic() + 20
    while pub.get_subscription_count() == 0 or node.count_publishers(C.STEP) == 0:
        if time.monotonic() > end:
            raise TimeoutError("ping-pong responder did not appear")
        time.sleep(0.05)
    time.sleep(0.5)

    def run(n):
        for _ in range(n):
            pub.publish(cmd)
            while not inbox.wait(2.0):
                raise TimeoutError("ping-pong responder stopped answering")

    run(200)
    t0 = time.perf_counter()
    run(steps)
    rate = steps / (time.perf_counter() - t0)
    node.destroy_node()
    return rate


def _stop(p: subprocess.Popen) -> None:
    stop(p, grace_s=10.0)


def bench_ros(steps: int = 3000, realtime_s: float = 120.0) -> dict:
    from cmaml_ros.env import task_suite
    from cmaml_ros.ros import clients as tools
    from cmaml_ros.ros.clients import sim_stats
    from cmaml_ros.ros.session import ros_session
    from cmaml_ros.ros.vector_env import RosVectorEnv

    domain = 180 + os.getpid() % 40
    os.environ.update(_env(domain))
    task = task_suite("env2").heldout[0]
    pong = subprocess.Popen(
        [sys.executable, "-m", "cmaml_ros.bench.ros", "--pong"],
        env=_env(domain),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        with ros_session([]):
            pingpong = _pingpong(steps)
    finally:
        _stop(pong)
    sim = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cmaml_ros.sim_node",
            "--ros-args",
            "-p",
            "suite:=env2",
            "-p",
            f"task:={task}",
            "-p",
            "mode:=lockstep",
        ],
        env=_env(domain),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        with ros_session([]):
            env = RosVectorEnv([""], suite="env2", timeout_s=20.0, node_name="bench_env")
            env.reset()
            acts = np.random.default_rng(0).uniform(-1, 1, (steps + 200, 1, 2))
            for a in acts[:200]:
                env.step(a)
            t0 = time.perf_counter()
            for a in acts[200:]:
                env.step(a)
            lockstep = steps / (time.perf_counter() - t0)
            env.close()
        realtime = {}
        if realtime_s > 0:
            tools.param_set("/sim", "mode", "realtime")
            with ros_session([]):
                env = RosVectorEnv([""], suite="env2", timeout_s=5.0, node_name="bench_rt")
                env.reset()
                before = sim_stats()
                t_end = time.monotonic() + realtime_s
                rng = np.random.default_rng(1)
                n = 0
                while time.monotonic() < t_end:
                    env.step(rng.uniform(-1, 1, (1, 2)))
                    n += 1
                time.sleep(1.2)
                after = sim_stats()
                env.close()
            realtime = {
                "realtime_s": realtime_s,
                "realtime_steps": int(after["steps"]) - int(before["steps"]),
                "realtime_latency_ms_p99": float(after["latency_ms_p99"]),
                "realtime_latency_ms_p50": float(after["latency_ms_p50"]),
                "missed_steps": int(after["late"]) - int(before["late"]),
            }
    finally:
        _stop(sim)
    return {
        "lockstep_steps_per_s": round(lockstep, 1),
        "pingpong_steps_per_s": round(pingpong, 1),
        "ratio": round(lockstep / pingpong, 3),
        **realtime,
        "steps": steps,
    }


if __name__ == "__main__":
    if "--pong" in sys.argv:
        sys.exit(pong_main())
    print(json.dumps(bench_ros()))
