"""The graph and parameter tools against real nodes: params files load and list every parameter,
out-of-range values are refused with a reason, and describe / call / publish / stream.

Each test has its own ROS_DOMAIN_ID on localhost, ends every process it starts, and every
wait has a timeout."""

from __future__ import annotations

import subprocess
import sys
import threading
from pathlib import Path

import pytest
from rosnodes import (
    SIM,
    TASK,
    _stats,
    _try,
)
from rosproc import session, wait_until

from cmaml_ros.env import task_suite
from cmaml_ros.msgs_py import contract as C


@pytest.mark.parametrize(
    "module, node",
    [("cmaml_ros.sim_node", "/sim"), ("cmaml_ros.safety_monitor", "/safety_monitor")],
)
def test_the_shipped_params_files_load_and_name_every_parameter(ros, tmp_path, module, node):
    """config/<node>.yaml, given with --params-file, sets what it says (here one value is
    changed to prove the file is read); its keys are the node's parameters."""
    import yaml

    from cmaml_ros.cli.graph import tools

    name = module.rsplit(".", 1)[1]
    spec = yaml.safe_load((Path(__file__).parents[1] / f"config/{name}.yaml").read_text())
    params = next(iter(spec.values()))["ros__parameters"]
    changed = {"sim_node": ("task", TASK), "safety_monitor": ("cost_limit", 7.5)}[name]
    params[changed[0]] = changed[1]
    f = tmp_path / "params.yaml"
    f.write_text(yaml.safe_dump(spec))
    _, procs = ros
    procs.wait_ready(procs.start(module, "--ros-args", "--params-file", str(f)))
    got = {name: value for name, _t, value, *_ in tools.param_describe(node, list(params), 30.0)}
    assert got == params  # one call for all (a client per parameter took ~1 s each)


@pytest.mark.parametrize(
    "module, cls, key, params_file",
    [
        ("learner.params", "LearnerParams", "/**/learner", "learner_node"),
        ("viz_node", "VizParams", "/**/viz", "viz_node"),
    ],
)
def test_a_params_file_lists_its_nodes_dataclass(module, cls, key, params_file):
    import dataclasses
    import importlib

    import yaml

    fields = dataclasses.fields(getattr(importlib.import_module(f"cmaml_ros.{module}"), cls))
    spec = yaml.safe_load((Path(__file__).parents[1] / f"config/{params_file}.yaml").read_text())
    params = spec[key]["ros__parameters"]
    want = {
        f.name: f.default_factory() if f.default is dataclasses.MISSING else f.default
        for f in fields
    }
    assert params == want


def test_parameters_out_of_range_are_refused_with_a_reason(ros):
    from cmaml_ros.cli.graph import tools

    _, procs = ros
    # Each call makes a client that must find the sim's services first: on a busy machine
    # that has taken more than the tools' 5 s default (a CI run under load), so the test
    # gives every call 30 s; a refusal still comes back at once.
    T = 30.0
    sim = procs.start("cmaml_ros.sim_node", *SIM)
    assert wait_until(lambda: _try(lambda: tools.param_get("/sim", "task", 2.0)) == TASK, 20)
    with pytest.raises(tools.ToolError, match="task 2 is not in suite 'env2'"):
        tools.param_set("/sim", "task", "2", T)
    with pytest.raises(tools.ToolError, match="mode must be lockstep or realtime"):
        tools.param_set("/sim", "mode", "fast", T)
    with pytest.raises(tools.ToolError, match="refused rate_hz"):
        tools.param_set("/sim", "rate_hz", "5000", T)
    with pytest.raises(tools.ToolError, match="is not a int"):
        tools.param_set("/sim", "task", "seven", T)
    # Safety settings are read-only at runtime by default, with the reason.
    mon = procs.start("cmaml_ros.safety_monitor")
    procs.wait_ready(mon)
    with pytest.raises(tools.ToolError, match="cost_budget is a safety setting, read-only"):
        tools.param_set("/sim", "cost_budget", "100.0", T)
    with pytest.raises(tools.ToolError, match="cost_limit is a safety setting, read-only"):
        tools.param_set("/safety_monitor", "cost_limit", "100.0", T)
    assert tools.param_get("/safety_monitor", "cost_limit", T) == 5.0
    other = task_suite("env2").seeds[3]
    assert "set /sim task" in tools.param_set("/sim", "task", str(other), T)
    assert tools.param_get("/sim", "task", T) == other
    # Steering is visible where the operator reads the sim: the change and what it means.
    said = f"parameter task set to {other}: each robot starts it at its next episode"
    assert procs.outputs[sim.pid].wait_for(said, 30)
    assert "parameter mode set" not in procs.output(sim)  # refused changes are not logged


def test_the_ros_tools_describe_call_publish_and_stream_against_a_real_sim(ros):
    """param list / describe, service call, topic pub and interface show (in this process,
    as the CLI calls them), and topic echo streaming until Ctrl-C (its own process)."""
    from cmaml_ros.cli.graph import tools

    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", *SIM)
    procs.wait_ready(sim)
    rows = {row[0]: row for row in tools.param_describe("/sim", None, 30.0)}
    _name, typ, value, description, ranges, read_only, constraints = rows["cost_budget"]
    # a safety setting: read-only, as `param set` finds it (test_param_read_only.py)
    assert (typ, value, ranges, read_only) == ("double", -1.0, "-1.0..1000000.0", True)
    assert "allow_runtime_changes:=true" in constraints and not rows["task"][5]
    assert "the command gate" in description and rows["cmd_timeout_s"][2] == 0.5
    assert tools.service_call("/" + C.RESET_SRV, "std_srvs/srv/Trigger", None, 30.0)["success"]
    twist = {"twist": {"linear": {"x": 0.5}}}
    assert tools.topic_pub("/" + C.CMD_VEL, "geometry_msgs/msg/TwistStamped", twist) == 1
    with session():  # the lockstep sim stepped on that command
        assert wait_until(lambda: int(_stats().get("steps", 0)) >= 1, 30)
    with pytest.raises(tools.ToolError, match="has no field 'twst'"):
        tools.topic_pub("/" + C.CMD_VEL, "geometry_msgs/msg/TwistStamped", {"twst": {}})
    shown = tools.interface_show("geometry_msgs/msg/TwistStamped")
    assert "geometry_msgs/Twist twist" in shown and "double x" in shown
    from clirun import cli

    r = cli("interface", "show", "std_srvs/srv/Trigger")  # the CLI's wiring, in process
    assert r.returncode == 0 and "boolean success" in r.stdout
    echo = subprocess.Popen(
        [sys.executable, "-m", "cmaml_ros.cli", "topic", "echo", "/sim/stats"],
        env=procs.env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    procs.procs.append(echo)
    seen: list[str] = []
    threading.Thread(target=lambda: seen.extend(echo.stdout), daemon=True).start()
    # it streams (stats come at 1 Hz) until Ctrl-C: two messages, and it is still running
    assert wait_until(lambda: sum(x.strip() == "---" for x in list(seen)) >= 2, 60), seen[-20:]
    assert echo.poll() is None
    assert procs.stop(echo) == 0


def test_fast_dds_logs_to_stderr_and_announces_every_half_second():
    """The project's Fast DDS profile (ros/fastdds_profile.xml, used unless the user names
    one): its log consumer sends every level to stderr, so a tool's stdout is its answer alone
    (a shared-memory transport error once came before `param get`'s value); participants
    re-announce every 0.5 s."""
    import xml.etree.ElementTree as ET

    from cmaml_ros.ros.session import FASTDDS_PROFILE

    ns = {"d": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    root = ET.parse(FASTDDS_PROFILE).getroot()
    assert root.tag == f"{{{ns['d']}}}dds"
    log = root.find("d:log", ns)
    assert log.findtext("d:use_default", namespaces=ns) == "FALSE"
    consumers = log.findall("d:consumer", ns)
    assert [c.findtext("d:class", namespaces=ns) for c in consumers] == ["StdoutErrConsumer"]
    prop = consumers[0].find("d:property", ns)
    assert prop.findtext("d:name", namespaces=ns) == "stderr_threshold"
    assert prop.findtext("d:value", namespaces=ns) == "Log::Kind::Info"  # the least severe
    lease = root.find(".//d:participant//d:leaseAnnouncement", ns)
    assert (lease.findtext("d:sec", namespaces=ns), lease.findtext("d:nanosec", namespaces=ns)) == (
        "0",
        "500000000",
    )


def test_a_reliable_readers_acknowledgement_comes_within_a_second(ros):
    """With the project's writer profile (heartbeat every 0.1 s) a reader in another process
    acknowledges a reliable message within 1 s: the learner waits 0.5 s for its last policy
    and metrics to be acknowledged before it stops (with Fast DDS's 3-s default heartbeat that
    took 2-2.5 s here, so it warned at every stop)."""
    import rclpy
    from rclpy.duration import Duration
    from rosproc import session, wait_until
    from sensor_msgs.msg import JointState

    from cmaml_ros.msgs_py import contract as C

    _, procs = ros
    procs.wait_ready(procs.start("cmaml_ros.safety_monitor"))  # a reliable reader of /step
    with session():
        node = rclpy.create_node("ack_writer")
        step = node.create_publisher(JointState, "/" + C.STEP, C.STEP_PUB_QOS)
        assert wait_until(lambda: step.get_subscription_count() >= 1, 60)
        for _ in range(3):
            step.publish(JointState())  # (not a valid step: the monitor skips it, and acks)
            assert step.wait_for_all_acked(Duration(seconds=1)), "no acknowledgement in 1 s"
        node.destroy_node()
