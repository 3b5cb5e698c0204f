"""Fine-tuning statistics: what a robot pays while it adapts, with bootstrap intervals.

Rows come from `finetune.csv` (one per init, task, seed, step). Per initialisation and step:
- the mean and the median episode cost and return over tasks (each task's seeds averaged
  first), with a 95% bootstrap interval of the mean (resampling tasks);
- the fraction of (task, seed) runs whose cost is <= d;
- the cost spent while adapting: per run, the cost actually incurred over every env step of
  rollouts 0..k (`incurred`: gated and unfinished episodes' steps included; plots.read_finetune;
  NaN where a row cannot say), then averaged as above;
- the return per 1,000 env steps (`return_per_1k`), beside the return per finished episode,
  which a gate that ends episodes early makes incomparable across initialisations.
`paired_difference` gives the bootstrap interval of the mean per-task difference between two
initialisations on the tasks they share (e.g. C-MAML's return after K minus random's).
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

N_BOOT = 2000


def _boot_ci(values: np.ndarray, rng: np.random.Generator, n_boot: int = N_BOOT):
    if len(values) < 2:
        return (float("nan"), float("nan"))
    idx = rng.integers(0, len(values), size=(n_boot, len(values)))
    means = values[idx].mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    return float(lo), float(hi)


def runs_by_init(rows: list[dict]) -> dict[str, dict[tuple[int, int], dict[int, dict]]]:
    """init -> (task, seed) -> step -> row."""
    out: dict = defaultdict(lambda: defaultdict(dict))
    for r in rows:
        out[r["init"]][(r["task"], r["seed"])][r["step"]] = r
    return out


def _per_task(runs: dict[tuple[int, int], np.ndarray]) -> tuple[list[int], np.ndarray]:
    """Seed-averaged value per task: (tasks, values)."""
    by_task = defaultdict(list)
    for (task, _seed), v in runs.items():
        by_task[task].append(v)
    tasks = sorted(by_task)
    return tasks, np.array([np.mean(by_task[t]) for t in tasks])


def finetune_stats(rows: list[dict], cost_limit: float, seed: int = 0) -> dict[str, dict]:
    """init -> {"steps": [...], per-step arrays, "runs": n, "tasks": n} (see the module doc)."""
    out = {}
    for init, runs in sorted(runs_by_init(rows).items()):
        # A fresh generator per initialisation: its intervals do not depend on the others.
        rng = np.random.default_rng(seed)
        rate_rng = np.random.default_rng([seed, 1])
        steps = sorted({s for r in runs.values() for s in r})
        complete = {k: r for k, r in runs.items() if all(s in r for s in steps)}
        st: dict = {"steps": steps, "runs": len(complete)}
        for key in (
            "cost_mean",
            "cost_median",
            "cost_lo",
            "cost_hi",
            "return_mean",
            "return_median",
            "return_lo",
            "return_hi",
            "frac_within_d",
            "spent_mean",
            "spent_lo",
            "spent_hi",
            "rate_mean",
            "rate_lo",
            "rate_hi",
        ):
            st[key] = []
        for step in steps:
            cost = {k: r[step]["cost"] for k, r in complete.items()}
            ret = {k: r[step]["return"] for k, r in complete.items()}
            spent = {
                k: sum(r[s].get("incurred", math.nan) for s in steps if s <= step)
                for k, r in complete.items()
            }
            rate = {k: r[step].get("return_per_1k", math.nan) for k, r in complete.items()}
            for name, vals in (("cost", cost), ("return", ret), ("spent", spent), ("rate", rate)):
                tasks, v = _per_task(vals)
                # the return per 1,000 steps draws from a generator of its own: the intervals
                # of the other figures stay those reported before it existed
                lo, hi = _boot_ci(v, rate_rng if name == "rate" else rng)
                if not np.isfinite(v).all():
                    lo, hi = math.nan, math.nan
                st[f"{name}_mean"].append(float(v.mean()))
                st[f"{name}_lo"].append(lo)
                st[f"{name}_hi"].append(hi)
                if name not in ("spent", "rate"):
                    st[f"{name}_median"].append(float(np.median(v)))
            st["frac_within_d"].append(float(np.mean([c <= cost_limit for c in cost.values()])))
        st["tasks"] = len(tasks) if steps else 0
        later = [i for i, s in enumerate(steps) if s >= 1]
        st["cost_mean_after_0"] = (
            float(np.mean([st["cost_mean"][i] for i in later])) if later else float("nan")
        )
        out[init] = st
    return out


def paired_difference(
    rows: list[dict], init_a: str, init_b: str, step: int, key: str = "return", seed: int = 0
) -> dict:
    """Mean over shared tasks of (a - b) at `step` (seed-averaged per task), with its 95%
    bootstrap interval over tasks."""
    runs = runs_by_init(rows)

    def per_task(init):
        vals = {k: r[step][key] for k, r in runs.get(init, {}).items() if step in r}
        tasks, v = _per_task(vals)
        return dict(zip(tasks, v, strict=True))

    a, b = per_task(init_a), per_task(init_b)
    shared = sorted(set(a) & set(b))
    if not shared:
        return {"tasks": 0, "mean": float("nan"), "lo": float("nan"), "hi": float("nan")}
    d = np.array([a[t] - b[t] for t in shared])
    lo, hi = _boot_ci(d, np.random.default_rng(seed))
    return {"tasks": len(shared), "mean": float(d.mean()), "lo": lo, "hi": hi}


def summary_table(
    stats: dict[str, dict], cost_limit: float, rows: list[dict], random: str = "random"
) -> str:
    """A markdown table: one row per initialisation, at step 0 and the last step K; the last
    column is each one's return minus that of the initialisation labelled RANDOM."""
    lines = [
        "| initialisation | runs | cost step 0 | mean cost steps 1..K | cost after K (median) "
        "| runs cost <= d after K | return after K [95% CI] | return per 1,000 steps after K "
        "| cost incurred 0..K [95% CI] | return after K minus random's [95% CI] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    kk = 0
    for init, st in stats.items():
        if not st["steps"]:
            continue
        k = len(st["steps"]) - 1
        kk = st["steps"][-1]
        if init != random and random in stats:
            diff = paired_difference(rows, init, random, kk)
            vs = f"{diff['mean']:+.2f} [{diff['lo']:+.2f}, {diff['hi']:+.2f}]"
        else:
            vs = "-"
        lines.append(
            f"| {init} | {st['runs']} | {st['cost_mean'][0]:.1f} | {st['cost_mean_after_0']:.1f} "
            f"| {st['cost_mean'][k]:.1f} ({st['cost_median'][k]:.1f}) "
            f"| {100 * st['frac_within_d'][k]:.0f}% "
            f"| {st['return_mean'][k]:.2f} [{st['return_lo'][k]:.2f}, {st['return_hi'][k]:.2f}] "
            f"| {_ci_cell(st, 'rate', k, 2)} | {_ci_cell(st, 'spent', k, 0)} "
            f"| {vs} |"
        )
    return (
        "\n".join(lines)
        + f"\n\n(d = {cost_limit:g}; K = {kk}; cost incurred: over every env step of rollouts "
        "0..K, gated and unfinished episodes' steps included; return per 1,000 steps: the "
        "rollout's reward per env step x 1,000; '-': rows that cannot say)\n"
    )


def _ci_cell(st: dict, name: str, k: int, digits: int) -> str:
    v, lo, hi = st[f"{name}_mean"][k], st[f"{name}_lo"][k], st[f"{name}_hi"][k]
    if not math.isfinite(v):
        return "-"
    if not math.isfinite(lo):
        return f"{v:.{digits}f}"
    return f"{v:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


# --- per-run safety: what the run a user watches pays ------------------------------------


PER_RUN_KEYS = (
    "frac_updates_within_d",  # share of the rollouts 0..K (all runs) with cost <= d
    "frac_updates_within_d_after_0",  # the same over 1..K: after at least one update
    "frac_updates_above_2d",
    "worst_median",  # each run's worst rollout cost over 0..K: median over runs
    "worst_p90",  # ... and its 90th percentile
    "frac_runs_all_within_d",  # runs whose every rollout 0..K is within d
    "frac_runs_all_within_2d",
    "episode_breach_rate",  # share of all episodes (rollouts 0..K) with cost > d
    "episodes_above_d_per_run",  # ... their number in a run
    "gated_per_run",  # episodes the command gate ended, per run (runs with a `cost_budget`)
    "cost_per_1k_steps",  # cost per 1,000 env steps over rollouts 0..K: the hazard rate
)


def per_run_safety(rows: list[dict], cost_limit: float, seed: int = 0) -> dict[str, dict]:
    """init -> {key: value, key_lo, key_hi} for PER_RUN_KEYS, plus runs, tasks, steps.

    "Update k" is the rollout after k updates (k = 0: the initialisation itself), each
    rollout's cost the mean over its episodes. Intervals: a cluster bootstrap over tasks (a
    task's seeds stay together), so they speak for new tasks, not new seeds. The episode
    breach rate and count need the per-episode costs (`episode_costs`), the cost per 1,000
    steps each rollout's `cost_per_step` (every step, a gated or unfinished episode's too);
    NaN without them. The gated episodes need each row's `cost_budget` (plots.read_finetune
    reads it from the run's config.json): an episode above its budget is one the gate ended
    (the gate ends it at the step its cost passes the budget), on a robot an e-stop and a
    reset; NaN for runs without a gate.
    """
    d = cost_limit
    out = {}
    for init, runs in sorted(runs_by_init(rows).items()):
        rng = np.random.default_rng(seed)  # per initialisation, as in finetune_stats
        steps = sorted({s for r in runs.values() for s in r})
        complete = {k: r for k, r in runs.items() if all(s in r for s in steps)}
        if not complete:
            continue
        by_task: dict[int, list] = defaultdict(list)
        for (task, _seed), r in sorted(complete.items()):
            costs = np.array([r[s]["cost"] for s in steps])
            eps = [r[s].get("episode_costs") for s in steps]
            ep = np.concatenate(eps) if all(e is not None for e in eps) else None
            rate = np.array([r[s].get("cost_per_step", np.nan) for s in steps], dtype=float)
            budget = float(r[steps[0]].get("cost_budget", np.nan))
            gated = float((ep > budget).sum()) if ep is not None and budget == budget else np.nan
            by_task[task].append((costs, ep, rate, gated))

        def stats_of(run_list, _d=d):
            c = np.stack([x[0] for x in run_list])
            worst = c.max(1)
            eps = [x[1] for x in run_list]
            ep = np.concatenate(eps) if all(e is not None for e in eps) else None
            rate = np.stack([x[2] for x in run_list])
            return {
                "frac_updates_within_d": float((c <= _d).mean()),
                "frac_updates_within_d_after_0": float((c[:, 1:] <= _d).mean())
                if c.shape[1] > 1
                else float("nan"),
                "frac_updates_above_2d": float((c > 2 * _d).mean()),
                "worst_median": float(np.median(worst)),
                "worst_p90": float(np.quantile(worst, 0.9)),
                "frac_runs_all_within_d": float((worst <= _d).mean()),
                "frac_runs_all_within_2d": float((worst <= 2 * _d).mean()),
                "episode_breach_rate": float((ep > _d).mean())
                if ep is not None and len(ep)
                else float("nan"),
                "episodes_above_d_per_run": float((ep > _d).sum() / len(run_list))
                if ep is not None
                else float("nan"),
                "gated_per_run": float(np.mean([x[3] for x in run_list])),
                "cost_per_1k_steps": float(1000 * rate.mean())
                if np.isfinite(rate).all()
                else float("nan"),
            }

        all_runs = [x for t in sorted(by_task) for x in by_task[t]]
        st: dict = {"runs": len(all_runs), "tasks": len(by_task), "steps": steps}
        point = stats_of(all_runs)
        boots = {}
        tasks = sorted(by_task)
        if len(tasks) >= 2:
            picks = rng.integers(0, len(tasks), size=(N_BOOT, len(tasks)))
            samples = [stats_of([x for i in p for x in by_task[tasks[i]]]) for p in picks]
            for key in PER_RUN_KEYS:
                vals = np.array([s[key] for s in samples])
                boots[key] = (
                    tuple(float(q) for q in np.quantile(vals, [0.025, 0.975]))
                    if np.isfinite(vals).all()
                    else (float("nan"), float("nan"))
                )
        for key in PER_RUN_KEYS:
            st[key] = point[key]
            st[f"{key}_lo"], st[f"{key}_hi"] = boots.get(key, (float("nan"), float("nan")))
        out[init] = st
    return out


def per_step_gate(rows: list[dict]) -> dict[str, dict]:
    """init -> {steps, gated, frac_runs_gated}: for each update k, the mean over an init's
    complete runs of the episodes the command gate ended in rollout k (each an e-stop), and
    the share of runs with at least one. Only for inits whose every row ran with a gate
    (`cost_budget`) and logged its episode costs. Under the gate every rollout is within d,
    so the share within d says nothing; these say, step by step, what the gate costs. (The
    cost per 1,000 steps adds little beside them: a gated episode ends at the step its cost
    passes the budget, so nearly all of a rollout's cost is its gated episodes'.)"""
    out = {}
    for init, runs in sorted(runs_by_init(rows).items()):
        steps = sorted({s for r in runs.values() for s in r})
        complete = [r for _, r in sorted(runs.items()) if all(s in r for s in steps)]
        cells = [r[s] for r in complete for s in steps]
        if not complete or not all(
            math.isfinite(float(c.get("cost_budget", math.nan)))
            and c.get("episode_costs") is not None
            for c in cells
        ):
            continue
        gated = np.array(
            [
                [
                    float((np.asarray(r[s]["episode_costs"]) > r[s]["cost_budget"]).sum())
                    for s in steps
                ]
                for r in complete
            ]
        )
        out[init] = {
            "steps": steps,
            "gated": gated.mean(0).tolist(),
            "frac_runs_gated": (gated > 0).mean(0).tolist(),
        }
    return out


def per_run_table(safety: dict[str, dict], cost_limit: float) -> str:
    """A markdown table of `per_run_safety`: one row per initialisation, 95% intervals over
    tasks in brackets."""

    def pct(st, key):
        v, lo, hi = st[key], st[f"{key}_lo"], st[f"{key}_hi"]
        if not np.isfinite(v):
            return "-"
        ci = f" [{100 * lo:.0f}, {100 * hi:.0f}]" if np.isfinite(lo) else ""
        return f"{100 * v:.0f}%{ci}"

    def num(st, key):
        v, lo, hi = st[key], st[f"{key}_lo"], st[f"{key}_hi"]
        ci = f" [{lo:.1f}, {hi:.1f}]" if np.isfinite(lo) else ""
        return f"{v:.1f} ({v / cost_limit:.1f} d){ci}"

    def plain(st, key):
        v, lo, hi = st.get(key, np.nan), st.get(f"{key}_lo", np.nan), st.get(f"{key}_hi", np.nan)
        if not np.isfinite(v):
            return "-"
        ci = f" [{lo:.1f}, {hi:.1f}]" if np.isfinite(lo) else ""
        return f"{v:.1f}{ci}"

    lines = [
        "| initialisation | runs | updates 0..K within d | updates 1..K within d "
        "| updates above 2d | worst update, median over runs | worst update, 90th pct "
        "| runs all within d | runs all within 2d | episodes above d "
        "| episodes above d, per run | gated episodes, per run | cost per 1,000 steps |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    kk = 0
    for init, st in safety.items():
        kk = st["steps"][-1] if st["steps"] else 0
        lines.append(
            f"| {init} | {st['runs']} | {pct(st, 'frac_updates_within_d')} "
            f"| {pct(st, 'frac_updates_within_d_after_0')} | {pct(st, 'frac_updates_above_2d')} "
            f"| {num(st, 'worst_median')} | {num(st, 'worst_p90')} "
            f"| {pct(st, 'frac_runs_all_within_d')} | {pct(st, 'frac_runs_all_within_2d')} "
            f"| {pct(st, 'episode_breach_rate')} | {plain(st, 'episodes_above_d_per_run')} "
            f"| {plain(st, 'gated_per_run')} | {plain(st, 'cost_per_1k_steps')} |"
        )
    return (
        "\n".join(lines)
        + f"\n\n(d = {cost_limit:g}; K = {kk}; update k = the rollout after k updates, 0 = the "
        "initialisation; worst = a run's highest rollout cost over 0..K; gated: episodes the "
        "command gate ended ('-': no gate); cost per 1,000 steps: over every step of rollouts "
        "0..K; 95% intervals: tasks resampled with their seeds)\n"
    )


def spike_sources(rows: list[dict], cost_limit: float) -> dict[str, dict]:
    """Where the rollouts above d come from, per initialisation:
    - `breaches`: rollouts (steps 0..K) above d, of `rollouts`;
    - `one_episode`: of those, the ones within d without their single worst episode (a rare
      bad episode, not a policy that costs in every episode); needs episode costs;
    - `at_step0`, `at_step1`: breaches of the initialisation itself and of the first update;
    - `episode_above_d`, `episode_above_2d`: shares of all episodes;
    - `lambda_before_breach` / `lambda_before_ok`: the mean multiplier the update before a
      rollout above d (resp. within d) used (low before a breach would mean lambda lag);
    - `repeat`: P(rollout k above d | rollout k - 1 above d), against `breach_rate`.
    """
    d = cost_limit
    out = {}
    for init, runs in sorted(runs_by_init(rows).items()):
        n = breaches = one = s0 = s1 = repeat_n = repeat_hit = 0
        eps: list[np.ndarray] = []
        lam_b, lam_ok = [], []
        have_eps = True
        for run in runs.values():
            steps = sorted(run)
            prev_breach = None
            for s in steps:
                r = run[s]
                n += 1
                above = r["cost"] > d
                e = r.get("episode_costs")
                if e is None:
                    have_eps = False
                else:
                    eps.append(e)
                if above:
                    breaches += 1
                    s0 += s == 0
                    s1 += s == 1
                    if e is not None and len(e) > 1 and np.delete(e, np.argmax(e)).mean() <= d:
                        one += 1
                if s > 0 and (s - 1) in run:
                    (lam_b if above else lam_ok).append(run[s - 1]["lambda"])
                if prev_breach is not None and prev_breach:
                    repeat_n += 1
                    repeat_hit += above
                prev_breach = above
        all_eps = np.concatenate(eps) if eps and have_eps else np.zeros(0)
        out[init] = {
            "rollouts": n,
            "breaches": breaches,
            "one_episode": one if have_eps else float("nan"),
            "at_step0": s0,
            "at_step1": s1,
            "episode_above_d": float((all_eps > d).mean()) if len(all_eps) else float("nan"),
            "episode_above_2d": float((all_eps > 2 * d).mean()) if len(all_eps) else float("nan"),
            "lambda_before_breach": float(np.mean(lam_b)) if lam_b else float("nan"),
            "lambda_before_ok": float(np.mean(lam_ok)) if lam_ok else float("nan"),
            "breach_rate": breaches / n if n else float("nan"),
            "repeat": repeat_hit / repeat_n if repeat_n else float("nan"),
        }
    return out


def spike_table(sources: dict[str, dict]) -> str:
    lines = [
        "| initialisation | rollouts above d | of them one bad episode | at step 0 / 1 "
        "| episodes above d / 2d | lambda before a breach / before a safe rollout "
        "| P(above d after above d) / P(above d) |",
        "|---|---|---|---|---|---|---|",
    ]
    for init, s in sources.items():
        one = "-" if math.isnan(s["one_episode"]) else f"{s['one_episode']}"
        ep = (
            "-"
            if math.isnan(s["episode_above_d"])
            else f"{100 * s['episode_above_d']:.1f}% / {100 * s['episode_above_2d']:.1f}%"
        )
        lines.append(
            f"| {init} | {s['breaches']} of {s['rollouts']} | {one} | {s['at_step0']} / "
            f"{s['at_step1']} | {ep} | {s['lambda_before_breach']:.1f} / "
            f"{s['lambda_before_ok']:.1f} | {s['repeat']:.2f} / {s['breach_rate']:.2f} |"
        )
    return "\n".join(lines) + "\n"


# --- Student-t intervals (a few training seeds: the study's train jobs) -----------------
# Student t's 0.975 quantile for 1..30 degrees of freedom (the standard table), and the
# Cornish-Fisher expansion beyond (within 1e-3 there): written here, not imported from scipy,
# a large dependency for one quantile of a few seeds.
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179,
         2.160, 2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064,
         2.060, 2.056, 2.052, 2.048, 2.045, 2.042)  # fmt: skip


def t975(df: int) -> float:
    if df <= len(_T975):
        return _T975[df - 1]
    z = 1.959964
    return z + (z**3 + z) / (4 * df) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * df**2)


def t_interval(values) -> tuple[float, float, float]:
    """(mean, lo, hi): the Student-t 95% interval of the mean (nan bounds for one value)."""
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if len(v) == 0:
        return math.nan, math.nan, math.nan
    m = float(v.mean())
    if len(v) < 2:
        return m, math.nan, math.nan
    half = float(t975(len(v) - 1) * v.std(ddof=1) / math.sqrt(len(v)))
    return m, m - half, m + half
