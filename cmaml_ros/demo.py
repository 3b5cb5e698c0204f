"""`make demo`: the stack as users meet it, as separate processes talking over ROS 2.

1. Meta-trains a small C-MAML policy (smoke profile) if `OUT/meta` has none.
2. Starts sim_node (a held-out env2 task, lockstep), safety_monitor (d = 5, e-stop on
   ERROR, cleared at each new episode), a recorder (MCAP bag of every topic) and
   learner_node in finetune mode from the meta-policy.
3. Prints the learner's table per update, then ends every process with SIGINT and reports
   exit codes and where the outputs are. Everything runs in its own ROS domain on localhost.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

from cmaml_ros.env import task_suite
from cmaml_ros.ros.procs import ros_env_vars as _env
from cmaml_ros.ros.procs import stop as _stop


def _start(module: str, params: dict, env: dict, log: Path) -> subprocess.Popen:
    args = [sys.executable, "-m", module, "--ros-args"]
    for k, v in params.items():
        args += ["-p", f"{k}:={v}"]
    return subprocess.Popen(
        args, env=env, stdout=log.open("w"), stderr=subprocess.STDOUT, text=True
    )


def run(
    out: Path,
    updates: int = 3,
    steps_per_update: int = 2000,
    force: bool = False,
    timeout_s: float = 240.0,
) -> int:
    out = Path(out)
    meta = out / "meta"
    for d in ("learner", "bag", "logs"):
        if (out / d).exists():
            if not force:
                raise FileExistsError(
                    f"{out / d} exists; pass --force to overwrite the demo outputs"
                )
            shutil.rmtree(out / d)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    print(
        "cmaml-ros demo: sim_node + learner_node (finetune) + safety_monitor + recorder over ROS 2\n"
    )
    if not (meta / "init.json").exists():
        print(
            "  no meta-policy yet: meta-training a small C-MAML-TRPO-Lag policy (smoke profile) ...",
            flush=True,
        )
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "cmaml_ros.cli",
                "meta-train",
                "--algo",
                "cmaml-trpo-lag",
                "--profile",
                "smoke",
                "--out",
                str(meta),
                "--force",
            ],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            print(r.stderr[-2000:], file=sys.stderr)
            return r.returncode
        print(f"  meta-policy: {meta / 'init.json'} ({time.perf_counter() - t0:.0f} s)")
    task = task_suite("env2").heldout[0]
    domain = 30 + os.getpid() % 150
    env = _env(domain)
    logs = out / "logs"
    procs = {
        "sim_node": _start(
            "cmaml_ros.sim_node",
            {"suite": "env2", "task": task, "mode": "lockstep"},
            env,
            logs / "sim_node.log",
        ),
        "safety_monitor": _start(
            "cmaml_ros.safety_monitor",
            {"cost_limit": 5.0, "estop_policy": "error"},
            env,
            logs / "safety_monitor.log",
        ),
        "recorder": _start(
            "cmaml_ros.bags.recorder",
            {"out": str(out / "bag"), "discover_s": 0.5},
            env,
            logs / "recorder.log",
        ),
    }
    time.sleep(2.0)  # let the recorder discover the sim's topics before the learner starts
    print(
        f"  ROS_DOMAIN_ID={domain}, held-out env2 task {task}; fine-tuning for {updates} updates of {steps_per_update} steps\n"
    )
    learner = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cmaml_ros.learner_node",
            "--ros-args",
            "-p",
            "mode:=finetune",
            "-p",
            f"init:={meta}",
            "-p",
            f"updates:={updates}",
            "-p",
            f"steps_per_update:={steps_per_update}",
            "-p",
            f"out:={out / 'learner'}",
            "-p",
            "suite:=env2",
            "-p",
            "timeout_s:=10.0",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=(logs / "learner_node.log").open("w"),
        text=True,
    )
    procs["learner_node"] = learner
    rc = 1

    def watchdog():  # a node that dies early ends the demo instead of leaving it waiting
        while learner.poll() is None:
            dead = [n for n, p in procs.items() if n != "learner_node" and p.poll() is not None]
            if dead:
                print(
                    f"  demo: {', '.join(dead)} exited early (see {logs}); stopping",
                    file=sys.stderr,
                )
                _stop(learner)
                return
            time.sleep(0.5)

    threading.Thread(target=watchdog, daemon=True).start()
    try:
        deadline = time.monotonic() + timeout_s
        for line in learner.stdout:
            print("  " + line.rstrip(), flush=True)
            if time.monotonic() > deadline:
                print("  demo: the learner took too long; stopping", file=sys.stderr)
                break
        try:
            rc = learner.wait(timeout=max(1.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            rc = _stop(learner)
    finally:
        codes = {name: _stop(p) for name, p in procs.items()}
    print("\n  exit codes: " + ", ".join(f"{n} {c}" for n, c in codes.items()))
    print(f"  outputs: {out / 'learner'}/updates.csv, checkpoint.json + .safetensors")
    print(f"           {out / 'bag'} (MCAP, rosbag2 layout), logs in {logs}")
    print(f"  done in {time.perf_counter() - t0:.0f} s")
    return 0 if rc == 0 and all(c == 0 for c in codes.values()) else 1
