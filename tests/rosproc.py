"""Helpers for tests that start real ROS processes: isolated, always ended, never hanging."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import threading
import time

from cmaml_ros.ros.procs import ros_env_vars, stop
from cmaml_ros.ros.session import READY_LINE

# Domains 20..219. Under pytest-xdist worker k of n takes k, k + n, k + 2n, ... (never one a
# sibling worker holds); a lone run starts at a pid-dependent offset (two suites at once on
# one machine rarely meet).
_worker = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
_workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
_start = _worker if _workers > 1 else (os.getpid() % 50) * 2
_domain = itertools.count(_start, _workers)


def next_domain() -> int:
    return next(_domain) % 200 + 20  # stay within the valid 0..232 range


class Output:
    """A process's stdout + stderr, read by a thread as it comes (a pipe nobody reads fills up
    and blocks the process), so a test can wait for a line instead of sleeping."""

    def __init__(self, p: subprocess.Popen):
        self.p = p
        self.lines: list[str] = []
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.p.stdout:
            with self.cond:
                self.lines.append(line)
                self.cond.notify_all()
        with self.cond:
            self.cond.notify_all()

    def wait_for(self, text: str, timeout_s: float) -> bool:
        """Until a line containing `text` was printed (False: timeout or the process ended)."""
        end = time.monotonic() + timeout_s
        with self.cond:
            while not any(text in line for line in self.lines):
                left = end - time.monotonic()
                if left <= 0 or not self.thread.is_alive():
                    return any(text in line for line in self.lines)
                self.cond.wait(min(left, 0.5))
            return True

    def text(self, timeout_s: float = 10.0) -> str:
        """Everything printed; once the process has ended, everything it ever printed."""
        if self.p.poll() is not None:
            self.thread.join(timeout_s)
        with self.cond:
            return "".join(self.lines)


class Procs:
    """Start node processes; `stop_all` sends SIGINT, then SIGKILL after a grace period."""

    def __init__(self, domain: int):
        self.domain = domain
        self.env = ros_env_vars(domain)
        self.procs: list[subprocess.Popen] = []
        self.outputs: dict[int, Output] = {}

    def start(self, module: str, *args: str, log=None) -> subprocess.Popen:
        p = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            env=self.env,
            stdout=log or subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.procs.append(p)
        if log is None:
            self.outputs[p.pid] = Output(p)
        return p

    def output(self, p: subprocess.Popen) -> str:
        return self.outputs[p.pid].text()

    def wait_ready(self, p: subprocess.Popen, timeout_s: float = 120.0) -> None:
        """Until the node printed its readiness line (`ros.session.node_main`): built, on the
        graph, and shutting down cleanly on Ctrl-C. The bound only catches a hang: start-up
        takes 1-3 s idle and longer on a loaded machine."""
        out = self.outputs[p.pid]
        assert out.wait_for(READY_LINE, timeout_s), f"never ready:\n{out.text()[-2000:]}"

    def stop(self, p: subprocess.Popen, grace_s: float = 5.0) -> int:
        return stop(p, grace_s)

    def stop_all(self) -> None:
        for p in self.procs:
            self.stop(p)
            out = self.outputs.get(p.pid)
            if out is not None:
                out.thread.join(5.0)
                if not out.thread.is_alive():
                    p.stdout.close()


def use_domain(domain: int) -> None:
    """Point this (test) process's own rclpy at the domain, before rclpy.init."""
    os.environ["ROS_DOMAIN_ID"] = str(domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"


def wait_until(pred, timeout_s: float, step_s: float = 0.05) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(step_s)
    return pred()


def recorder_status(node, timeout_s: float = 5.0) -> dict[str, dict[str, int]]:
    """The recorder's latest self-account (`/recorder/status`): per topic received, flushed,
    matched; {} when none arrived within timeout_s. `node`: an rclpy node of this test."""
    from diagnostic_msgs.msg import DiagnosticArray

    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.ros.session import Inbox

    inbox = getattr(node, "_recorder_inbox", None)
    if inbox is None:
        inbox = node._recorder_inbox = Inbox(node)
        inbox.subscribe("s", DiagnosticArray, "/" + C.RECORDER_STATUS, C.LATCHED_QOS)
        node._recorder_last = {}
    end = time.monotonic() + timeout_s
    while True:
        got = inbox.wait(0.1)
        if got:
            node._recorder_last = {
                st.name: {kv.key: int(kv.value) for kv in st.values} for st in got[-1][1].status
            }
            return node._recorder_last
        if time.monotonic() > end:
            return node._recorder_last


def wait_recorder_matched(env, extra_topics=(), timeout_s=120.0):
    """Until the recorder and our topics have matched both ways: our cmd_vel writer sees the
    recorder (and the sim), the sim's step writer sees the recorder and its step_batch writer
    sees us, and the recorder's readers see a publisher on each topic. A
    reliable sample reaches exactly the readers matched when it is written, so after this the
    recorder gets every one."""
    from cmaml_ros.ros.calls import sim_stats as _sim_stats

    node = env.node
    topics = ["/step", "/cmd_vel", *extra_topics]
    ok = wait_until(
        lambda: (
            env.cmd_pubs[0].get_subscription_count() >= 2
            and (
                lambda st: (
                    int(st.get("step_readers", 0)) >= 1
                    and int(st.get("step_batch_readers", 0)) >= 1
                )
            )(_sim_stats(5.0))
            and all(recorder_status(node, 0.5).get(t, {}).get("matched", 0) >= 1 for t in topics)
        ),
        timeout_s,
    )
    assert ok, f"the recorder did not subscribe: {recorder_status(node, 0.5)}"


def wait_recorded(node, counts: dict[str, int], timeout_s: float = 60.0, key="received") -> dict:
    """Until the recorder reports at least counts[topic] messages `key` (received or flushed)
    for every topic; returns its status (the caller asserts)."""
    status: dict = {}

    def done():
        nonlocal status
        status = recorder_status(node, 0.5)
        return all(status.get(t, {}).get(key, -1) >= n for t, n in counts.items())

    assert wait_until(done, timeout_s), f"the recorder has not {key} {counts}: {status}"
    return status


def session():
    """This test process's own rclpy session (after `use_domain`)."""
    from cmaml_ros.ros.session import ros_session

    return ros_session([])
