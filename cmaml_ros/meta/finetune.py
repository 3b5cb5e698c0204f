"""The fine-tuning protocol: K adaptation steps from an initialisation on held-out tasks.

For every (task, seed): start from the initialisation (a meta-trained or pretrained agent's
`init` checkpoint, or a random agent) with a fresh reward critic, then repeat K times:
collect a rollout of the current policy, record its mean episode return and cost (row
`step` = number of updates so far), update with the inner optimiser. A last rollout records
step K. Jobs run in parallel workers (local processes or Ray tasks: `meta/backends.py`); each
depends only on its (init, task, seed).
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from cmaml_ros.env import suite_config, task_suite
from cmaml_ros.meta.backends import imap_groups
from cmaml_ros.meta.profiles import Profile, rl_layers
from cmaml_ros.meta.worker import LOCKSTEP_SHARED, lockstep_groups, run_alone, run_lockstep
from cmaml_ros.provenance import stamp
from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.algos import (
    Agent,
    agent_from_state,
    make_lagrange,
    make_optimizer,
    prefit_critics,
)
from cmaml_ros.rl.config import RLConfig, build_config
from cmaml_ros.rl.nets import CriticPair
from cmaml_ros.rl.offline import apply_critic_init, load_critic
from cmaml_ros.rl.train import prepare_run_dir

FIELDS = [
    "init", "task", "seed", "step", "return", "cost", "lambda", "episode_costs", "cost_per_step",
    "return_per_step", "interventions",
]  # fmt: skip
# Earlier files, still read and resumed: before a safety filter's interventions were
# logged, before the rollout's return per env step was, before its cost per env step (its
# every step, a gated or unfinished episode's too) was, and before its episode costs were.
FIELDS_V4 = FIELDS[:-1]
FIELDS_V3 = FIELDS[:-2]
FIELDS_V2 = FIELDS[:-3]
FIELDS_V1 = FIELDS[:-4]


def format_episode_costs(costs) -> str:
    """A rollout's episode costs as one CSV cell: ';'-separated, shortest exact form; "-"
    when no episode ended in the rollout (an empty cell: not logged)."""
    return ";".join(repr(float(c)) for c in costs) or "-"


def parse_episode_costs(cell: str | None) -> np.ndarray | None:
    """The inverse of `format_episode_costs`; None for a row written without the column."""
    if not cell:
        return None
    if cell == "-":
        return np.zeros(0)
    try:
        costs = np.array([float(x) for x in cell.split(";")], dtype=np.float64)
    except ValueError:
        raise ValueError(f"episode_costs cell {cell[:40]!r} is not ';'-separated numbers") from None
    if not np.isfinite(costs).all() or (costs < 0).any():
        raise ValueError(f"episode_costs cell {cell[:40]!r} holds a negative or non-finite cost")
    return costs


def parse_cost_per_step(cell: str | None) -> float:
    """A `cost_per_step` cell: a finite cost >= 0; NaN for a row written without the column."""
    if not cell:
        return float("nan")
    try:
        v = float(cell)
    except ValueError:
        raise ValueError(f"cost_per_step cell {cell[:40]!r} is not a number") from None
    if not math.isfinite(v) or v < 0:
        raise ValueError(f"cost_per_step cell {cell[:40]!r} is negative or not finite")
    return v


@dataclass
class FinetuneJob:
    init_name: str
    init_state: dict | None  # agent_state, or None for a random initialisation
    algo: str
    rl_cfg: dict
    suite: str
    goal_lidar: bool
    task: int
    seed: int
    steps: int
    num_envs: int
    steps_per_env: int
    nthread: int | None = 1
    critic_init: dict | None = None  # rl.offline critic state: the initial cost critic
    prefit_critics: bool = False  # fit both critics on the first rollout before step 1
    reset_lambda: bool = False  # start from lambda_init instead of the initialisation's


def init_base(init: str | Path) -> Path:
    """The checkpoint an init names: a meta-training directory's `init`, a training
    directory's `checkpoint` (`cmaml-ros train` writes no init), or the path itself."""
    path = Path(init)
    if not path.is_dir():
        return path
    if not (path / "init.json").exists() and (path / "checkpoint.json").exists():
        return path / "checkpoint"
    return path / "init"


def load_init(init: str, trusted: dict | None = None) -> tuple[str, dict | None]:
    """('random', None) or (name, agent state) from a run directory or checkpoint path; with
    `trusted` keys, only a checkpoint one of them signed (checkpoint.load)."""
    if init == "random":
        return "random", None
    path = Path(init)
    base = init_base(init)
    state = checkpoint.load(base, trusted=trusted)
    if "agent" not in state:
        raise checkpoint.CheckpointError(f"{base} holds no agent")
    return str(state.get("algo", path.name)), state["agent"]


def completed_runs(csv_path: Path, steps: int) -> dict[tuple[int, int], list[dict]]:
    """The (task, seed) runs of an earlier (interrupted) finetune.csv that have all their
    steps 0..K; a run cut off mid-way is dropped and redone."""
    if not csv_path.exists():
        return {}
    runs: dict[tuple[int, int], list[dict]] = {}
    with csv_path.open() as f:
        reader = csv.DictReader(f)
        if reader.fieldnames not in (FIELDS, FIELDS_V4, FIELDS_V3, FIELDS_V2, FIELDS_V1):
            raise ValueError(f"{csv_path} is not a finetune.csv (columns {reader.fieldnames})")
        for r in reader:
            runs.setdefault((int(r["task"]), int(r["seed"])), []).append(r)
    return {
        k: v for k, v in runs.items() if sorted(int(r["step"]) for r in v) == list(range(steps + 1))
    }


class _FinetuneLoop:
    """One fine-tuning run, advanced one rollout at a time (as worker._TaskLoop): while
    `needs_batch`, `give` it a rollout of `agent.policy`; `rows` once done. `timing`: its
    seconds by part (rollouts' env, policy and GAE, the updates; bench finetune's breakdown)."""

    def __init__(self, job: FinetuneJob):
        self.job = job
        self.timing: dict[str, float] = {}
        self.cfg = cfg = RLConfig.from_dict(job.rl_cfg)
        obs_dim = suite_config(job.suite).obs_dim
        if job.init_state is None:
            agent = Agent(obs_dim, 2, RLConfig.from_dict({**job.rl_cfg, "seed": job.seed}))
        else:
            agent = agent_from_state(job.init_state, obs_dim=obs_dim, cfg=cfg)
            agent.critics.reset(CriticPair.REWARD)
        if job.reset_lambda:
            agent.lagrange = make_lagrange(cfg)
        if job.critic_init is not None:
            apply_critic_init(agent, job.critic_init)
        self.agent = agent
        self.opt = make_optimizer(job.algo, cfg)
        self.rows: list[dict] = []

    @property
    def needs_batch(self) -> bool:
        return len(self.rows) <= self.job.steps

    def give(self, batch) -> None:
        job, agent, step = self.job, self.agent, len(self.rows)
        for part, seconds in batch.timing.items():
            self.timing[part] = self.timing.get(part, 0.0) + seconds
        self.rows.append(
            {
                "init": job.init_name,
                "task": job.task,
                "seed": job.seed,
                "step": step,
                "return": batch.mean_episode_return,
                "cost": batch.mean_episode_cost,
                "lambda": agent.lagrange.value,
                "episode_costs": format_episode_costs(batch.episode_costs),
                "cost_per_step": batch.cost_rate,
                "return_per_step": batch.reward_rate,
                "interventions": batch.interventions,
            }
        )
        if step < job.steps:
            if step == 0 and job.prefit_critics:
                prefit_critics(self.opt, agent, batch, self.cfg)
            stats = self.opt.update(agent, batch)
            for part in ("policy_update_s", "critic_update_s"):
                self.timing[part] = self.timing.get(part, 0.0) + stats[part]


def _add_timing(timing: dict | None, loops: list[_FinetuneLoop]) -> None:
    if timing is not None:
        for lp in loops:
            for part, seconds in lp.timing.items():
                timing[part] = timing.get(part, 0.0) + seconds


def run_finetune(job: FinetuneJob, timing: dict | None = None) -> list[dict]:
    """One (init, task, seed) run's rows, steps 0..K, on an env of its own. timing: a dict
    to add the run's seconds by part to."""
    torch.set_num_threads(1)
    loop = _FinetuneLoop(job)
    run_alone(job, loop)
    _add_timing(timing, [loop])
    return loop.rows


def run_finetunes(jobs: list[FinetuneJob], timing: dict | None = None) -> list[list[dict]]:
    """Several runs in lockstep on one VectorEnv of all their slots (worker.run_lockstep):
    each run's rows equal `run_finetune(job)`'s bit for bit (tested), in less time (one env
    step for all the runs' slots; docs/scaling.md)."""
    if len(jobs) <= 1:
        return [run_finetune(j, timing) for j in jobs]
    torch.set_num_threads(1)
    loops = [_FinetuneLoop(job) for job in jobs]
    run_lockstep(jobs, loops, (*LOCKSTEP_SHARED, "steps"))
    _add_timing(timing, loops)
    return [lp.rows for lp in loops]


def finetune_rl_config(profile: Profile, algo: str, cost_limit: float | None = None) -> RLConfig:
    """The fine-tuning agent's config: the profile's inner loop, its multiplier aiming at
    (1 - finetune_cost_margin) d (d: cost_limit, or the profile's)."""
    layers = finetune_layers(profile, algo, cost_limit)
    return build_config(*layers)


def finetune_layers(profile: Profile, algo: str, cost_limit: float | None = None) -> list:
    """The fine-tuning rule's config layers: the inner loop's (profiles.rl_layers), then its
    own margin (d stays the judged one) and the profile's `finetune_rl`, merged key by key."""
    margin = {"cost_margin": profile.finetune_cost_margin}
    return [
        *rl_layers(profile, algo, cost_limit),
        ("fine-tuning margin", margin),
        ("profile finetune_rl", profile.finetune_rl),
    ]


def finetune_jobs(
    name: str,
    state: dict | None,
    algo: str,
    cfg: RLConfig,
    profile: Profile,
    tasks,
    seeds,
    steps: int,
    workers: int,
    critic: dict | None = None,
) -> list[FinetuneJob]:
    """The protocol's runs of one initialisation: one job per (task, seed), in that order."""
    return [
        FinetuneJob(
            name,
            state,
            algo,
            cfg.to_dict(),
            profile.suite,
            profile.goal_lidar,
            t,
            s,
            steps,
            profile.num_envs,
            profile.steps_per_env,
            1 if workers > 1 else None,
            critic,
            profile.prefit_critics,
            profile.finetune_lambda == "reset",
        )
        for t in tasks
        for s in seeds
    ]


def finetune(
    init: str,
    profile: Profile,
    out: str | Path,
    algo: str = "trpo-lag",
    tasks: str | list[int] = "heldout",
    steps: int | None = None,
    seeds: int | None = None,
    cost_limit: float | None = None,
    workers: int | None = None,
    force: bool = False,
    progress: bool = True,
    backend: str = "local",
    ray_address: str | None = None,
    critic_init: str | None = None,
    resume: bool = False,
    name: str | None = None,
) -> Path:
    """critic_init: a critic from `cmaml-ros train-critic` as every run's initial cost critic;
    name: the rows' `init` column (default: the initialisation's algorithm, or random)."""
    torch.set_num_threads(1)  # as every worker: results do not depend on the worker count
    suite = task_suite(profile.suite)
    if isinstance(tasks, str):  # a named task set (env/tasks.py)
        task_ids = list(suite.task_set(tasks))
        if profile.finetune_tasks:
            task_ids = task_ids[: profile.finetune_tasks]
    else:
        task_ids = [suite.check(t) for t in tasks]
    steps = profile.finetune_steps if steps is None else steps
    seeds = profile.finetune_seeds if seeds is None else seeds
    if steps < 0 or seeds < 1:
        raise ValueError(f"--steps must be >= 0 and --seeds >= 1, got {steps}, {seeds}")
    loaded_name, state = load_init(init)
    name = name or loaded_name
    critic = None
    if critic_init:
        critic = load_critic(critic_init)
        if critic["target"] != "cost":
            raise ValueError(f"{critic_init} is a {critic['target']} critic, not a cost critic")
    cfg = finetune_rl_config(profile, algo, cost_limit)
    out = Path(out)
    prepare_run_dir(out, force, resume=resume)
    # What the runs were: the profile, the agent's config (its cost target) and the judged d.
    (out / "config.json").write_text(
        json.dumps(
            {
                "init": init,
                "algo": algo,
                "tasks": task_ids,
                "steps": steps,
                "seeds": seeds,
                "cost_limit": cost_limit if cost_limit is not None else profile.cost_limit,
                "profile": profile.to_dict(),
                "rl": cfg.to_dict(),
                "provenance": stamp(),
            },
            indent=1,
        )
    )
    workers = profile.workers if workers is None else workers
    jobs = finetune_jobs(
        name, state, algo, cfg, profile, task_ids, range(seeds), steps, workers, critic
    )
    csv_path = out / "finetune.csv"
    done_rows = completed_runs(csv_path, steps) if resume else {}
    if done_rows:  # resume: keep the finished (task, seed) runs, redo the rest
        jobs = [j for j in jobs if (j.task, j.seed) not in done_rows]
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        for rows in done_rows.values():
            w.writerows(rows)
        f.flush()
        bar = tqdm(total=len(jobs), desc=f"finetune {name}", unit="run", disable=not progress)
        # Each worker runs a group of runs in lockstep (the same rows, sooner; a group's rows
        # are written as it ends, so an interruption loses at most a group per worker).
        groups = lockstep_groups(jobs, workers)
        try:
            with imap_groups(run_finetunes, groups, workers, backend, ray_address) as results:
                for group in results:
                    for rows in group:
                        w.writerows(rows)
                    f.flush()
                    bar.update(len(group))
        finally:
            bar.close()
    return csv_path
