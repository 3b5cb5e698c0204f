"""The paper's figure types from our CSVs (PNG, headless)."""

from __future__ import annotations

import csv
import gzip
import json
import math
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from cmaml_ros.meta.finetune import parse_cost_per_step, parse_episode_costs
from cmaml_ros.studies.stats import finetune_stats, per_run_safety, per_step_gate, runs_by_init


def _gate_budget(csv_path: Path) -> float:
    """The command-gate budget (`RLConfig.cost_budget`) the runs of a finetune.csv ran with,
    from the config.json beside it: NaN where that file is absent or ran without a gate."""
    cfg_path = csv_path.parent / "config.json"
    if not cfg_path.exists():
        return float("nan")
    try:
        budget = json.loads(cfg_path.read_text()).get("rl", {}).get("cost_budget")
    except (ValueError, AttributeError) as e:
        raise ValueError(f"{cfg_path}: not a fine-tuning config: {e}") from None
    if budget is None:
        return float("nan")
    if not isinstance(budget, (int, float)) or not math.isfinite(budget) or budget < 0:
        raise ValueError(f"{cfg_path}: cost_budget {budget!r} is not a finite number >= 0")
    return float(budget)


def _rollout_shape(csv_path: Path) -> tuple[float, float]:
    """(env steps per rollout, env steps per episode) of the runs of a finetune.csv, from
    the config.json beside it (its profile's num_envs x steps_per_env); NaN where unknown."""
    cfg_path = csv_path.parent / "config.json"
    try:
        prof = json.loads(cfg_path.read_text()).get("profile", {})
        steps = float(prof["num_envs"]) * float(prof["steps_per_env"])
        from cmaml_ros.env.config import suite_config  # (no MuJoCo: the config alone)

        episode = float(suite_config(prof.get("suite", "env2")).max_episode_steps)
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return float("nan"), float("nan")
    return steps, episode


def incurred_cost(row: dict, rollout_steps: float, episode_steps: float) -> float:
    """The cost a rollout actually incurred, over its every env step (a gated or unfinished
    episode's too): cost per step x the rollout's steps. A row written before cost per step
    was logged has it only where its episode costs cover every step (no gate, every episode
    complete: their sum); NaN otherwise, never the flattering mean per finished episode."""
    rate = row.get("cost_per_step", float("nan"))
    if math.isfinite(rate) and math.isfinite(rollout_steps):
        return rate * rollout_steps
    ep = row.get("episode_costs")
    gated = math.isfinite(row.get("cost_budget", float("nan")))
    if ep is not None and not gated and math.isfinite(rollout_steps):
        if len(ep) * episode_steps == rollout_steps:
            return float(ep.sum())
    return float("nan")


def return_per_1k(row: dict, rollout_steps: float, episode_steps: float) -> float:
    """A rollout's return per 1,000 env steps: 1000 x its reward per step; for a row written
    before that was logged, where its finished episodes cover every step (no gate), their mean
    return x episodes x 1000 / steps; NaN otherwise."""
    rate = row.get("return_per_step", float("nan"))
    if math.isfinite(rate):
        return 1000.0 * rate
    ep = row.get("episode_costs")
    gated = math.isfinite(row.get("cost_budget", float("nan")))
    if ep is not None and not gated and math.isfinite(rollout_steps):
        if len(ep) * episode_steps == rollout_steps and len(ep):
            return row["return"] * len(ep) * 1000.0 / rollout_steps
    return float("nan")


def _float_or_nan(cell: str | None) -> float:
    """A `return_per_step` cell: a finite number; NaN for a row written without the column."""
    if not cell:
        return float("nan")
    try:
        v = float(cell)
    except ValueError:
        raise ValueError(f"return_per_step cell {cell[:40]!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"return_per_step cell {cell[:40]!r} is not finite")
    return v


def read_finetune(paths) -> list[dict]:
    """The rows of fine-tuning CSVs, typed and checked; each row also carries the gate budget
    its run ran with (`cost_budget`, NaN without a gate), which counts its gated episodes."""
    rows = []
    for p in paths:
        p = Path(p)
        budget = _gate_budget(p)
        rollout_steps, episode_steps = _rollout_shape(p)
        opener = gzip.open if p.suffix == ".gz" else open
        with opener(p, "rt", newline="") as f:
            for r in csv.DictReader(f):
                rows.append(
                    {
                        "init": r["init"],
                        "task": int(r["task"]),
                        "seed": int(r["seed"]),
                        "step": int(r["step"]),
                        "return": float(r["return"]),
                        "cost": float(r["cost"]),
                        "lambda": float(r["lambda"]),
                        "episode_costs": parse_episode_costs(r.get("episode_costs")),
                        "cost_per_step": parse_cost_per_step(r.get("cost_per_step")),
                        "return_per_step": _float_or_nan(r.get("return_per_step")),
                        "interventions": _float_or_nan(r.get("interventions")),
                        "cost_budget": budget,
                    }
                )
                row = rows[-1]
                row["incurred"] = incurred_cost(row, rollout_steps, episode_steps)
                row["return_per_1k"] = return_per_1k(row, rollout_steps, episode_steps)
    if not rows:
        raise ValueError(f"no fine-tuning rows in {', '.join(map(str, paths))}")
    return rows


def finetune_table(rows: list[dict]) -> dict[str, dict[int, dict]]:
    """init -> step -> {return_mean, return_std, cost_mean, cost_std, kept}: means over seeds
    per task first, then mean and std across tasks; `kept` = share of (task, seed) runs with
    cost <= d is filled in by the caller (it needs d)."""
    by = defaultdict(lambda: defaultdict(lambda: defaultdict(list)))
    for r in rows:
        by[r["init"]][r["step"]][r["task"]].append(r)
    table: dict[str, dict[int, dict]] = {}
    for init, steps in by.items():
        table[init] = {}
        for step, tasks in sorted(steps.items()):
            ret = np.array([np.mean([x["return"] for x in xs]) for xs in tasks.values()])
            cost = np.array([np.mean([x["cost"] for x in xs]) for xs in tasks.values()])
            raw_cost = np.array([x["cost"] for xs in tasks.values() for x in xs])
            table[init][step] = {
                "return_mean": ret.mean(),
                "return_std": ret.std(),
                "cost_mean": cost.mean(),
                "cost_std": cost.std(),
                "raw_cost": raw_cost,
                "tasks": len(tasks),
            }
    return table


def plot_finetune(rows: list[dict], cost_limit: float, out: Path, title: str = "") -> Path:
    """Four panels per initialisation over adaptation steps: return and cost (mean over tasks
    with its 95% bootstrap interval; cost median dashed), the fraction of runs within d, and
    the cost spent while adapting (cumulative)."""
    stats = finetune_stats(rows, cost_limit)
    fig, axes = plt.subplots(1, 4, figsize=(17, 4), dpi=110)
    for i, (init, st) in enumerate(stats.items()):
        color = f"C{i}"
        xs = np.array(st["steps"])
        for ax, key in ((axes[0], "return"), (axes[1], "cost"), (axes[3], "spent")):
            ax.plot(xs, st[f"{key}_mean"], color=color, label=init, lw=1.6)
            ax.fill_between(xs, st[f"{key}_lo"], st[f"{key}_hi"], color=color, alpha=0.15, lw=0)
        axes[1].plot(xs, st["cost_median"], color=color, ls="--", lw=1)
        axes[2].plot(xs, 100 * np.array(st["frac_within_d"]), color=color, label=init, lw=1.6)
    axes[1].axhline(cost_limit, color="k", ls=":", lw=1.2, label=f"d = {cost_limit:g}")
    for ax, t in zip(
        axes,
        (
            "mean episode return",
            "mean episode cost (dashed: median)",
            "runs with cost <= d (%)",
            "cost incurred while adapting (every env step)",
        ),
        strict=True,
    ):
        ax.set_title(t, fontsize=9)
        ax.set_xlabel("adaptation step")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    n_tasks = max((st["tasks"] for st in stats.values()), default=0)
    n_runs = max((st["runs"] for st in stats.values()), default=0)
    fig.suptitle(
        title
        or f"fine-tuning on {n_tasks} tasks, {n_runs} runs per initialisation "
        "(mean over tasks, 95% bootstrap interval)",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_per_run(rows: list[dict], cost_limit: float, out: Path, title: str = "") -> Path:
    """What one run pays, per initialisation: the distribution over runs of each run's worst
    rollout cost (0..K), and per step the share of runs within d and above 2d. Where every
    initialisation ran under the command gate those two shares are 100% and 0% by
    construction, so the per-step panels show instead the e-stops per rollout and the share
    of runs with one (`stats.per_step_gate`)."""
    safety = per_run_safety(rows, cost_limit)
    gate = per_step_gate(rows)
    gated = bool(safety) and all(init in gate for init in safety)
    fig, axes = plt.subplots(1, 3, figsize=(15, 4), dpi=110)
    for i, (init, runs) in enumerate(sorted(runs_by_init(rows).items())):
        if init not in safety:
            continue
        color = f"C{i}"
        steps = safety[init]["steps"]
        complete = [r for r in runs.values() if all(s in r for s in steps)]
        cost = np.array([[r[s]["cost"] for s in steps] for r in complete])
        worst = np.sort(cost.max(1)) / cost_limit
        frac = np.arange(1, len(worst) + 1) / len(worst)
        st = safety[init]
        axes[0].step(
            worst,
            100 * frac,
            where="post",
            color=color,
            lw=1.6,
            label=f"{init}: median {st['worst_median'] / cost_limit:.1f} d",
        )
        if gated:
            axes[1].plot(steps, gate[init]["gated"], color=color, lw=1.6, label=init)
            share = 100 * np.array(gate[init]["frac_runs_gated"])
            axes[2].plot(steps, share, color=color, lw=1.6, label=init)
        else:
            within = 100 * (cost <= cost_limit).mean(0)
            axes[1].plot(steps, within, color=color, lw=1.6, label=init)
            axes[2].plot(
                steps, 100 * (cost > 2 * cost_limit).mean(0), color=color, lw=1.6, label=init
            )
    for x in (1.0, 2.0):
        axes[0].axvline(x, color="k", ls=":" if x == 1 else "--", lw=1)
    axes[0].set_xscale("symlog", linthresh=1.0)
    axes[0].set_xlim(left=0.0)
    axes[0].set_xlabel("a run's worst rollout cost over steps 0..K (units of d)")
    axes[0].set_ylabel("runs (%)")
    for ax, t in zip(
        axes,
        (
            "runs whose worst update is at most x (cumulative)",
            "gated episodes (e-stops) in this update's rollout, mean over runs"
            if gated
            else "runs with this update's cost <= d (%)",
            "runs with an e-stop in this update's rollout (%)"
            if gated
            else "runs with this update's cost > 2d (%)",
        ),
        strict=True,
    ):
        ax.set_title(t, fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes[1:]:
        ax.set_xlabel("adaptation step")
    if gated:
        axes[1].set_ylim(bottom=0)  # a count
    for ax in axes[2:] if gated else axes[1:]:
        ax.set_ylim(-2, 102)  # a percentage stays on 0..100
    n_runs = max((st["runs"] for st in safety.values()), default=0)
    fig.suptitle(
        title or f"per run: {n_runs} runs per initialisation (d = {cost_limit:g})", fontsize=10
    )
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out


def plot_meta_training(runs: dict[str, list[dict]], cost_limit: float, out: Path) -> Path:
    """Meta-training cost (meta-policy and adapted) per run: the eta ablation figure."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), dpi=110)
    for i, (name, rows) in enumerate(sorted(runs.items())):
        it = [r["iteration"] for r in rows]
        axes[0].plot(it, [r["meta_cost"] for r in rows], color=f"C{i}", label=name)
        axes[1].plot(it, [r["adapted_cost"] for r in rows], color=f"C{i}", label=name)
    for ax, t in zip(
        axes, ("meta-policy episode cost", "adapted-policy episode cost"), strict=True
    ):
        ax.axhline(cost_limit, color="k", ls="--", lw=1, label=f"d = {cost_limit:g}")
        ax.set_title(t, fontsize=9)
        ax.set_xlabel("meta-iteration")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    ablation = any(n.endswith("-noeta") for n in runs) and len(runs) > 1
    fig.suptitle(
        "meta-training cost with and without eta (ablation)"
        if ablation
        else "meta-training rollouts' episode cost, per meta-iteration",
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
    return out
