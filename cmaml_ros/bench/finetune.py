"""`cmaml-ros bench finetune`: the fine-tuning protocol's runs one by one and in lockstep.

The same (init, task, seed) runs of a profile (default: protocol, 5 envs x 1000 steps per
rollout, the shipped model on validation tasks) are timed two ways in one process, on one
torch and one physics thread, interleaved round by round so that a change in the machine's
load hits both alike: each run on an env of its own (`finetune.run_finetune`, the path before
lockstep) and the runs in lockstep groups on one env (`finetune.run_finetunes`, what
`cmaml-ros finetune` and the studies run). The rows of both are compared cell for cell
(`identical_rows`); `lockstep_speedup` = one-by-one time / lockstep time.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time
from pathlib import Path

from cmaml_ros.env import task_suite
from cmaml_ros.meta.finetune import (
    FinetuneJob,
    finetune_rl_config,
    load_init,
    run_finetune,
    run_finetunes,
)
from cmaml_ros.meta.profiles import Profile, load_profile
from cmaml_ros.meta.worker import lockstep_groups

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "cmaml-trpo-lag-protocol"


def bench_finetune(
    profile: str | Profile = "protocol",
    tasks: int = 8,
    steps: int = 3,
    rounds: int = 2,
    init: str | None = None,
    smoke: bool = False,
) -> dict:
    """tasks: how many validation tasks (one seed each); steps: K updates per run."""
    if tasks < 1 or steps < 0 or rounds < 1:
        raise ValueError(
            f"need tasks >= 1, steps >= 0, rounds >= 1; got {tasks}, {steps}, {rounds}"
        )
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    if smoke:
        prof = dataclasses.replace(prof, num_envs=2, steps_per_env=100)
    name, state = load_init(init or str(SHIPPED))
    cfg = finetune_rl_config(prof, "trpo-lag")
    task_ids = list(task_suite(prof.suite).task_set("validation"))[:tasks]
    jobs = [
        FinetuneJob(
            name,
            state,
            "trpo-lag",
            cfg.to_dict(),
            prof.suite,
            prof.goal_lidar,
            t,
            0,
            steps,
            prof.num_envs,
            prof.steps_per_env,
            1,
        )
        for t in task_ids
    ]
    groups = lockstep_groups(jobs)
    warm = dataclasses.replace(jobs[0], steps=0)  # untimed: the model compiled, torch warm
    run_finetune(warm)
    run_finetunes([warm, warm])
    load_before = os.getloadavg()
    times: dict[str, list[float]] = {"one_by_one": [], "lockstep": []}
    parts: dict[str, dict[str, float]] = {"one_by_one": {}, "lockstep": {}}
    rows: dict[str, list] = {}
    for r in range(rounds):
        for how in ("one_by_one", "lockstep") if r % 2 == 0 else ("lockstep", "one_by_one"):
            t0 = time.perf_counter()
            run_parts: dict[str, float] = {}
            if how == "one_by_one":
                out = [run_finetune(j, run_parts) for j in jobs]
            else:
                out = [rs for g in groups for rs in run_finetunes(g, run_parts)]
            dt = time.perf_counter() - t0
            times[how].append(dt)
            run_parts["other_s"] = dt - sum(run_parts.values())  # setup, rows, Python between
            for part, seconds in run_parts.items():
                parts[how][part] = parts[how].get(part, 0.0) + seconds
            rows.setdefault(how, out)
    load_after = os.getloadavg()
    runs = len(jobs)
    mean = {k: statistics.fmean(v) for k, v in times.items()}
    return {
        "profile": prof.name,
        "init": name,
        "tasks": task_ids,
        "runs": runs,
        "steps": steps,
        "num_envs": prof.num_envs,
        "steps_per_env": prof.steps_per_env,
        "lockstep_groups": [len(g) for g in groups],
        "rounds": rounds,
        "cpu_count": os.cpu_count(),
        "loadavg_before": [round(x, 2) for x in load_before],
        "loadavg_after": [round(x, 2) for x in load_after],
        "times_s": times,
        "run_s_one_by_one": mean["one_by_one"] / runs,
        "run_s_lockstep": mean["lockstep"] / runs,
        "lockstep_speedup": mean["one_by_one"] / mean["lockstep"],
        "identical_rows": repr(rows["one_by_one"]) == repr(rows["lockstep"]),
        # seconds per run by part (the parts add up to the run: "other" is the rest)
        "breakdown_s_per_run": {
            how: {k: round(v / rounds / runs, 4) for k, v in p.items()} for how, p in parts.items()
        },
    }


def format_finetune_table(r: dict) -> str:
    return "\n".join(
        [
            f"profile {r['profile']}, init {r['init']}: {r['runs']} runs x {r['steps'] + 1} "
            f"rollouts of {r['num_envs']} envs x {r['steps_per_env']} steps, {r['rounds']} rounds "
            f"(load {r['loadavg_before'][0]:.2f} -> {r['loadavg_after'][0]:.2f})",
            f"one run, each on its own env:   {r['run_s_one_by_one']:.2f} s",
            f"one run, in lockstep groups {r['lockstep_groups']}: {r['run_s_lockstep']:.2f} s",
            f"lockstep speed-up: {r['lockstep_speedup']:.2f}; identical rows: {r['identical_rows']}",
            *(
                f"a run by part, {how.replace('_', ' ')} (s): "
                + ", ".join(
                    f"{k.removesuffix('_s')} {v:.2f}"
                    for k, v in sorted(p.items(), key=lambda kv: -kv[1])
                )
                for how, p in r["breakdown_s_per_run"].items()
            ),
        ]
    )
