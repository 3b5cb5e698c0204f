"""Several hosts for real on this machine (scripts/netns_cluster.py): a Ray head and a Ray worker
in two network namespaces, sims in a third found through a Fast DDS discovery server, joined
by veth links to a bridge in a fourth. Skipped, with the reason, only where namespaces cannot be
made (not root, or `ip netns` refused)."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.e2e, pytest.mark.xdist_group("netns")]

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "netns_cluster.py"


def _namespaces(pid: int) -> list[str]:
    r = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, timeout=10)
    return [ln.split()[0] for ln in r.stdout.splitlines() if ln.startswith(f"cmc{pid}-")]


def _pids_with(text: str) -> list[int]:
    r = subprocess.run(["pgrep", "-f", text], capture_output=True, text=True, timeout=10)
    return [int(p) for p in r.stdout.split()]


def _skip_if_refused(rc: int, err: str) -> None:
    if rc == 2 and "skipped:" in err:
        pytest.skip(err.strip().splitlines()[-1])


def test_two_hosts_equal_one_rerun_a_killed_worker_and_find_sims_through_a_server(tmp_path):
    out = tmp_path / "report.json"
    p = subprocess.Popen(
        [sys.executable, str(SCRIPT), "--json", str(out), "--keep-dir", str(tmp_path / "w")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        stdout, err = p.communicate(timeout=900)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate(timeout=30)
    print(stdout)  # the report, in the test's output
    _skip_if_refused(p.returncode, err)
    assert p.returncode == 0, err[-3000:]
    r = json.loads(out.read_text())
    assert r["failed"] == []
    two = r["two_hosts"]
    # bit for bit the one-host run, with the work done across the link
    assert two["init_identical"] and two["metrics_identical"]
    assert two["worker_link_bytes"]["rx"] > 10_000 and two["worker_link_bytes"]["tx"] > 10_000
    assert two["efficiency"] > 0
    killed = r["worker_killed"]
    assert killed["processes_killed"] >= 2  # at least the raylet and the task's worker
    assert killed["live_nodes_after"] == 1 and killed["retries_logged"] >= 1
    assert killed["init_identical"] and killed["metrics_identical"]
    ros = r["ros_through_discovery_server"]
    assert ros["found_sims_through_server"] and not ros["without_server_sees_sim"]
    assert ros["without_server_rc"] == 0  # it looked, and saw nothing
    assert ros["init_identical"] and ros["metrics_identical"]
    assert ros["sims_link_bytes"]["tx"] > 100_000  # the sims' steps went over the link
    assert _namespaces(p.pid) == []
    # no Ray or ROS process left behind, nor Ray's session files
    assert _pids_with(str(tmp_path / "w")) == [] and _pids_with(f"/tmp/cmc{p.pid}/") == []
    assert not Path(f"/tmp/cmc{p.pid}").exists()


def test_a_run_stopped_midway_removes_its_namespaces_and_ends_their_processes(tmp_path):
    work = tmp_path / "w"
    p = subprocess.Popen(
        [sys.executable, str(SCRIPT), "--keep-dir", str(work)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 300
        # wait for the Ray head's processes inside the head namespace
        while not (_namespaces(p.pid) and _pids_with(f"/tmp/cmc{p.pid}/head")):
            if p.poll() is not None:
                _, err = p.communicate(timeout=10)
                _skip_if_refused(p.returncode, err)
                pytest.fail(f"the script ended before its cluster was up: {err[-2000:]}")
            assert time.monotonic() < deadline, "no Ray head within 300 s"
            time.sleep(0.2)
        p.send_signal(signal.SIGTERM)
        p.wait(timeout=120)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=30)
    assert p.returncode == 130
    assert _namespaces(p.pid) == []
    assert _pids_with(str(work)) == [] and _pids_with(f"/tmp/cmc{p.pid}/") == []
    assert not Path(f"/tmp/cmc{p.pid}").exists()
