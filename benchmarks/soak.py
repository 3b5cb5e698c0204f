"""Soak test: realtime fine-tuning with the monitor and a recorder for N minutes.

    .venv/bin/python benchmarks/soak.py --minutes 20 --out benchmarks/results/soak.json

Starts sim_node (realtime, 50 Hz), safety_monitor, the recorder and learner_node (finetune,
until stopped) in a private ROS domain; samples every process's RSS every 10 s; at the end
reads the sim's missed ticks, stops everything with SIGINT and reports the RSS growth after
a 2-minute warm-up (a process with its children: the learner's update process), the
missed-step fraction and every exit code.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def rss_mb(pid: int) -> float:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def tree_rss_mb(pid: int) -> float:
    """RSS of a process and its children (the learner's update process), MB."""
    total, todo = 0.0, [pid]
    while todo:
        p = todo.pop()
        total += rss_mb(p)
        try:
            for task in Path(f"/proc/{p}/task").iterdir():
                todo += [int(c) for c in (task / "children").read_text().split()]
        except OSError:
            pass
    return total


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--warmup-minutes", type=float, default=2.0)
    ap.add_argument("--out", default="benchmarks/results/soak.json")
    args = ap.parse_args()
    domain = 200 + os.getpid() % 30
    env = dict(
        os.environ,
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        PYTHONUNBUFFERED="1",
    )
    os.environ.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    work = Path(tempfile.mkdtemp(prefix="cmaml_soak_"))
    py = sys.executable

    def start(name, *argv):
        log = (work / f"{name}.log").open("w")
        return subprocess.Popen([py, "-m", *argv], env=env, stdout=log, stderr=subprocess.STDOUT)

    procs = {
        "sim_node": start(
            "sim",
            "cmaml_ros.sim_node",
            "--ros-args",
            "-p",
            "suite:=env2",
            "-p",
            "mode:=realtime",
            "-p",
            "rate_hz:=50.0",
        ),
        "safety_monitor": start("monitor", "cmaml_ros.safety_monitor"),
        "recorder": start(
            "recorder", "cmaml_ros.bags.recorder", "--ros-args", "-p", f"out:={work / 'bag'}"
        ),
    }
    # The learner starts once the others are up (its first batch would otherwise wait on a sim
    # still importing): each prints the ready line when built, on the graph and signalled.
    from cmaml_ros.ros.session import READY_LINE

    deadline = time.monotonic() + 180
    for name in ("sim", "monitor", "recorder"):
        log = work / f"{name}.log"
        while READY_LINE not in log.read_text(errors="replace"):
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs.values()):
                raise SystemExit(f"soak: {name} never ready: {log.read_text()[-2000:]}")
            time.sleep(0.1)  # polling a log file for an event, not a fixed wait
    procs["learner_node"] = start(
        "learner",
        "cmaml_ros.learner_node",
        "--ros-args",
        "-p",
        "mode:=finetune",
        "-p",
        "updates:=0",
        "-p",
        "steps_per_update:=1000",
        "-p",
        f"out:={work / 'learner'}",
        "-p",
        "timeout_s:=10.0",
    )
    samples: dict[str, list[tuple[float, float]]] = {n: [] for n in procs}
    t0 = time.monotonic()
    warm_stats = None
    while time.monotonic() - t0 < args.minutes * 60:
        for n, p in procs.items():
            samples[n].append((time.monotonic() - t0, tree_rss_mb(p.pid)))
        if warm_stats is None and time.monotonic() - t0 >= args.warmup_minutes * 60:
            warm_stats = _stats()
        if any(p.poll() is not None for p in procs.values()):
            break
        time.sleep(10)
    end_stats = _stats()
    codes = {}
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    for n, p in procs.items():
        try:
            # Generous: a learner stopped mid-update finishes or abandons it first (its
            # update process gets 5 s, then is killed), and a loaded machine slows that.
            codes[n] = p.wait(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
            codes[n] = "killed"
    warm_t = args.warmup_minutes * 60
    growth = {}
    for n, s in samples.items():
        after = [r for t, r in s if t >= warm_t]
        base = next((r for t, r in s if t >= warm_t), float("nan"))
        growth[n] = round(max(after) - base, 1) if after else None
    w = warm_stats or {"steps": "0", "late": "0"}
    steps = int(end_stats["steps"]) - int(w["steps"])
    late = int(end_stats["late"]) - int(w["late"])
    overruns = int(end_stats.get("overruns", 0)) - int(w.get("overruns", 0))
    result = {
        "minutes": round((time.monotonic() - t0) / 60, 2),
        "rss_growth_after_warmup_mb": growth,
        "rss_end_mb": {n: round(s[-1][1], 1) for n, s in samples.items()},
        "steps_after_warmup": steps,
        "missed_steps_after_warmup": late,
        "missed_fraction": round(late / max(steps, 1), 5),
        "overruns_after_warmup": overruns,  # slots the sim skipped: its own step overran
        "latency_ms_p99": float(end_stats["latency_ms_p99"]),
        "exit_codes": codes,
        "work_dir": str(work),
    }
    print(json.dumps(result, indent=1))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


def _stats() -> dict:
    from cmaml_ros.ros.calls import sim_stats as _sim_stats
    from cmaml_ros.ros.session import ros_session

    with ros_session([]):
        return _sim_stats(10.0)


if __name__ == "__main__":
    sys.exit(main())
