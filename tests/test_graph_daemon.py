"""The graph daemon (cli/graph/daemon.py): `node list` asks it, it follows the graph as it
changes, it refuses what is not a request of ours, and it leaves when told."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import pytest
from rosproc import wait_until

from cmaml_ros.cli.graph import daemon as graph_daemon


def _cli(env, *args, timeout=60):
    r = subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return r.stdout


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie has left
        return f.read().split(") ")[1][0] != "Z"


def _daemons_of(runtime_dir) -> list[int]:
    """The pids of graph daemons whose runtime directory is this test's (never another's)."""
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            with open(f"/proc/{d}/cmdline", "rb") as f:
                if b"cmaml_ros.cli.graph.daemon" not in f.read():
                    continue
            with open(f"/proc/{d}/environ", "rb") as f:
                if f"XDG_RUNTIME_DIR={runtime_dir}".encode() in f.read().split(b"\0"):
                    pids.append(int(d))
        except OSError:
            continue
    return pids


def test_node_list_asks_a_daemon_that_follows_the_graph_and_leaves_when_told(ros, tmp_path):
    _domain, procs = ros
    env = {k: v for k, v in procs.env.items() if k != "CMAML_ROS_NO_DAEMON"}
    env["XDG_RUNTIME_DIR"] = str(tmp_path)  # this test's daemon, apart from any other
    procs.wait_ready(procs.start("cmaml_ros.safety_monitor"))
    try:
        assert _cli(env, "node", "list").split() == ["/safety_monitor"]  # starts the daemon
        status = _cli(env, "daemon", "status")
        pid = int(status.split()[2].rstrip(","))
        path = graph_daemon.socket_path(env)  # (pytest's tmp_path is too long: under /tmp)
        assert _alive(pid) and str(path) in status and _daemons_of(tmp_path) == [pid]
        procs.wait_ready(procs.start("cmaml_ros.deploy_node"))
        # a node that joined after the daemon settled shows up (DDS keeps its graph current)
        assert wait_until(lambda: "/deploy" in _cli(env, "node", "list").split(), 30)
        assert "/_cmaml_ros_daemon" not in _cli(env, "node", "list", "-a")  # not itself
        assert "/safety_monitor [" not in _cli(env, "topic", "list")
        assert _cli(env, "node", "list", "--no-daemon").split() == ["/deploy", "/safety_monitor"]
        # something that is not a request of ours gets an error line, and the daemon goes on
        with socket.socket(socket.AF_UNIX) as s:
            s.settimeout(10)
            s.connect(str(path))
            s.sendall(b'{"op": "rm -rf"}\n')
            assert "error" in json.loads(s.makefile().readline())
        assert _cli(env, "daemon", "stop").strip() == "stopped"
        assert wait_until(lambda: not _alive(pid), 30) and not path.exists()
        assert _daemons_of(tmp_path) == []
        assert "no daemon is running" in _cli(env, "daemon", "status")
    finally:
        for left in _daemons_of(tmp_path):  # whatever failed above, no daemon outlives the test
            os.kill(left, 9)


def test_a_socket_directory_others_could_open_is_refused(tmp_path, monkeypatch):
    tmp_path = tmp_path.parent / "s"  # short enough to hold the socket (else /tmp is used)
    tmp_path.mkdir(exist_ok=True)
    d = tmp_path / f"cmaml_ros-{os.getuid()}"
    d.mkdir(mode=0o755)
    d.chmod(0o755)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    with pytest.raises(graph_daemon.DaemonUnavailable, match="not a private directory"):
        graph_daemon.socket_path()
