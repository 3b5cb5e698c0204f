"""Bags for the risk critic: the stack itself, driven by several policies, on meta-train tasks.

The safety filter's critic (`train-critic --target risk`) must learn from the states and
actions a robot meets, never from the tasks it is judged on. This runs the demo launch file
(sim with the command gate at d - 1, safety monitor, recorder, learner fine-tuning) once per
(initialisation, task), on the first N meta-train tasks of env2 (`task_suite("env2").
meta_train`: no validation or test layout), recording only what the critic reads (`/step`,
`/cmd_vel`, `/episode`), each run in its own directory `OUT/<init>-<task>/`. The inits are
`random`, `shipped` (the C-MAML model in cmaml_ros/models/), run directories, or `wander`:
the scripted explorer (`deploy_node policy:=wander`, launch/record.launch.yaml, seeded by
the task), which drives ahead and turns at random for as many steps as a learner's run
takes. Learned policies meet few hazards on most layouts (72 bags on 24 layouts held cost
events on 8 of them, docs/safety.md); the explorer meets them on every layout, so a critic
learns what a hazard is wherever it lies. Then:

    cmaml-ros train-critic --bags OUT/*/bag --target risk --horizon 20 --suite env2 --out F

    python scripts/record_risk_bags.py --out runs/risk-bags [--tasks 4] [--inits random,shipped]
        [--updates 2] [--steps-per-update 3000] [--filters none,lidar] [--no-gate]
        [--filter-by-task]

`--filters none,lidar` records each (initialisation, task) once per filter: under the lidar
rule (the launch file's `filter:=lidar`) the bags hold the states near hazards with the
rule's avoiding commands (the recorder keeps `/cmd_vel`, the executed command) and what they
led to, which a critic must rank against the policy's own. `--no-gate` turns the sim's
command gate off and lifts the cost limit (the monitor's e-stop and the learner's d) to
1000, so episodes go on after their first costs instead of ending at d - 1: more events,
and the states after them. The recording settings are written to `OUT/recording.json`.

Each launch runs in ROS_DOMAIN_ID when it is set, else in a domain no running graph here uses.
A run that fails stops the script (its launch output says why); one already recorded is kept
(the script goes on from where it stopped).
"""

from __future__ import annotations

import argparse
import json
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


def _shown(path: str) -> str:
    """A path as the settings file holds it: relative to the repo where it is inside it."""
    if path in ("random", "wander"):
        return path
    try:
        return str(Path(path).resolve().relative_to(ROOT))
    except ValueError:
        return path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="a directory for the runs (made if missing)")
    ap.add_argument("--tasks", type=int, default=4, help="the first N meta-train tasks")
    ap.add_argument("--inits", default="random,shipped", help="comma-separated inits")
    ap.add_argument("--updates", type=int, default=2)
    ap.add_argument("--steps-per-update", type=int, default=3000)
    ap.add_argument("--filters", default="none", help="comma-separated: none, lidar")
    ap.add_argument("--no-gate", action="store_true", help="gate off, cost limit 1000")
    ap.add_argument(
        "--filter-by-task",
        action="store_true",
        help="each layout gets one of --filters, in turn (half the runs for two filters: more "
        "layouts for the same time)",
    )
    args = ap.parse_args(argv)
    filters = [f.strip() for f in args.filters.split(",") if f.strip()]
    if not filters or set(filters) - {"none", "lidar"}:
        ap.error("--filters takes none and lidar (a critic is what these bags train)")
    tasks = list(task_suite("env2").meta_train)
    if not 1 <= args.tasks <= len(tasks):
        ap.error(f"--tasks must be in 1..{len(tasks)}")
    if args.updates < 1:  # the learner's updates:=0 fine-tunes until stopped: a run never ends
        ap.error("--updates must be >= 1 (0 would fine-tune until stopped)")
    inits = [i.strip() for i in args.inits.split(",") if i.strip()]
    scripted = ("random", "wander")
    paths = {i: i if i in scripted else str(SHIPPED) if i == "shipped" else i for i in inits}
    for name, path in paths.items():
        if path not in scripted and not Path(path).exists():
            ap.error(f"init {name!r}: {path} does not exist")
    domain, why = pick_domain()
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain)}
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.filter_by_task:
        runs = [(n, filters[j % len(filters)], t) for n in inits
                for j, t in enumerate(tasks[: args.tasks])]  # fmt: skip
    else:
        runs = [(n, f, t) for n in inits for f in filters for t in tasks[: args.tasks]]
    # the settings name the inits as the repo does (no path of this machine: a clone has none)
    said = {"tasks": tasks[: args.tasks], "inits": {n: _shown(p) for n, p in paths.items()}}
    said |= {"filters": filters, "filter_by_task": args.filter_by_task}
    said |= {"gate": not args.no_gate, "updates": args.updates, "steps": args.steps_per_update}
    said = json.loads(json.dumps(said))  # as the file holds it (tuples as lists)
    record = out / "recording.json"
    if record.is_file() and json.loads(record.read_text()) != said:
        ap.error(f"{out} was recorded with other settings ({record}): give another --out")
    record.write_text(json.dumps(said, indent=1) + "\n")
    extra = ["cost_budget:=-1.0", "cost_limit:=1000.0"] if args.no_gate else []
    print(f"{len(runs)} runs into {out} (ROS_DOMAIN_ID={domain}: {why})", flush=True)
    t0 = time.monotonic()
    for k, (name, filt, task) in enumerate(runs, 1):
        label = Path(name).name if name not in ("random", "shipped", "wander") else name
        run = out / (f"{label}-{task}" if filt == "none" else f"{label}-{filt}-{task}")
        if (run / "bag" / "metadata.yaml").is_file():
            print(f"[{k}/{len(runs)}] {run.name}: recorded already, kept", flush=True)
            continue
        if name == "wander":  # the deploy node's explorer, for a learner's run of steps (the
            # few past them start an episode the bag drops: the last whole one is kept)
            cmd = [
                sys.executable, "-m", "cmaml_ros.cli", "launch",
                str(ROOT / "launch/record.launch.yaml"), f"task:={task}", "policy:=wander",
                f"seed:={task}", f"steps:={args.updates * args.steps_per_update + 5}",
                f"out:={run}", f"record_topics:={TOPICS}", f"filter:={filt}", *extra,
            ]  # fmt: skip
        else:
            cmd = [
                sys.executable, "-m", "cmaml_ros.cli", "launch",
                str(ROOT / "launch/demo.launch.yaml"), f"task:={task}", f"init:={paths[name]}",
                f"updates:={args.updates}", f"steps_per_update:={args.steps_per_update}",
                f"out:={run}", f"record_topics:={TOPICS}", f"filter:={filt}", *extra,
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
