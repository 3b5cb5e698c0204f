"""How long a fine-tuning learner takes to exit on SIGINT just after an update (docs/nodes.md).

    python benchmarks/learner_exit.py --runs 4 [--json FILE]

One realtime sim (env2, 50 Hz), then `--runs` learners one after another, each with its
update in a process of its own (a realtime sim: act_during_update auto). Each gets SIGINT
as soon as it printed its first update's row; the seconds from the signal to its exit and
its exit code are printed. Isolated: its own ROS_DOMAIN_ID, LOCALHOST discovery.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from cmaml_ros.ros.procs import ros_env_vars, stop
from cmaml_ros.ros.session import READY_LINE

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--runs", type=int, default=4)
ap.add_argument("--json", default="")
ap.add_argument("--domain", type=int, default=77)
args = ap.parse_args()
n = args.runs
env = ros_env_vars(args.domain)  # its own domain, discovery on localhost
py = sys.executable
work = Path(tempfile.mkdtemp(prefix="exitprobe_"))


def start(name, *argv):
    log = (work / f"{name}.log").open("w")
    return subprocess.Popen([py, "-m", *argv], env=env, stdout=log, stderr=subprocess.STDOUT)


def wait_for(path, text, timeout=300):
    end = time.monotonic() + timeout
    while True:
        t = path.read_text(errors="replace") if path.exists() else ""
        if text in t:
            return
        if time.monotonic() > end:
            raise SystemExit(f"timeout waiting {text} in {path}: {t[-1500:]}")
        time.sleep(0.05)  # polling a log file for an event, not a fixed wait


sim = start(
    "sim",
    "cmaml_ros.sim_node",
    "--ros-args",
    "-p",
    "suite:=env2",
    "-p",
    "mode:=realtime",
    "-p",
    "rate_hz:=50.0",
)
wait_for(work / "sim.log", READY_LINE)
times, codes = [], []
p = sim
try:
    for k in range(n):
        name = f"learner{k}"
        p = start(
            name,
            "cmaml_ros.learner_node",
            "--ros-args",
            "-p",
            "mode:=finetune",
            "-p",
            "updates:=0",
            "-p",
            "steps_per_update:=500",
            "-p",
            f"out:={work / name}",
            "-p",
            "timeout_s:=10.0",
        )
        wait_for(work / f"{name}.log", "\n     1 ")  # first update's row
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        code = p.wait(timeout=120)
        dt = time.monotonic() - t0
        times.append(round(dt, 2))
        codes.append(code)
        print(f"run {k}: exit {code} after {dt:.2f} s", flush=True)
finally:
    stop(p)  # (a learner still running after an error; the sim last)
    stop(sim)
out = {"runs": n, "exit_s": times, "exit_codes": codes}
print(json.dumps(out))
if args.json:
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
