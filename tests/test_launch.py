"""`cmaml-ros launch` and every node's exit: a launch file starts a stack in order and ends it with
its exit codes, bad files are one-line errors, conditions, and every node exits 0 soon after
SIGINT.

Each test has its own ROS_DOMAIN_ID on localhost, ends every process it starts, and every
wait has a timeout."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from rosnodes import (
    LAUNCH,
    SIM,
    TASK,
)
from rosproc import next_domain


def test_a_launch_file_starts_the_stack_in_order_and_ends_it_with_its_exit_codes(ros, tmp_path):
    _, procs = ros
    path = tmp_path / "stack.launch.yaml"
    params = Path(__file__).parents[1] / "config" / "sim_node.yaml"
    text = LAUNCH.replace("TASK", str(TASK)).replace("PARAMS", str(params))
    path.write_text(text.replace("OUT", str(tmp_path / "learner")))
    r = subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", "launch", str(path)],
        env=procs.env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    out = r.stdout
    # in order: each node started once the one before was ready
    assert out.index("[/sim] [cmaml_ros] ready") < out.index("[/safety_monitor] [cmaml_ros] ready")
    assert out.index("[/safety_monitor] [cmaml_ros] ready") < out.index(
        "[/learner] [cmaml_ros] ready"
    )
    assert "launch: /learner finished; the others were stopped" in out
    assert "launch: exit codes: /sim 0, /safety_monitor 0, /learner 0" in out
    assert (tmp_path / "learner" / "updates.csv").exists()


def test_bad_launch_files_are_one_line_errors(tmp_path):
    from clirun import cli

    for text, why in (
        ("launch:\n- node: {pkg: other, exec: sim_node}\n", "pkg must be cmaml_ros"),
        ("launch:\n- node: {pkg: cmaml_ros, exec: talker}\n", "exec must be one of"),
        ("launch:\n- node: {pkg: cmaml_ros, exec: sim_node, name: $(var x)}\n", "names no arg"),
        ("launch:\n- include: {file: x}\n", "unknown entry `include`"),
        ("launch:\n- node: {pkg: cmaml_ros, exec: viz_node, if: maybe}\n", "must be true or false"),
    ):
        path = tmp_path / "bad.launch.yaml"
        path.write_text(text)
        r = cli("launch", str(path))
        assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_launch_conditions_start_a_node_only_when_asked():
    from cmaml_ros.ros.launch import load_launch

    demo = Path(__file__).parents[1] / "launch" / "demo.launch.yaml"
    names = lambda **o: [n.name for n in load_launch(demo, o).nodes]  # noqa: E731
    assert names() == ["sim", "safety_monitor", "recorder", "learner"]
    assert names(viz="true") == ["sim", "safety_monitor", "viz", "recorder", "learner"]
    assert names(viz="0") == names()
    # the safety filter: its node and the learner's remap depend on one arg's value
    assert names(filter="lidar") == [
        "sim",
        "safety_monitor",
        "recorder",
        "safety_filter",
        "learner",
    ]
    remaps = lambda **o: [  # noqa: E731
        a
        for n in load_launch(demo, o).nodes
        if n.name == "learner"
        for a in n.argv
        if "cmd_vel" in a
    ]
    assert remaps() == ["cmd_vel:=cmd_vel"]
    assert (
        remaps(filter="lidar")
        == remaps(filter="critic", critic="c.json")
        == ["cmd_vel:=cmd_vel_raw"]
    )


def test_launch_logic_substitutions_read_as_ros_2_launch_does(tmp_path):
    from cmaml_ros.ros.launch import LaunchError, substitute

    args = {"f": "lidar", "on": "True"}
    for text, want in (
        ("$(equals $(var f) lidar)", "true"),
        ("$(not-equals $(var f) lidar)", "false"),
        ("$(equals $(var on) true)", "true"),  # booleans compare by value
        ("$(if $(equals $(var f) none) a b)", "b"),
        ("$(if $(var on) a)", "a"),
        ("x_$(if false a b)_y", "x_b_y"),
    ):
        assert substitute(text, args, "t") == want, text
    for text, why in (
        ("$(if maybe a b)", "true or false"),
        ("$(equals a)", "two values"),
        ("$(env HOME)", "does not read"),
    ):
        try:
            substitute(text, args, "t")
        except LaunchError as e:
            assert why in str(e), e
        else:
            raise AssertionError(f"{text} was read")


def test_every_node_exits_0_within_2_s_of_sigint_3_times_out_of_3(tmp_path):
    from rosproc import READY_LINE, Output, ros_env_vars

    modules = {
        "sim": ["cmaml_ros.sim_node", *SIM],
        "monitor": ["cmaml_ros.safety_monitor"],
        # (finetune, waiting for a sim that never comes: Ctrl-C while it waits)
        "learner": ["cmaml_ros.learner_node", "--ros-args", "-p", "timeout_s:=1.0"],
        "deploy": ["cmaml_ros.deploy_node"],
    }
    for name, argv in modules.items():
        failures = []
        # 3 processes at once, each in its own domain (3 exits per node, 12 starts: ~14 s of
        # the suite); the chaos soak (make test-bench) adds hundreds of restarts.
        for batch in range(1):
            procs = []
            for k in range(3):
                cwd = tmp_path / f"{name}{batch}{k}"
                cwd.mkdir()
                p = subprocess.Popen(
                    [sys.executable, "-m", *argv],
                    env=ros_env_vars(next_domain()),
                    cwd=cwd,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                )
                procs.append((p, Output(p)))
            try:
                # What is measured is shutdown, so signal a node once it is up: built, on
                # the graph, its Ctrl-C handler installed (start-up under load is not bounded).
                for _p, out in procs:
                    assert out.wait_for(READY_LINE, 180), f"{name} never ready: {out.text()[-500:]}"
                # One at a time, 2 s from its signal to its exit: a node checks for Ctrl-C at
                # least every 0.1 s and then closes its DDS entities (~0.3 s idle); the rest
                # is headroom for a loaded machine. (The others keep running meanwhile.)
                for p, out in procs:
                    t0 = time.monotonic()
                    p.send_signal(signal.SIGINT)
                    try:
                        rc = p.wait(timeout=2.0)
                    except subprocess.TimeoutExpired:
                        rc = f"timeout after {time.monotonic() - t0:.1f} s"
                    if rc != 0:
                        failures.append((rc, out.text(1.0)[-500:]))
            finally:
                for p, _out in procs:
                    if p.poll() is None:
                        p.kill()
                        p.wait()
        assert not failures, f"{name}: {failures[:2]}"
