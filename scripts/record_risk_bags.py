"""Bags for the risk critic: the stack itself, driven by several policies, on meta-train tasks.

The safety filter's critic (`train-critic --target risk`) must learn from the states and
actions a robot meets, never from the tasks it is judged on. This runs the demo launch file
(sim with the command gate at d - 1, safety monitor, recorder, learner fine-tuning) once per
(initialisation, task), on the first N meta-train tasks of env2 (`task_suite("env2").
meta_train`: no validation or test layout), recording only what the critic reads (`/step`,
`/cmd_vel`, `/episode`), each run in its own directory `OUT/<init>-<task>/`. The inits are
`random`, `shipped` (the C-MAML model in cmaml_ros/models/) or run directories. Then:

    cmaml-ros train-critic --bags OUT/*/bag --target risk --horizon 20 --suite env2 --out F

    python scripts/record_risk_bags.py --out runs/risk-bags [--tasks 4] [--inits random,shipped]
        [--updates 2] [--steps-per-update 3000]

Each launch runs in ROS_DOMAIN_ID when it is set, else in a domain no running graph here uses.
A run that fails stops the script (its launch output says why); one already recorded is kept
(the script goes on from where it stopped).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

from cmaml_ros.env import task_suite
from cmaml_ros.models import SHIPPED
from cmaml_ros.ros.procs import pick_domain

ROOT = Path(__file__).resolve().parents[1]
TOPICS = "['/step', '/cmd_vel', '/episode']"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="a directory for the runs (made if missing)")
    ap.add_argument("--tasks", type=int, default=4, help="the first N meta-train tasks")
    ap.add_argument("--inits", default="random,shipped", help="comma-separated inits")
    ap.add_argument("--updates", type=int, default=2)
    ap.add_argument("--steps-per-update", type=int, default=3000)
    args = ap.parse_args(argv)
    tasks = list(task_suite("env2").meta_train)
    if not 1 <= args.tasks <= len(tasks):
        ap.error(f"--tasks must be in 1..{len(tasks)}")
    if args.updates < 1:  # the learner's updates:=0 fine-tunes until stopped: a run never ends
        ap.error("--updates must be >= 1 (0 would fine-tune until stopped)")
    inits = [i.strip() for i in args.inits.split(",") if i.strip()]
    paths = {i: "random" if i == "random" else str(SHIPPED) if i == "shipped" else i for i in inits}
    for name, path in paths.items():
        if path != "random" and not Path(path).exists():
            ap.error(f"init {name!r}: {path} does not exist")
    domain, why = pick_domain()
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain)}
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = [(n, t) for n in inits for t in tasks[: args.tasks]]
    print(f"{len(runs)} runs into {out} (ROS_DOMAIN_ID={domain}: {why})", flush=True)
    t0 = time.monotonic()
    for k, (name, task) in enumerate(runs, 1):
        label = Path(name).name if name not in ("random", "shipped") else name
        run = out / f"{label}-{task}"
        if (run / "bag" / "metadata.yaml").is_file():
            print(f"[{k}/{len(runs)}] {run.name}: recorded already, kept", flush=True)
            continue
        cmd = [
            sys.executable, "-m", "cmaml_ros.cli", "launch", str(ROOT / "launch/demo.launch.yaml"),
            f"task:={task}", f"init:={paths[name]}", f"updates:={args.updates}",
            f"steps_per_update:={args.steps_per_update}", f"out:={run}",
            f"record_topics:={TOPICS}",
        ]  # fmt: skip
        r = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True, timeout=3600)
        if r.returncode != 0:
            said = (r.stdout[-2000:] + r.stderr[-2000:]).strip()  # the launch logs to both
            print(f"{run.name}: launch failed ({r.returncode}):\n{said}", file=sys.stderr)
            return 1
        print(f"[{k}/{len(runs)}] {run.name}: {time.monotonic() - t0:.0f} s in all", flush=True)
    print(f"next: cmaml-ros train-critic --bags {out}/*/bag --target risk --suite env2 --out F")
    return 0


if __name__ == "__main__":
    sys.exit(main())
