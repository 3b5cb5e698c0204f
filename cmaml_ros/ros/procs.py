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


def domain_ports(domain: int) -> range:
    """The UDP ports of a ROS domain's DDS participants on this machine: RTPS's well-known
    ports, 7400 + 250 * domain + [0, 250) (discovery multicast at 0, each participant's
    unicast pair at 10 + 2 * id and 11 + 2 * id: Fast DDS and Cyclone DDS alike)."""
    base = 7400 + 250 * domain
    return range(base, base + 250)


def domains_in_use() -> set[int]:
    """The ROS domains (0..232) that a DDS participant on this machine has joined, whatever
    its discovery range: those with a UDP port of theirs bound (`/proc/net/udp`, `udp6`)."""
    used: set[int] = set()
    for table in ("/proc/net/udp", "/proc/net/udp6"):
        try:
            lines = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            try:
                port = int(line.split()[1].rsplit(":", 1)[1], 16)
            except (IndexError, ValueError):
                continue
            if port >= 7400 and (port - 7400) // 250 <= 232:
                used.add((port - 7400) // 250)
    return used


# The domains the demo picks from when ROS_DOMAIN_ID is not set: within ROS's recommended
# 1..101 (0 is everyone's default), first 1..19 (below the test suite's 20..219), never 42
# (the README's hand-run domain).
DEMO_DOMAINS = [*range(1, 20), *(d for d in range(20, 102) if d != 42)]


def pick_domain(environ=None, candidates=DEMO_DOMAINS, start: int | None = None):
    """(domain, why): the user's ROS_DOMAIN_ID when it is set; otherwise the first of
    `candidates` (from a pid-dependent place in 1..19, so two demos at once rarely race)
    that no running participant on this machine uses. ValueError: a bad ROS_DOMAIN_ID, or
    every candidate in use."""
    environ = os.environ if environ is None else environ
    given = environ.get("ROS_DOMAIN_ID", "").strip()
    if given:
        if not given.isdigit() or not 0 <= int(given) <= 232:
            raise ValueError(f"ROS_DOMAIN_ID={given!r}: expected a whole number in 0..232")
        return int(given), "your ROS_DOMAIN_ID"
    candidates = list(candidates)
    start = os.getpid() % min(19, len(candidates)) if start is None else start
    used = domains_in_use()
    for d in candidates[start:] + candidates[:start]:
        if d not in used:
            return d, "ROS_DOMAIN_ID not set: a domain no running ROS graph here uses"
    raise ValueError("every candidate ROS domain is in use here; set ROS_DOMAIN_ID")
