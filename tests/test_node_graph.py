"""The graph as a robot developer sees it, through real node processes: every node has a name
of its own on the graph (started by hand with remapped names, and by `cmaml-ros launch`, which
renames every node it starts), and every node answers `param get` within 2 s while at its
heaviest work. Each test has its own ROS_DOMAIN_ID on localhost, ends every process it starts,
and every wait is an event with a timeout."""

from __future__ import annotations

import collections
import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rosproc import Output, session, wait_until

from cmaml_ros.env import task_suite
from cmaml_ros.models import SHIPPED as MODEL
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.ros.session import READY_LINE

TASK = task_suite("env2").seeds[0]
ANSWER_S = 2.0  # every node answers a parameter request within this, however busy
STOPPED = "finetune stopped at update"  # the learner's last line: saved, closing
SHARED_LOG = "Publisher already registered for node name"  # rcl: a second node of one name


def _graph(node) -> list[str]:
    """Every node on the graph as '/ns/name', helper nodes included, one entry per node (a
    name that two nodes share is there twice); this test's own node left out."""
    me = node.get_fully_qualified_name()
    names = (f"{ns.rstrip('/')}/{n}" for n, ns in node.get_node_names_and_namespaces())
    return sorted(n for n in names if n != me)


def _shared(names: list[str]) -> list[str]:
    return sorted(n for n, k in collections.Counter(names).items() if k > 1)


def _helpers_of(fqn: str, names: list[str]) -> list[str]:
    """The helper nodes named after the node fqn: `_<its name>_...` in its namespace."""
    ns, _, name = fqn.rpartition("/")
    return [n for n in names if n.startswith(f"{ns}/_{name}_")]


def _cli(env, *args, timeout=120):
    return subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", *map(str, args)],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _assert_every_name_unique(env, nodes: dict[str, bool], timeout_s: float = 180.0) -> None:
    """nodes: '/ns/name' -> whether that node has helper nodes. Waits until every one is on
    the graph, each with its helpers (a name that two nodes share ends the wait at once), then
    checks that no name is on the graph twice: here, and in `cmaml-ros node list -a` (a
    process of its own, as a user runs it)."""
    import rclpy

    seen: list[str] = []

    def complete(names: list[str]) -> list[str]:
        return [n for n, h in nodes.items() if n not in names or (h and not _helpers_of(n, names))]

    def settled() -> bool:
        seen[:] = _graph(probe)
        return bool(_shared(seen)) or not complete(seen)

    with session():
        probe = rclpy.create_node("_test_graph_probe")
        try:
            wait_until(settled, timeout_s, 0.1)
        finally:
            probe.destroy_node()
    assert not _shared(seen), f"names that several nodes share: {_shared(seen)}; graph: {seen}"
    assert not complete(seen), f"not on the graph, or without its helpers: {complete(seen)}; {seen}"
    # `node list -a` discovers in its own process (CMAML_ROS_NO_DAEMON, tests/conftest.py): a
    # listing may come before every participant answered, so it is asked until it has every
    # node; each listing must name each node once
    listed: list[str] = []
    for _ in range(5):
        r = _cli(env, "node", "list", "-a", "--no-daemon", "--wait", "20")
        assert r.returncode == 0, r.stderr[-2000:]
        listed = r.stdout.split()
        assert not _shared(listed), f"`node list -a` names nodes twice: {_shared(listed)}"
        if not complete(listed):
            break
    assert not complete(listed), f"`node list -a` never listed {complete(listed)}: {listed}"


def test_every_node_has_a_name_of_its_own_on_the_graph_started_by_hand(ros, tmp_path):
    """Every node kind, started as the README does, some with `-r __node:=NAME` (which ROS
    applies to every node of the process) and two learners side by side in one namespace:
    each node and each of its helper nodes has a name nothing else on the graph has."""
    _, procs = ros
    waiting = ["-p", "namespaces:=['/nowhere']", "-p", "timeout_s:=1.0", "-p", "suite:=env2"]
    l1, l2, bag = (f"out:={tmp_path / d}" for d in ("l1", "l2", "bag"))
    sensors = ["-p", "observe:=sensors", "-p", f"policy:={MODEL}", "-p", "autostart:=true"]
    started = {  # '/ns/name' -> (has helper nodes, module and arguments)
        "/sim2": (True, ["cmaml_ros.sim_node", "-r", "__node:=sim2", "-p", f"task:={TASK}"]),
        "/monitor2": (True, ["cmaml_ros.safety_monitor", "-r", "__node:=monitor2"]),
        "/learner": (True, ["cmaml_ros.learner_node", "-p", l1, *waiting]),
        "/learner2": (True, ["cmaml_ros.learner_node", "-r", "__node:=learner2", "-p", l2, *waiting]),
        # observe:=sensors: it reads its sensor topics on a helper node
        "/d/deploy2": (True, ["cmaml_ros.deploy_node", "-r", "__ns:=/d", "-r", "__node:=deploy2", *sensors]),
        "/rec2": (False, ["cmaml_ros.bags.recorder", "-r", "__node:=rec2", "-p", bag]),
        "/viz2": (False, ["cmaml_ros.viz_node", "-r", "__node:=viz2", "-p", "port:=0"]),
    }  # fmt: skip
    ps = [procs.start(argv[0], "--ros-args", *argv[1:]) for _h, argv in started.values()]
    for p in ps:
        procs.wait_ready(p, 240)
    _assert_every_name_unique(procs.env, {n: h for n, (h, _argv) in started.items()})
    for p in ps:  # rosout's word for two nodes of one name in a process
        assert SHARED_LOG not in procs.output(p), procs.output(p)[-2000:]


LAUNCH = """
launch:
- node:
    pkg: cmaml_ros
    exec: sim_node
    name: sim
    param:
    - {name: suite, value: env2}
    - {name: task, value: TASK}
- node: {pkg: cmaml_ros, exec: safety_monitor, name: safety_monitor}
- node:
    pkg: cmaml_ros
    exec: viz_node
    name: viz
    param:
    - {name: port, value: 0}
- node:
    pkg: cmaml_ros
    exec: recorder
    name: recorder
    param:
    - {name: out, value: BAG}
- node:
    pkg: cmaml_ros
    exec: deploy_node
    name: deploy
    namespace: /d
    param:
    - {name: observe, value: sensors}
    - {name: policy, value: MODEL}
    - {name: autostart, value: true}
- node:
    pkg: cmaml_ros
    exec: learner_node
    name: learner
    param:
    - {name: action, value: true}
    - {name: updates, value: 3}
    - {name: out, value: OUT}
"""


@pytest.mark.e2e
def test_every_node_has_a_name_of_its_own_on_the_graph_started_by_launch(ros, tmp_path):
    """A launch file of every node kind (`-r __node:=NAME` for each, as ros2 launch does):
    no name on the graph twice, and `param get` on each launched node answers with the value
    the launch file gave it (a node that shared its name with a helper answered for it)."""
    _, procs = ros
    text = LAUNCH.replace("TASK", str(TASK)).replace("MODEL", str(MODEL))
    text = text.replace("BAG", str(tmp_path / "bag")).replace("OUT", str(tmp_path / "learner"))
    path = tmp_path / "every.launch.yaml"
    path.write_text(text)
    launch = subprocess.Popen(
        [sys.executable, "-m", "cmaml_ros.cli", "launch", str(path)],
        env=procs.env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,  # its nodes too can be ended if the launcher cannot
    )
    out = Output(launch)
    try:
        # the last node started (each starts on the one before's readiness line), and the
        # learner's action served: every node and helper of the stack exists
        assert out.wait_for(f"[/learner] {READY_LINE}", 400), out.text()[-3000:]
        assert out.wait_for("goals (cmaml_ros_interfaces/action/Finetune)", 240), out.text()[-3000:]
        nodes = {"/sim": True, "/safety_monitor": True, "/viz": False, "/recorder": False}
        nodes |= {"/d/deploy": True, "/learner": True}
        _assert_every_name_unique(procs.env, nodes)
        given = {
            ("/learner", "updates"): "3",
            ("/sim", "task"): str(TASK),
            ("/safety_monitor", "cost_limit"): "5.0",
            ("/viz", "port"): "0",
            ("/recorder", "out"): str(tmp_path / "bag"),
            ("/d/deploy", "observe"): "sensors",
        }
        for (node, name), want in given.items():
            r = _cli(procs.env, "param", "get", node, name, "--timeout", "20")
            assert (r.returncode, r.stdout.strip()) == (0, want), (node, name, r.stderr[-1000:])
    finally:
        if launch.poll() is None:
            launch.send_signal(signal.SIGINT)  # the launcher ends its nodes, the last first
            try:
                launch.wait(timeout=120)
            except subprocess.TimeoutExpired:
                os.killpg(launch.pid, signal.SIGKILL)
                launch.wait(timeout=10)
        out.thread.join(10)
    assert "launch: exit codes:" in out.text(), out.text()[-3000:]
    assert SHARED_LOG not in out.text(), out.text()[-3000:]


def test_a_launch_file_that_gives_two_nodes_one_name_is_refused(tmp_path):
    from cmaml_ros.ros.launch import LaunchError, load_launch

    def launch(*nodes: str):
        path = tmp_path / "two.launch.yaml"
        path.write_text("launch:\n" + "".join(f"- node: {{pkg: cmaml_ros, {n}}}\n" for n in nodes))
        return load_launch(path)

    for first, second, name in (
        ("exec: sim_node, name: sim", "exec: safety_monitor, name: sim", "/sim"),
        ("exec: sim_node, namespace: /a", "exec: sim_node, namespace: /a", "/a/sim_node"),
        ("exec: sim_node, namespace: /a, name: s", "exec: sim_node, namespace: a, name: s", "/a/s"),
    ):
        with pytest.raises(LaunchError, match=f"a second node named {name};"):
            launch(first, second)
    one_each = launch("exec: sim_node, namespace: /a, name: s", "exec: sim_node, name: s")
    assert [n.label for n in one_each.nodes] == ["/a/s", "/s"]


class _ParamProbe:
    """`param get` of one parameter of each node, one node after the other, through clients
    kept for the whole test (what is timed is the node's answer, not discovery)."""

    def __init__(self, node, targets: dict[str, str]):
        from rcl_interfaces.srv import GetParameters

        self.node, self.targets = node, targets
        self.req = {n: GetParameters.Request(names=[p]) for n, p in targets.items()}
        self.clients = {
            n: node.create_client(GetParameters, f"{n}/get_parameters") for n in targets
        }
        self.answers: collections.Counter = collections.Counter()
        self.slowest = dict.fromkeys(targets, 0.0)
        self.slowest_when = dict.fromkeys(targets, "")
        self.start = time.monotonic()
        self.failures: list[str] = []

    def wait_for_services(self, timeout_s: float) -> None:
        end = time.monotonic() + timeout_s
        for n, c in self.clients.items():
            assert c.wait_for_service(timeout_sec=max(end - time.monotonic(), 0.1)), n

    def ask_each(self, phase: str) -> None:
        import rclpy
        from rcl_interfaces.msg import ParameterType

        for n, client in self.clients.items():
            t0 = time.monotonic()
            fut = client.call_async(self.req[n])
            while not fut.done() and time.monotonic() - t0 < ANSWER_S:
                rclpy.spin_once(self.node, timeout_sec=0.02)
            took = time.monotonic() - t0
            if not fut.done():
                client.remove_pending_request(fut)
                self.failures.append(f"{n}: no answer within {ANSWER_S:g} s ({phase})")
                continue
            values = fut.result().values
            if not values or values[0].type == ParameterType.PARAMETER_NOT_SET:
                self.failures.append(f"{n}: answered without its parameter {self.targets[n]!r}")
                continue
            self.answers[(n, phase)] += 1
            if took > self.slowest[n]:
                self.slowest[n] = took
                self.slowest_when[n] = f"{phase}, {t0 - self.start:.1f} s in"


def _updates_done(out: Path) -> int:
    try:
        with (out / "updates.csv").open() as f:
            return sum(1 for _ in csv.DictReader(f))
    except FileNotFoundError:
        return 0


@pytest.mark.e2e
def test_every_node_answers_param_get_within_2_s_while_at_its_heaviest_work(ros, tmp_path):
    """A learner fine-tuning the shipped policy on a lockstep sim (its rollouts drive the sim
    as fast as it steps; its updates and critic fits keep its own process busy), with the
    safety monitor, a recorder and a viz node taking every frame; beside them a deploy node
    driving a second sim. Throughout the fine-tuning every node answers `param get`."""
    import rclpy

    _, procs = ros
    ft_out = tmp_path / "ft"
    starts = [
        ("cmaml_ros.sim_node", "-p", "suite:=env2", "-p", f"task:={TASK}"),
        ("cmaml_ros.safety_monitor",),
        ("cmaml_ros.bags.recorder", "-p", f"out:={tmp_path / 'bag'}"),
        ("cmaml_ros.viz_node", "-p", "port:=0"),
        ("cmaml_ros.sim_node", "-r", "__ns:=/d", "-p", "suite:=env2", "-p", f"task:={TASK}"),
        (
            "cmaml_ros.deploy_node",
            "-r",
            "__ns:=/d",
            "-p",
            f"policy:={MODEL}",
            "-p",
            "autostart:=true",
        ),
    ]
    ps = [procs.start(m, "--ros-args", *args) for m, *args in starts]
    for p in ps:
        procs.wait_ready(p, 240)
    learner = procs.start(
        "cmaml_ros.learner_node",
        "--ros-args",
        *("-p", "suite:=env2", "-p", f"out:={ft_out}", "-p", f"init:={MODEL}"),
        *("-p", "finetune_profile:=protocol", "-p", "updates:=2", "-p", "steps_per_update:=1000"),
    )
    procs.wait_ready(learner, 240)
    targets = {
        "/sim": "task",
        "/safety_monitor": "cost_limit",
        "/recorder": "out",
        "/viz": "port",
        "/learner": "updates",
        "/d/sim": "task",
        "/d/deploy": "policy",
    }
    with session():
        from diagnostic_msgs.msg import DiagnosticArray

        from cmaml_ros.ros.session import Inbox

        node = rclpy.create_node("_test_param_probe")
        stats = Inbox(node)  # the deploy node's sim: its steps, as the window opens and ends
        stats.subscribe("d", DiagnosticArray, "/d/" + C.SIM_STATS, C.STATUS_QOS)

        def steps(timeout_s: float = 30.0) -> int:
            got: list = []
            assert wait_until(lambda: got.extend(stats.poll()) or got, timeout_s), "no /d stats"
            return int({kv.key: kv.value for kv in got[-1][1].status[0].values}["steps"])

        try:
            probe = _ParamProbe(node, targets)
            probe.wait_for_services(120)
            steps_before = steps()
            probe.start = time.monotonic()
            # Until the learner has made both its updates and saved (a phase is the number of
            # updates it had finished when asked); then it closes, and its services go
            learned = procs.outputs[learner.pid]
            end = time.monotonic() + 900
            while not learned.wait_for(STOPPED, 0) and len(probe.failures) < 5:
                assert learner.poll() is None, procs.output(learner)[-3000:]
                assert time.monotonic() < end, f"the learner ran 900 s: {procs.output(learner)}"
                probe.ask_each(f"{_updates_done(ft_out)} update(s) done")
            steps_after = steps()
        finally:
            node.destroy_node()
    assert not probe.failures, (probe.failures, procs.output(learner)[-2000:])
    assert learner.wait(timeout=120) == 0 and _updates_done(ft_out) == 2, procs.output(learner)
    # asked throughout: every node answered while the learner made its first update (its
    # rollout and its update) and its second
    for phase in ("0 update(s) done", "1 update(s) done"):
        assert all(probe.answers[(n, phase)] > 0 for n in targets), (phase, probe.answers)
    slowest = {n: f"{t:.3f} s ({probe.slowest_when[n]})" for n, t in probe.slowest.items()}
    print(f"slowest answers: {slowest}; answers: {dict(probe.answers)}")
    assert max(probe.slowest.values()) < ANSWER_S, slowest
    assert steps_after > steps_before, "the deploy node drove its sim meanwhile"
