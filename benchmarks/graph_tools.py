"""`cmaml-ros node list` against a five-node stack, N times: complete every time? How long?

Starts, in a ROS domain of its own on localhost: two sims (/sim, /r2/sim), the safety
monitor, the recorder and a deploy node; waits for each one's readiness line; then times N
calls of `cmaml-ros node list` (a fresh process each, as a user types it) and checks that
each lists all five: first N asking the graph daemon (the first call starts it, in a runtime
directory of this run's own; it is stopped at the end), then N with `--no-daemon` (each
discovers by itself). Prints one JSON object: per mode, the times, median, complete count.

    python benchmarks/graph_tools.py [--runs 10] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cmaml_ros.ros.procs import ros_env_vars, stop
from cmaml_ros.ros.session import READY_LINE

EXPECTED = {"/sim", "/r2/sim", "/safety_monitor", "/recorder", "/deploy"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--out")
    args = ap.parse_args()
    env = ros_env_vars(200 + os.getpid() % 30)
    tmp = Path(tempfile.mkdtemp(prefix="graph_tools_"))
    nodes = [
        ["cmaml_ros.sim_node", "--ros-args", "-p", "suite:=env2"],
        ["cmaml_ros.sim_node", "--ros-args", "-r", "__ns:=/r2", "-p", "suite:=env2"],
        ["cmaml_ros.safety_monitor"],
        ["cmaml_ros.bags.recorder", "--ros-args", "-p", f"out:={tmp / 'bag'}"],
        ["cmaml_ros.deploy_node"],
    ]
    procs, logs = [], []
    try:
        for i, n in enumerate(nodes):
            log = tmp / f"node{i}.log"
            logs.append(log)
            procs.append(
                subprocess.Popen(
                    [sys.executable, "-m", *n],
                    env=env,
                    stdout=log.open("w"),
                    stderr=subprocess.STDOUT,
                )
            )
        end = time.monotonic() + 120
        while not all(READY_LINE in log.read_text() for log in logs):
            if time.monotonic() > end or any(p.poll() is not None for p in procs):
                raise SystemExit(f"a node did not start (logs in {tmp})")
            time.sleep(0.1)
        env.pop("CMAML_ROS_NO_DAEMON", None)
        env["XDG_RUNTIME_DIR"] = str(tmp)  # this run's daemon, apart from any other
        result = {"benchmark": "graph_tools", "nodes": sorted(EXPECTED), "runs": args.runs}
        for mode, extra in (("daemon", []), ("no_daemon", ["--no-daemon"])):
            result[mode] = _calls(args.runs, env, extra)
    finally:
        subprocess.run(
            [sys.executable, "-m", "cmaml_ros.cli", "daemon", "stop"], env=env, timeout=60
        )
        for p in procs:
            stop(p)
    print(json.dumps(result))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0 if result["daemon"]["complete"] == args.runs else 1


def _calls(runs: int, env: dict, extra: list[str]) -> dict:
    times, complete = [], 0
    for _ in range(runs):
        t0 = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-m", "cmaml_ros.cli", "node", "list", *extra],
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        times.append(round(time.perf_counter() - t0, 3))
        listed = set(r.stdout.split())
        if os.environ.get("GRAPH_DEBUG"):
            print(sorted(listed), r.stderr[-300:], file=sys.stderr)
        complete += EXPECTED <= listed and not any(n.split("/")[-1].startswith("_") for n in listed)
    return {
        "complete": complete,
        "seconds": times,
        "median_s": statistics.median(times),
        "median_after_first_s": statistics.median(times[1:]) if runs > 1 else None,
    }


if __name__ == "__main__":
    sys.exit(main())
