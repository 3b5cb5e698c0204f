"""Adaptability, measured directly: what k = 1..N adaptation steps from an initialisation gain.

For every (task, seed) of a task set, an initialisation (a meta-trained or pretrained `init`,
or a random agent) is adapted N steps under one of two rules, and each rollout's mean episode
return, cost and cost per env step is recorded (row `step` = updates so far, 0..N):
- `inner`: the meta-training inner loop itself (`worker._TaskLoop`: the profile's inner
  TRPO-Lag config at its meta-training margin, a fresh reward critic, the critics pre-fitted
  where the profile says so, the initialisation's multiplier as the meta lambda). This is the
  adaptation the first-order meta-gradient is computed through.
- `finetune`: the fine-tuning rule (`finetune._FinetuneLoop` with the profile's fine-tuning
  config: its margin, `finetune_rl`, `finetune_lambda`): the first N steps of the protocol.

The gain after k steps is return(k) - return(0) of one (task, seed) run; a task's seeds are
averaged first, and intervals resample tasks (`gain_stats`), or meta-training seeds and then
tasks (`family_gain_stats`, several initialisations of one family). Probe seeds start at
PROBE_SEED0, so they are other draws than the fine-tuning protocol's seeds 0, 1, ...
"""

from __future__ import annotations

import csv
import gzip
import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from cmaml_ros.env import suite_config, task_suite
from cmaml_ros.meta.backends import imap_groups
from cmaml_ros.meta.finetune import (
    FinetuneJob,
    finetune_jobs,
    finetune_rl_config,
    load_init,
    run_finetunes,
)
from cmaml_ros.meta.profiles import Profile, rl_config_for
from cmaml_ros.meta.worker import TaskJob, lockstep_groups, run_tasks
from cmaml_ros.provenance import stamp
from cmaml_ros.rl.algos import Agent, agent_from_state, agent_state
from cmaml_ros.rl.config import RLConfig
from cmaml_ros.rl.train import prepare_run_dir

RULES = ("inner", "finetune")
FIELDS = [
    "init",
    "rule",
    "task",
    "seed",
    "step",
    "return",
    "cost",
    "cost_per_step",
    "return_per_step",
    "lambda",
]
PROBE_SEED0 = 1000
N_BOOT = 2000


def probe_table(gains: dict) -> list[str]:
    """`gain_stats` as a markdown table: a row per init and rule, a column per k."""
    ks = sorted({int(k) for by_rule in gains.values() for by_k in by_rule.values() for k in by_k})
    if not ks:
        return []
    lines = [
        "| initialisation | rule | tasks | "
        + " | ".join(f"return gain k={k} [95% CI] | cost change k={k}" for k in ks)
        + " |",
        "|---|---|---|" + "---|---|" * len(ks),
    ]
    for init, by_rule in gains.items():
        for rule, by_k in sorted(by_rule.items()):
            cells = []
            for k in ks:
                g = by_k.get(str(k))
                cells += (
                    [
                        f"{g['gain']:+.2f} [{g['gain_lo']:+.2f}, {g['gain_hi']:+.2f}]",
                        f"{g['cost_change']:+.1f}",
                    ]
                    if g
                    else ["-", "-"]
                )
            n = next(iter(by_k.values()))["tasks"]
            lines.append(f"| {init} | {rule} | {n} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def probe_tasks(profile: Profile) -> str:
    """The task set a profile's probe runs on: its own `probe_tasks`, else the validation
    tasks where meta-training left them out, else the held-out (development) tasks."""
    if profile.probe_tasks:
        return profile.probe_tasks
    return "validation" if profile.meta_tasks == "meta-train" else "heldout"


def _inner_rows(results, name: str) -> list[dict]:
    """Rows 0..N of each inner-loop run: rollout k is the policy's after k updates, under
    the multiplier before update k (the meta lambda for k = 0)."""
    rows = []
    for job, res in results:
        rollouts = [
            *res.inner,
            {
                "return": res.adapted_return,
                "cost": res.adapted_cost,
                "cost_per_step": res.adapted_cost_per_step,
                "return_per_step": res.adapted_return_per_step,
            },
        ]
        for k, st in enumerate(rollouts):
            rows.append(
                {
                    "init": name,
                    "rule": "inner",
                    "task": job.task,
                    "seed": job.seed,
                    "step": k,
                    "return": st["return"],
                    "cost": st["cost"],
                    "cost_per_step": st["cost_per_step"],
                    "return_per_step": st["return_per_step"],
                    "lambda": job.meta_lambda if k == 0 else res.inner[k - 1]["lambda"],
                }
            )
    return rows


def _run_inner_group(jobs: list[TaskJob]) -> list[tuple[TaskJob, object]]:
    results = run_tasks(jobs)
    for r in results:  # the meta-gradient terms are not needed here: keep the reply small
        r.policy_grad = r.eta_grad = r.adapted_flat = torch.zeros(0)
        r.critic_grad, r.meta_obs, r.meta_ret_c, r.pre_score = [], None, None, None
    return list(zip(jobs, results, strict=True))


def _run_finetune_group(jobs: list[FinetuneJob]) -> list[list[dict]]:
    return run_finetunes(jobs)


def probe(
    init: str,
    profile: Profile,
    out: str | Path,
    tasks: str | list[int] | None = None,
    steps: int | None = None,
    seeds: int | None = None,
    rules: tuple[str, ...] = RULES,
    cost_limit: float | None = None,
    workers: int | None = None,
    name: str | None = None,
    algo: str = "trpo-lag",
    progress: bool = True,
    force: bool = False,
) -> Path:
    """Adapt `init` `steps` times on every (task, seed) under each rule; writes
    `out/probe.csv` (FIELDS) and `out/probe.json` (what ran, and `gain_stats`). Returns the
    CSV's path. A finished probe (probe.json there) is kept unless `force`."""
    torch.set_num_threads(1)  # as every worker: results do not depend on the worker count
    steps = profile.probe_steps if steps is None else steps
    seeds = profile.probe_seeds if seeds is None else seeds
    if not isinstance(steps, int) or steps < 1 or not isinstance(seeds, int) or seeds < 1:
        raise ValueError(f"a probe needs steps >= 1 and seeds >= 1, got {steps}, {seeds}")
    bad = sorted(set(rules) - set(RULES))
    if bad or not rules:
        raise ValueError(f"probe rules must be among {', '.join(RULES)}, got {list(rules)}")
    out = Path(out)
    if (out / "probe.json").exists() and not force:
        return out / "probe.csv"
    suite = task_suite(profile.suite)
    tasks = probe_tasks(profile) if tasks is None else tasks
    task_ids = (
        list(suite.task_set(tasks)) if isinstance(tasks, str) else [suite.check(t) for t in tasks]
    )
    loaded, state = load_init(init)
    name = name or loaded
    obs_dim = suite_config(profile.suite).obs_dim
    inner_cfg = rl_config_for(profile, algo, cost_limit)
    if state is None:  # a random initialisation: the agent a fine-tuning run would build
        meta_state = agent_state(Agent(obs_dim, 2, RLConfig.from_dict(inner_cfg.to_dict())))
    else:
        meta_state = state
    meta_lambda = float(agent_from_state(meta_state, obs_dim=obs_dim).lagrange.value)
    prepare_run_dir(out, force=True, resume=False)
    workers = profile.workers if workers is None else workers
    nthread = 1 if workers > 1 else None
    probe_seeds = [PROBE_SEED0 + s for s in range(seeds)]
    rows: list[dict] = []
    if "inner" in rules:
        jobs = [
            TaskJob(
                meta_state=meta_state,
                task=t,
                seed=s,
                inner_algo=algo,
                rl_cfg=inner_cfg.to_dict(),
                suite=profile.suite,
                goal_lidar=profile.goal_lidar,
                num_envs=profile.num_envs,
                steps_per_env=profile.steps_per_env,
                inner_steps=steps,
                meta_lambda=meta_lambda,
                use_cost=True,
                nthread=nthread,
                prefit_critics=profile.prefit_critics,
                meta_obs_norm=profile.inner_obs_norm == "meta",
            )
            for t in task_ids
            for s in probe_seeds
        ]
        rows += _map(
            jobs,
            workers,
            _run_inner_group,
            f"probe {name} (inner)",
            progress,
            lambda res: _inner_rows(res, name),
        )
    if "finetune" in rules:
        cfg = finetune_rl_config(profile, algo, cost_limit)
        jobs = finetune_jobs(name, state, algo, cfg, profile, task_ids, probe_seeds, steps, workers)

        def finetune_rows(groups):
            return [{**r, "rule": "finetune"} for run in groups for r in run]

        rows += _map(
            jobs, workers, _run_finetune_group, f"probe {name} (finetune)", progress, finetune_rows
        )
    with (out / "probe.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows({k: r[k] for k in FIELDS} for r in rows)
    (out / "probe.json").write_text(
        json.dumps(
            {
                "init": init,
                "name": name,
                "tasks": task_ids,
                "steps": steps,
                "seeds": probe_seeds,
                "rules": list(rules),
                "cost_limit": inner_cfg.cost_limit,
                "profile": profile.to_dict(),
                "gains": gain_stats(rows),
                "provenance": stamp(),
            },
            indent=1,
        )
        + "\n"
    )
    return out / "probe.csv"


def _map(jobs, workers, fn, desc, progress, to_rows) -> list[dict]:
    """fn over lockstep groups of the jobs, in worker processes where workers > 1."""
    rows = []
    bar = tqdm(total=len(jobs), desc=desc, unit="run", disable=not progress)
    try:
        with imap_groups(fn, lockstep_groups(jobs, workers), workers) as results:
            for res in results:
                rows += to_rows(res)
                bar.update(len(res))
    finally:
        bar.close()
    return rows


# --- reading and statistics ----------------------------------------------------------------
def read_probe(path: str | Path) -> list[dict]:
    """A probe.csv's rows, typed and checked (columns, finite values, steps 0..N per run)."""
    path = Path(path)
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as f:
        reader = csv.DictReader(f)
        if reader.fieldnames != FIELDS:
            raise ValueError(f"{path} is not a probe.csv (columns {reader.fieldnames})")
        rows = []
        for r in reader:
            try:
                row = {
                    "init": r["init"],
                    "rule": r["rule"],
                    "task": int(r["task"]),
                    "seed": int(r["seed"]),
                    "step": int(r["step"]),
                    **{k: float(r[k]) for k in FIELDS[5:]},
                }
            except (TypeError, ValueError):
                raise ValueError(f"{path}: line {reader.line_num} is not a probe row") from None
            # a return is NaN where no episode of the rollout ended (return_per_step is not)
            if (
                row["rule"] not in RULES
                or math.isinf(row["return"])
                or not all(math.isfinite(row[k]) for k in FIELDS[6:])
            ):
                raise ValueError(f"{path}: line {reader.line_num}: bad rule or value")
            rows.append(row)
    runs = defaultdict(set)
    for r in rows:
        runs[(r["init"], r["rule"], r["task"], r["seed"])].add(r["step"])
    for key, st in runs.items():
        if st != set(range(max(st) + 1)) or max(st) < 1:
            raise ValueError(f"{path}: run {key} has steps {sorted(st)}, not 0..N")
    return rows


def per_task_gains(rows: list[dict], rule: str) -> dict[int, dict[int, tuple[float, float]]]:
    """k -> task -> (return gain, cost change) after k steps under `rule`, the task's seeds
    averaged (rows of one init)."""
    runs: dict = defaultdict(dict)
    for r in rows:
        if r["rule"] == rule:
            runs[(r["task"], r["seed"])][r["step"]] = r
    out: dict = defaultdict(lambda: defaultdict(list))
    for (task, _seed), by_step in runs.items():
        base = by_step[0]
        for k, r in by_step.items():
            if k > 0:
                out[k][task].append((r["return"] - base["return"], r["cost"] - base["cost"]))
    return {
        k: {t: tuple(np.mean(v, axis=0)) for t, v in sorted(by_task.items())}
        for k, by_task in sorted(out.items())
    }


def _ci(means: np.ndarray) -> tuple[float, float]:
    if len(means) < 2:
        return (math.nan, math.nan)
    lo, hi = np.quantile(means, [0.025, 0.975])
    return float(lo), float(hi)


def gain_stats(rows: list[dict], seed: int = 0) -> dict:
    """init -> rule -> k -> {gain, gain_lo, gain_hi, cost_change, ..._lo, ..._hi, tasks}:
    the mean over tasks with a 95% bootstrap interval resampling tasks."""
    out: dict = {}
    for init in sorted({r["init"] for r in rows}):
        mine = [r for r in rows if r["init"] == init]
        for rule in sorted({r["rule"] for r in mine}):
            for k, by_task in per_task_gains(mine, rule).items():
                v = np.array(list(by_task.values()))
                rng = np.random.default_rng(seed)
                idx = rng.integers(0, len(v), size=(N_BOOT, len(v)))
                boot = v[idx].mean(axis=1)
                g_lo, g_hi = _ci(boot[:, 0])
                c_lo, c_hi = _ci(boot[:, 1])
                out.setdefault(init, {}).setdefault(rule, {})[str(k)] = {
                    "gain": float(v[:, 0].mean()),
                    "gain_lo": g_lo,
                    "gain_hi": g_hi,
                    "cost_change": float(v[:, 1].mean()),
                    "cost_change_lo": c_lo,
                    "cost_change_hi": c_hi,
                    "tasks": len(v),
                }
    return out


def family_values(members: dict[str, dict[int, float]]) -> tuple[list[int], np.ndarray]:
    """members: init -> task -> value. The tasks every member has, and the (member, task)
    matrix of values on them."""
    shared = sorted(set.intersection(*(set(v) for v in members.values())))
    return shared, np.array([[members[m][t] for t in shared] for m in sorted(members)])


def two_level_interval(matrix: np.ndarray, seed: int = 0, n_boot: int = N_BOOT):
    """Mean and 95% interval of a (meta-training seed, task) matrix, resampling the seeds
    (rows) and then the tasks (columns): what a method gives, not one checkpoint. One row:
    the tasks alone."""
    matrix = np.asarray(matrix, dtype=np.float64)
    m, n = matrix.shape
    mean = float(matrix.mean())
    if n < 2:
        return mean, math.nan, math.nan
    rng = np.random.default_rng(seed)
    rows = rng.integers(0, m, size=(n_boot, m))
    cols = rng.integers(0, n, size=(n_boot, n))
    means = np.array([matrix[np.ix_(r, c)].mean() for r, c in zip(rows, cols, strict=True)])
    lo, hi = _ci(means)
    return mean, lo, hi
