"""The offline safe-RL round trip, end to end (docs/bags.md):

    python scripts/offline_roundtrip.py --out runs/offline-roundtrip [--tasks 4] [--json FILE]

1. bags of the stack itself on the first N meta-train tasks, driven by the random and the
   shipped initialisations (scripts/record_risk_bags.py: the launch file, the gate at d - 1);
2. `bag export --format dsrl` of all of them;
3. `offline-train --algo bc-safe` and `--algo bc-all` on the export;
4. `eval` of the shipped model and both clones on the recorded tasks (the mean action, as
   the deploy node acts; no gate; one episode a task: a deterministic policy from the layout's
   fixed start repeats it exactly).

It prints one JSON summary (and writes it to --json): the data's episodes by behaviour as
recorded, each clone's report, and each policy's return and cost per task. A step already
done in --out is kept (the script goes on from where it stopped)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CLI = [sys.executable, "-m", "cmaml_ros.cli"]


def run(argv: list, what: str) -> str:
    r = subprocess.run([str(a) for a in argv], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        sys.exit(f"offline_roundtrip: {what} failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return r.stdout


def episode_stats(dataset: Path) -> dict:
    """An export's episodes: count, steps, mean return and cost, and how many the gate ended."""
    import h5py

    from cmaml_ros.rl.bc import split_episodes

    with h5py.File(dataset) as h:
        eps = split_episodes(h["terminals"][:], h["timeouts"][:])
        rew, cost, gated = h["rewards"][:], h["costs"][:], h["gated"][:]
    return {
        "episodes": len(eps),
        "steps": int(sum(s.stop - s.start for s in eps)),
        "return_mean": round(float(np.mean([rew[s].sum() for s in eps])), 3),
        "cost_mean": round(float(np.mean([cost[s].sum() for s in eps])), 3),
        "gated": int(sum(bool(gated[s.start]) for s in eps)),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True)
    ap.add_argument("--tasks", type=int, default=4, help="the first N meta-train tasks")
    ap.add_argument("--json", help="also write the summary here")
    args = ap.parse_args(argv)
    out = Path(args.out).resolve()
    bags_dir = out / "bags"
    run([sys.executable, ROOT / "scripts/record_risk_bags.py", "--out", bags_dir, "--tasks",
         args.tasks, "--inits", "random,shipped", "--updates", 1, "--steps-per-update", 3000],
        "recording")  # fmt: skip
    bags = sorted(bags_dir.glob("*/bag"))
    by = {b: [x for x in bags if x.parent.name.startswith(b + "-")] for b in ("random", "shipped")}
    for name, these in (("dsrl", bags), *((f"dsrl-{b}", x) for b, x in by.items())):
        if not (out / name / "dataset.hdf5").exists():
            run([*CLI, "bag", "export", "--format", "dsrl", *these, "--out", out / name], name)
    dsrl = out / "dsrl"
    for algo in ("bc-safe", "bc-all"):
        if not (out / algo / "init.json").exists():
            run([*CLI, "offline-train", dsrl / "dataset.hdf5", "--algo", algo, "--out",
                 out / algo], algo)  # fmt: skip
    from cmaml_ros.env import task_suite
    from cmaml_ros.models import SHIPPED

    tasks = ",".join(str(t) for t in list(task_suite("env2").meta_train)[: args.tasks])
    policies = {"shipped": SHIPPED, "bc-safe": out / "bc-safe", "bc-all": out / "bc-all"}
    evals = {}
    for name, path in policies.items():
        text = run([*CLI, "eval", "--policy", path, "--suite", "env2", "--tasks", tasks,
                    "--episodes", 1, "--seed", 0, "--json"], f"eval {name}")  # fmt: skip
        rows = json.loads(text)["rows"]
        evals[name] = {
            "return_mean": round(float(np.mean([r["return"] for r in rows])), 3),
            "cost_mean": round(float(np.mean([r["cost"] for r in rows])), 3),
            "tasks_above_d": sum(r["cost"] > 5.0 for r in rows),
            "per_task": [
                {"task": r["task"], "return": round(r["return"], 3), "cost": r["cost"]}
                for r in rows
            ],
        }
    reports = {}
    for algo in ("bc-safe", "bc-all"):
        r = json.loads((out / algo / "report.json").read_text())
        reports[algo] = {k: v for k, v in r.items() if k not in ("history", "config")}
    summary = {
        "command": f"python scripts/offline_roundtrip.py --out DIR --tasks {args.tasks}",
        "tasks": tasks,
        "data": episode_stats(dsrl / "dataset.hdf5"),
        "data_by_behaviour": {b: episode_stats(out / f"dsrl-{b}" / "dataset.hdf5") for b in by},
        "clones": reports,
        "eval_mean_action_no_gate": evals,
    }
    text = json.dumps(summary, indent=1)
    print(text)
    if args.json:
        Path(args.json).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
