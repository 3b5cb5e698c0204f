"""What the node tests share (tests/test_sim_node.py, test_learner_node.py, ...): the task and
sim arguments, a RosVectorEnv on them, the sim's stats, service triggers, a learner process and
the scripted commanders."""

from __future__ import annotations

import time

import numpy as np

from cmaml_ros.env import task_suite
from cmaml_ros.msgs_py import contract as C

TASK = task_suite("env2").seeds[0]

SIM = ["--ros-args", "-p", "suite:=env2", "-p", f"task:={TASK}"]


def _env(**kw):
    from cmaml_ros.learner.vector_env import RosVectorEnv

    return RosVectorEnv(
        kw.pop("namespaces", [""]), suite="env2", timeout_s=kw.pop("timeout_s", 20.0), **kw
    )


def _same_step(got, want):
    """Two VectorEnv step results equal bit for bit (obs, reward, flags, every info key)."""
    for g, w in zip(got[:4], want[:4], strict=True):
        assert g.dtype == w.dtype and np.array_equal(g, w)
    gi, wi = got[4], want[4]
    for k in (*C.COST_FIELDS, "goal_met", "task"):
        assert np.array_equal(gi[k], wi[k]), k
    assert ("final_obs" in gi) == ("final_obs" in wi)
    if "final_obs" in wi:
        assert np.array_equal(gi["_final_obs"], wi["_final_obs"])
        assert np.array_equal(gi["final_obs"][wi["_final_obs"]], wi["final_obs"][wi["_final_obs"]])
        for k in ("return", "cost", "length"):
            assert np.array_equal(gi["episode"][k], wi["episode"][k]), k


def _port_open(address: str) -> bool:
    """Whether something listens on the UDP port (the server's socket shows in /proc)."""
    port = int(address.split(":")[1])
    for line in open("/proc/net/udp").read().splitlines()[1:]:
        if int(line.split()[1].split(":")[1], 16) == port:
            return True
    return False


def _stats(timeout_s=10.0) -> dict:
    from cmaml_ros.ros.calls import sim_stats as _sim_stats

    return _sim_stats(timeout_s)


def _try(fn):
    try:
        return fn()
    except Exception:
        return None


def _call_trigger(name: str, timeout_s=10.0):
    import rclpy
    from std_srvs.srv import Trigger

    node = rclpy.create_node("trigger_caller")
    try:
        cli = node.create_client(Trigger, name)
        assert cli.wait_for_service(timeout_sec=timeout_s)
        fut = cli.call_async(Trigger.Request())
        end = time.monotonic() + timeout_s
        while not fut.done() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert fut.done()
        return fut.result()
    finally:
        node.destroy_node()


def _learner(procs, ns_param: str, out, *extra):
    return procs.start(
        "cmaml_ros.learner_node",
        "--ros-args",
        "-p",
        f"namespaces:={ns_param}",
        "-p",
        f"out:={out}",
        "-p",
        "suite:=env2",
        *extra,
    )


# A service answer on a machine busy with other ROS processes takes seconds: a bound for
# hangs, not a speed check.
LIFECYCLE_T = 30.0

COMMANDER = """
import rclpy, time
from geometry_msgs.msg import TwistStamped
rclpy.init()
node = rclpy.create_node("commander")
pub = node.create_publisher(TwistStamped, "cmd_vel", 10)
print("commanding", flush=True)
while True:
    m = TwistStamped()
    m.twist.linear.x = 1.0
    pub.publish(m)
    time.sleep(0.02)
"""

CIRCLER = COMMANDER.replace(
    "m.twist.linear.x = 1.0", "m.twist.linear.x = 0.5\n    m.twist.angular.z = 0.5"
)

LAUNCH = """
launch:
- arg: {name: task, default: "TASK"}
- node:
    pkg: cmaml_ros
    exec: sim_node
    name: sim
    param:
    - {from: PARAMS}
    - {name: task, value: $(var task)}
- node: {pkg: cmaml_ros, exec: safety_monitor, name: safety_monitor}
- node:
    pkg: cmaml_ros
    exec: learner_node
    name: learner
    on_exit: shutdown
    param:
    - {name: updates, value: 1}
    - {name: steps_per_update, value: 300}
    - {name: out, value: OUT}
"""
