"""`param describe` says read-only exactly where `param set` is refused: the nodes' own
descriptors, through real node processes (each test has its own ROS_DOMAIN_ID on localhost,
ends what it starts, and every wait has a timeout)."""

from __future__ import annotations

from clirun import cli_process
from rosproc import session

from cmaml_ros.env import task_suite

TASK = task_suite("env2").seeds[0]
T = 30.0  # each service call's bound: a busy machine discovers slowly; answers come at once


def _described_and_refused(node_name: str) -> dict[str, tuple[bool, bool]]:
    """{parameter: (its descriptor says read-only, setting it to its own value is refused)}
    for every parameter of a running node (one request each: list, describe, get, set)."""
    import rclpy
    from rcl_interfaces.msg import Parameter
    from rcl_interfaces.srv import (
        DescribeParameters,
        GetParameters,
        ListParameters,
        SetParameters,
    )

    from cmaml_ros.ros.calls import call_service

    node = rclpy.create_node("read_only_probe")
    try:
        names = sorted(
            call_service(
                node, ListParameters, f"{node_name}/list_parameters", ListParameters.Request(), T
            ).result.names
        )
        desc = call_service(
            node,
            DescribeParameters,
            f"{node_name}/describe_parameters",
            DescribeParameters.Request(names=names),
            T,
        ).descriptors
        values = call_service(
            node,
            GetParameters,
            f"{node_name}/get_parameters",
            GetParameters.Request(names=names),
            T,
        ).values
        same = [Parameter(name=n, value=v) for n, v in zip(names, values, strict=True)]
        results = call_service(
            node,
            SetParameters,
            f"{node_name}/set_parameters",
            SetParameters.Request(parameters=same),
            T,
        ).results  # one result per parameter (not atomic)
    finally:
        node.destroy_node()
    return {
        n: (d.read_only, not r.successful) for n, d, r in zip(names, desc, results, strict=True)
    }


def test_every_parameter_described_read_only_is_refused_and_no_other(ros):
    """The class: for every parameter of the sim and the safety monitor (as started by
    default, and with allow_runtime_changes:=true), setting it to the value it has is refused
    exactly when its descriptor says read-only. (The safety settings were refused while
    describe said `read-only: no`.)"""
    _, procs = ros
    unlocked = ["--ros-args", "-r", "__ns:=/open", "-p", "allow_runtime_changes:=true"]
    nodes = {
        "/sim": procs.start("cmaml_ros.sim_node", "--ros-args", "-p", f"task:={TASK}"),
        "/safety_monitor": procs.start("cmaml_ros.safety_monitor"),
        "/open/safety_monitor": procs.start("cmaml_ros.safety_monitor", *unlocked),
    }
    for p in nodes.values():
        procs.wait_ready(p)
    with session():
        seen = {name: _described_and_refused(name) for name in nodes}
    for name, params in seen.items():
        wrong = {p: v for p, v in params.items() if v[0] != v[1]}
        assert not wrong, (name, "(described read-only, refused)", wrong)
    safety = ("cost_limit", "estop_policy", "clear_on_episode", "sim_namespace")
    assert all(seen["/safety_monitor"][p] == (True, True) for p in safety), seen
    assert all(seen["/open/safety_monitor"][p] == (False, False) for p in safety), seen
    assert seen["/safety_monitor"]["horizon"] == (False, False)
    for p in ("cost_budget", "cmd_timeout_s", "estop_action", "num_envs"):
        assert seen["/sim"][p] == (True, True), (p, seen["/sim"])
    assert seen["/sim"]["task"] == (False, False)


def test_param_describe_says_read_only_where_param_set_is_refused(ros):
    """The CLI as a user runs it: `param describe /safety_monitor cost_limit` says read-only,
    with why and how to change it, and `param set` is refused with the same words; a monitor
    started with allow_runtime_changes:=true says no, and takes the new value."""
    _, procs = ros
    mon = procs.start("cmaml_ros.safety_monitor")
    free = procs.start(
        "cmaml_ros.safety_monitor", "--ros-args", "-r", "__ns:=/open",
        "-p", "allow_runtime_changes:=true",
    )  # fmt: skip
    procs.wait_ready(mon)
    procs.wait_ready(free)

    def run(*args):
        return cli_process(*args, "--timeout", str(T), env=procs.env, timeout=120)

    r = run("param", "describe", "/safety_monitor", "cost_limit")
    assert r.returncode == 0, r.stderr[-2000:]
    assert "  read-only: yes" in r.stdout, r.stdout
    why = "cost_limit is a safety setting, read-only at runtime"
    assert f"  constraints: {why}" in r.stdout and "allow_runtime_changes:=true" in r.stdout
    r = run("param", "set", "/safety_monitor", "cost_limit", "7.0")
    assert r.returncode == 2 and why in r.stderr, (r.stdout, r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    r = run("param", "describe", "/safety_monitor", "horizon")  # not a safety setting
    assert r.returncode == 0 and "  read-only: no" in r.stdout, r.stdout
    assert "constraints" not in r.stdout

    r = run("param", "describe", "/open/safety_monitor", "cost_limit")
    assert r.returncode == 0 and "  read-only: no" in r.stdout, r.stdout
    r = run("param", "set", "/open/safety_monitor", "cost_limit", "7.0")
    assert r.returncode == 0, r.stderr[-2000:]
    r = run("param", "get", "/open/safety_monitor", "cost_limit")
    assert r.returncode == 0 and r.stdout.strip() == "7.0", (r.stdout, r.stderr[-2000:])


def test_the_reference_marks_every_parameter_a_node_refuses_at_runtime():
    """docs/reference.md's read-only cell: `yes` for a read-only field, `yes, unless
    allow_runtime_changes:=true` for a node's safety settings (the ones it refuses at runtime
    unless started so; the cell was blank for those), blank for the rest."""

    from cmaml_ros import reference
    from cmaml_ros.ros.params import specs
    from cmaml_ros.safety_monitor import SafetyMonitor
    from cmaml_ros.sim import params as sim_params

    safety = {"sim": sim_params.SAFETY_PARAMS, "safety_monitor": SafetyMonitor.SAFETY_PARAMS}
    from cmaml_ros.cli import build_parser

    text = reference.render(build_parser())
    for doc in reference.NODES:
        section = text.split(f"### {doc.name} (", 1)[1].split("\n### ", 1)[0].splitlines()
        for s in specs(reference.params_class(doc)):
            row = next(x for x in section if x.startswith(f"| `{s.name}` |"))
            cell = row.split(" | ")[4].strip()
            if s.read_only:
                assert cell == "yes", (doc.name, row)
            elif s.name in safety.get(doc.name, ()):
                assert cell == "yes, unless allow_runtime_changes:=true", (doc.name, row)
            else:
                assert cell == "", (doc.name, row)
