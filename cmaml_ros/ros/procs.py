"""Child ROS processes of the demo, the benchmarks and the tests: one private domain on
localhost each, and one way to end them (SIGINT, then SIGKILL after a grace period)."""

from __future__ import annotations

import os
import signal
import subprocess


def ros_env_vars(domain: int) -> dict:
    """This process's environment for a child in its own ROS domain, never leaving localhost."""
    env = dict(os.environ)
    env.update(
        ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1"
    )
    env.pop("ROS_STATIC_PEERS", None)
    return env


def stop(p: subprocess.Popen, grace_s: float = 5.0) -> int:
    """SIGINT, then SIGKILL if it has not exited after grace_s; the exit code."""
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=5)
    return p.returncode
