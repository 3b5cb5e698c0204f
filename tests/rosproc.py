"""Helpers for tests that start real ROS processes: isolated, always ended, never hanging."""

from __future__ import annotations

import itertools
import os
import subprocess
import sys
import time

from cmaml_ros.procs import ros_env_vars, stop

_domain = itertools.count(100 + (os.getpid() % 50) * 2)


def next_domain() -> int:
    return next(_domain) % 200 + 20  # stay within the valid 0..232 range


class Procs:
    """Start node processes; `stop_all` sends SIGINT, then SIGKILL after a grace period."""

    def __init__(self, domain: int):
        self.domain = domain
        self.env = ros_env_vars(domain)
        self.procs: list[subprocess.Popen] = []

    def start(self, module: str, *args: str, log=None) -> subprocess.Popen:
        p = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            env=self.env,
            stdout=log or subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.procs.append(p)
        return p

    def stop(self, p: subprocess.Popen, grace_s: float = 5.0) -> int:
        return stop(p, grace_s)

    def stop_all(self) -> None:
        for p in self.procs:
            self.stop(p)
            if p.stdout:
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


def session():
    """This test process's own rclpy session (after `use_domain`)."""
    from cmaml_ros.ros_util import ros_session

    return ros_session([])
