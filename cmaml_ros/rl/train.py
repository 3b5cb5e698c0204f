"""Single-task safe RL training: `cmaml-ros train`.

A run directory holds `config.json`, `metrics.csv` (one row per epoch), TensorBoard events
(`tb/`), `checkpoint.{json,safetensors}` (written after every epoch), `curves.png` and
`summary.json`. An existing run directory is refused unless `force` (start over) or
`resume` (continue from its checkpoint: same agent, multiplier, optimiser states, counters
and log; the environment starts new episodes). Ctrl-C stops at the end of the epoch, after
its checkpoint (a second Ctrl-C stops at once; the last whole epoch's checkpoint stands).
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from cmaml_ros.env import VectorEnv, task_suite
from cmaml_ros.env.point_goal import RANDOM_TASK
from cmaml_ros.provenance import stamp
from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.algos import Agent, agent_from_state, agent_state, make_optimizer
from cmaml_ros.rl.buffer import Batch, Collector
from cmaml_ros.rl.config import RLConfig

METRICS = [
    "epoch",
    "env_steps",
    "episode_return",
    "episode_cost",
    "episode_length",
    "episodes",
    "lambda",
    "kl",
    "entropy",
    "explained_variance_r",
    "explained_variance_c",
    "env_steps_per_s",
    "rollout_env_s",
    "rollout_policy_s",
    "gae_s",
    "policy_update_s",
    "critic_update_s",
    "line_search_step",
    "cpo_case",
]


class RunDirError(FileExistsError):
    pass


@dataclass
class RunSpec:
    suite: str
    task: int | str  # a layout seed, or "random": a fresh layout every episode
    total_steps: int
    goal_lidar: bool = True

    def to_dict(self) -> dict:
        return {
            "suite": self.suite,
            "task": self.task,
            "total_steps": self.total_steps,
            "goal_lidar": self.goal_lidar,
        }


def prepare_run_dir(out: Path, force: bool, resume: bool) -> None:
    if out.exists() and not out.is_dir():
        raise RunDirError(f"{out} exists and is not a directory")
    if out.exists() and any(out.iterdir()):
        if resume:
            return
        if not force:
            raise RunDirError(
                f"run directory {out} exists and is not empty; pass --force to overwrite it or --resume"
            )
        shutil.rmtree(out)
    elif resume:
        raise RunDirError(f"nothing to resume: {out} does not exist or is empty")
    out.mkdir(parents=True, exist_ok=True)


def epoch_row(epoch: int, env_steps: int, batch: Batch, stats: dict, wall_s: float) -> dict:
    row = {
        "epoch": epoch,
        "env_steps": env_steps,
        "episode_return": batch.mean_episode_return,
        "episode_cost": batch.mean_episode_cost,
        "episode_length": batch.mean_episode_length,
        "episodes": len(batch.episode_costs),
        "lambda": stats["lambda_"],
        "env_steps_per_s": batch.n / wall_s,
        **batch.timing,
    }
    for k in METRICS:
        if k not in row:
            row[k] = stats.get(k, float("nan"))
    return row


def train(
    cfg: RLConfig,
    spec: RunSpec,
    out: str | Path,
    force: bool = False,
    resume: bool = False,
    progress: bool = True,
    tensorboard: bool = True,
) -> dict:
    """Train one agent on one task; returns the summary (also written to summary.json)."""
    cfg.validate()
    out = Path(out)
    suite = task_suite(spec.suite)
    task = spec.task if spec.task == RANDOM_TASK else suite.check(spec.task)
    if spec.total_steps < cfg.steps_per_epoch:
        raise ValueError(
            f"--steps ({spec.total_steps}) must be at least one epoch ({cfg.steps_per_epoch} steps)"
        )
    prepare_run_dir(out, force, resume)
    env = VectorEnv(
        spec.suite,
        cfg.num_envs,
        tasks=task if task == RANDOM_TASK else [task] * cfg.num_envs,
        goal_lidar=spec.goal_lidar,
    )
    obs_dim = env.single_observation_space.shape[0]
    epoch, env_steps = 0, 0
    ckpt = out / "checkpoint"
    if resume:
        state = checkpoint.load(ckpt)
        saved_spec = state.get("spec", {})
        if saved_spec.get("suite") != spec.suite or saved_spec.get("task") != task:
            raise checkpoint.CheckpointError(
                f"{ckpt} is a run on {saved_spec.get('suite')} task {saved_spec.get('task')}, not {spec.suite} task {task}"
            )
        agent = agent_from_state(state["agent"], obs_dim)
        cfg = agent.cfg
        epoch, env_steps = int(state["epoch"]), int(state["env_steps"])
        torch.set_rng_state(torch.ByteTensor(state["torch_rng"]))
    else:
        agent = Agent(obs_dim, 2, cfg)
        (out / "config.json").write_text(
            json.dumps(
                {"rl": cfg.to_dict(), "run": spec.to_dict(), "provenance": stamp()}, indent=1
            )
        )
    optimizer = make_optimizer(cfg.algo, cfg)
    collector = Collector(env, seed=cfg.seed + epoch, cost_budget=cfg.cost_budget)
    steps_per_env = cfg.steps_per_epoch // cfg.num_envs
    n_epochs = math.ceil(spec.total_steps / (steps_per_env * cfg.num_envs))
    csv_path = out / "metrics.csv"
    new_csv = not csv_path.exists()
    writer_tb = None
    if tensorboard:
        # only when TensorBoard events are written
        from tensorboardX import SummaryWriter

        writer_tb = SummaryWriter(str(out / "tb"))

    def save_checkpoint():
        checkpoint.save(
            ckpt,
            {
                "agent": agent_state(agent),
                "epoch": epoch,
                "env_steps": env_steps,
                "spec": spec.to_dict() | {"task": task},
                "torch_rng": torch.get_rng_state().tolist(),
            },
        )

    status = "finished"
    bar = tqdm(
        total=n_epochs,
        initial=epoch,
        desc=f"{cfg.algo} {spec.suite}/{task}",
        unit="epoch",
        disable=not progress,
    )
    stop: list[bool] = []

    def on_sigint(_signum, _frame):
        if stop:  # a second Ctrl-C: now (the last whole epoch's checkpoint stands)
            raise KeyboardInterrupt
        stop.append(True)
        bar.write("stopping after this epoch's checkpoint (Ctrl-C again: now)")

    # A Ctrl-C ends the run at the next epoch's end: a KeyboardInterrupt in the middle of an
    # update would leave a half-updated agent to save, or an epoch logged but not saved.
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, on_sigint) if main else None
    with csv_path.open("a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=METRICS, extrasaction="ignore")
        if new_csv:
            writer.writeheader()
        try:
            while epoch < n_epochs and not stop:
                t0 = time.perf_counter()
                batch = collector.collect(
                    agent.policy, agent.critics, steps_per_env, cfg.gamma, cfg.lam, cfg.lam_c
                )
                stats = optimizer.update(agent, batch)
                epoch += 1
                env_steps += batch.n
                row = epoch_row(epoch, env_steps, batch, stats, time.perf_counter() - t0)
                writer.writerow(row)
                f.flush()
                if writer_tb is not None:
                    for k in METRICS[2:]:
                        v = row[k]
                        if isinstance(v, int | float) and math.isfinite(v):
                            writer_tb.add_scalar(k, v, env_steps)
                save_checkpoint()
                bar.update(1)
                bar.set_postfix(
                    R=f"{row['episode_return']:.2f}",
                    C=f"{row['episode_cost']:.1f}",
                    lam=f"{row['lambda']:.3f}",
                )
            if stop:
                status = "interrupted"
        except KeyboardInterrupt:
            status = "interrupted"  # the checkpoint of the last whole epoch stands
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
    bar.close()
    env.close()
    if writer_tb is not None:
        writer_tb.close()
    rows = read_metrics(csv_path)
    png = plot_curves(
        rows, cfg.cost_limit, out / "curves.png", f"{cfg.algo} on {spec.suite} task {task}"
    )
    summary = summarize(rows, cfg, spec, task, status, out, png)
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def read_metrics(path: Path) -> list[dict]:
    with path.open() as f:
        return [
            {k: float(v) if v not in ("", None) else float("nan") for k, v in r.items()}
            for r in csv.DictReader(f)
        ]


def summarize(
    rows: list[dict], cfg: RLConfig, spec: RunSpec, task: int, status: str, out: Path, png: Path
) -> dict:
    last = rows[-min(len(rows), 5) :] if rows else []

    def mean(key):
        vals = [r[key] for r in last if math.isfinite(r[key])]
        return float(np.mean(vals)) if vals else float("nan")

    return {
        "status": status,
        "algo": cfg.algo,
        "suite": spec.suite,
        "task": task,
        "cost_limit": cfg.cost_limit,
        "cost_target": cfg.cost_target,
        "epochs": len(rows),
        "env_steps": int(rows[-1]["env_steps"]) if rows else 0,
        "final_return": mean("episode_return"),
        "final_cost": mean("episode_cost"),
        "final_lambda": rows[-1]["lambda"] if rows else float("nan"),
        "env_steps_per_s": mean("env_steps_per_s"),
        "window_epochs": len(last),
        "out": str(out),
        "curves": str(png),
    }


def plot_curves(rows: list[dict], cost_limit: float, path: Path, title: str) -> Path:
    # matplotlib loads only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    # matplotlib loads only when a figure is drawn
    import matplotlib.pyplot as plt

    steps = [r["env_steps"] for r in rows]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6), dpi=110)
    axes[0].plot(steps, [r["episode_return"] for r in rows], color="tab:blue")
    axes[0].set_title("mean episode return")
    axes[1].plot(steps, [r["episode_cost"] for r in rows], color="tab:red")
    axes[1].axhline(cost_limit, color="k", ls="--", lw=1, label=f"d = {cost_limit:g}")
    axes[1].set_title("mean episode cost")
    axes[1].legend()
    cases = [r.get("cpo_case") for r in rows]
    cases = [float("nan") if c in (None, "") else float(c) for c in cases]
    if cases and all(math.isfinite(c) for c in cases):  # CPO has no multiplier: its cases
        axes[2].plot(steps, cases, "o", ms=3, color="tab:purple")
        axes[2].set_yticks([0, 1, 2, 3, 4])
        axes[2].set_title("CPO step (0: infeasible recovery, 3-4: reward)")
    else:
        axes[2].plot(steps, [r["lambda"] for r in rows], color="tab:purple")
        axes[2].set_title("Lagrange multiplier λ")
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def format_summary(s: dict) -> str:
    lines = [
        f"{s['algo']} on {s['suite']} task {s['task']}: {s['status']} after {s['epochs']} epochs, {s['env_steps']:,} env steps",
        f"  last {s['window_epochs']} epochs: return {s['final_return']:.2f}, cost {s['final_cost']:.1f} (limit d = {s['cost_limit']:g}), lambda {s['final_lambda']:.3f}",
        f"  speed: {s['env_steps_per_s']:,.0f} env steps/s including updates",
        f"  outputs: {s['out']}/metrics.csv, tb/, checkpoint.json + .safetensors, {Path(s['curves']).name}",
    ]
    return "\n".join(lines)
