"""`cmaml-ros topic hz` against a real sim, as a user runs it (its own process): `--count N`
stops after N messages, a count that does not come within `--timeout` is a one-line error,
and a count below 2 (no rate) is refused."""

from __future__ import annotations

import re

from clirun import cli_process

SIM = ("--ros-args", "-p", "suite:=env2", "-p", "task:=1", "-p", "mode:=realtime")


def test_topic_hz_count_stops_after_n_messages(ros):
    _, procs = ros
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    # The window (10 min) is never reached: it returns on the 5th message.
    r = cli_process(
        "topic", "hz", "/step", "--count", "5", "--window", "600", "--timeout", "120",
        timeout=300, env=procs.env,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    m = re.fullmatch(r"/step: ([\d.]+) Hz over 5 messages\n", r.stdout)
    assert m and float(m.group(1)) > 0, r.stdout
    # sim/stats comes once a second: 50 of them do not come within 3 s
    r = cli_process(
        "topic", "hz", "/sim/stats", "--count", "50", "--timeout", "3", timeout=300,
        env=procs.env,
    )  # fmt: skip
    assert r.returncode == 2 and "of 50 messages on /sim/stats within 3 s" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
    r = cli_process("topic", "hz", "/step", "--count", "1", timeout=300, env=procs.env)
    assert r.returncode == 2 and "--count must be 0" in r.stderr, r.stderr


def test_two_tools_at_once_have_names_of_their_own(ros):
    """Each one-shot tool's node is named after its process (`_cmaml_ros_<kind>_<pid>`, as
    ros2cli's), so two run side by side never share a name on the graph."""
    import subprocess
    import sys

    from rosproc import wait_until

    _, procs = ros
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    # two tools that wait (sim/stats comes once a second: 50 do not come within 20 s)
    cmd = [sys.executable, "-m", "cmaml_ros.cli", "topic", "hz", "/sim/stats", "--count", "50"]
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    tools = [subprocess.Popen([*cmd, "--timeout", "20"], env=procs.env, **quiet) for _ in "ab"]
    try:
        want = {f"/_cmaml_ros_topic_tool_{p.pid}" for p in tools}
        seen: set[str] = set()

        def listed() -> bool:
            r = cli_process("node", "list", "-a", "--no-daemon", timeout=120, env=procs.env)
            seen.update(r.stdout.split())
            return want <= seen

        assert wait_until(listed, 60, 0.0), (want, seen)
    finally:
        for p in tools:
            p.kill()
            p.wait(timeout=30)
