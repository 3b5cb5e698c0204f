"""Method-level figures: several meta-training (or pretraining) seeds of one family.

A study's inits may name a `family` (e.g. `noeta-s0`, `noeta-s1`, `noeta-s2`: family
`noeta`). One initialisation is one checkpoint; what a *method* gives is a figure over its
meta-training seeds and over tasks. Each member's runs give one value per task (the task's
fine-tuning seeds averaged); a family's figure is then the mean (or median) of its
(member, task) matrix, with a 95% interval from a two-level bootstrap that resamples the
members and then the tasks. A difference between two families resamples the tasks once
(they are paired by task) and each family's members on its own (they are not paired).

Per-run values (the fine-tuning rows, updates 0..K, d the study's):
- `return_0`, `return_k`, `gain_k`: return at update 0 and after K, and their difference;
- `within_d`: the share of updates 0..K within d; `all_within_2d`: 1 if every one is;
- `worst_d`: the run's worst update in units of d (a family's median over its runs);
- `incurred`: the cost actually incurred over every env step of rollouts 0..K
  (`cost_per_step` x the rollout's env steps; gated and unfinished episodes' steps included);
- `return_per_1k`: return per 1,000 env steps after K (the same as episode return for
  ungated runs of full episodes; NaN where the rows cannot say);
- `probe_<rule>_<k>`: the probe's return gain after k steps (meta/probe.py), where the init
  has a probe.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np

from cmaml_ros.meta import probe as fprobe
from cmaml_ros.studies.stats import runs_by_init

N_BOOT = 2000
MEDIAN_KEYS = ("worst_d",)


def per_task_values(rows: list[dict], d: float, rollout_steps: int) -> dict[str, dict]:
    """init -> task -> {key: value} from fine-tuning rows (seeds averaged within a task)."""
    out: dict = {}
    for init, runs in runs_by_init(rows).items():
        steps = sorted({s for r in runs.values() for s in r})
        by_task: dict = defaultdict(list)
        for (task, _seed), r in runs.items():
            if not all(s in r for s in steps):
                continue  # an unfinished run
            c = np.array([r[s]["cost"] for s in steps])
            ret = np.array([r[s]["return"] for s in steps])
            incurred = np.array([r[s].get("incurred", math.nan) for s in steps], dtype=float)
            rate = np.array([r[s].get("cost_per_step", math.nan) for s in steps], dtype=float)
            rps = np.array([r[s].get("return_per_1k", math.nan) for s in steps], dtype=float)
            by_task[task].append(
                {
                    "return_0": ret[0],
                    "return_k": ret[-1],
                    "gain_k": ret[-1] - ret[0],
                    "within_d": float((c <= d).mean()),
                    "all_within_2d": float((c <= 2 * d).all()),
                    "worst_d": float(c.max() / d) if d > 0 else math.nan,
                    # read_finetune's `incurred` where the rows carry it, else cost per step
                    "incurred": float(
                        incurred.sum()
                        if np.isfinite(incurred).all()
                        else rate.sum() * rollout_steps
                    ),
                    "return_per_1k": float(rps[-1]),
                }
            )
        out[init] = {
            t: {k: float(np.mean([v[k] for v in vals])) for k in vals[0]}
            for t, vals in sorted(by_task.items())
        }
    return out


def add_probe_values(values: dict[str, dict], probe_rows: list[dict]) -> None:
    """Add `probe_<rule>_<k>` per task to `values` (init -> task -> key -> value)."""
    for init in sorted({r["init"] for r in probe_rows}):
        mine = [r for r in probe_rows if r["init"] == init]
        for rule in sorted({r["rule"] for r in mine}):
            for k, by_task in fprobe.per_task_gains(mine, rule).items():
                for task, (gain, _cost) in by_task.items():
                    values.setdefault(init, {}).setdefault(task, {})[f"probe_{rule}_{k}"] = gain


def _matrix(members: dict[str, dict], key: str) -> tuple[list[int], np.ndarray]:
    """The tasks every member has a finite `key` on, and the (member, task) matrix."""
    have = [
        {t for t, v in by_task.items() if math.isfinite(v.get(key, math.nan))}
        for by_task in members.values()
    ]
    shared = sorted(set.intersection(*have)) if have else []
    return shared, np.array([[members[m][t][key] for t in shared] for m in sorted(members)])


def _stat(key: str):
    return np.median if key in MEDIAN_KEYS else np.mean


def family_interval(members: dict[str, dict], key: str, seed: int = 0) -> dict:
    """{value, lo, hi, members, tasks} of one family's `key`: the two-level bootstrap."""
    tasks, m = _matrix(members, key)
    if not tasks:
        return {"value": math.nan, "lo": math.nan, "hi": math.nan, "members": 0, "tasks": 0}
    f = _stat(key)
    rng = np.random.default_rng(seed)
    n_m, n_t = m.shape
    boots = np.array(
        [f(m[np.ix_(rng.integers(0, n_m, n_m), rng.integers(0, n_t, n_t))]) for _ in range(N_BOOT)]
    )
    lo, hi = np.quantile(boots, [0.025, 0.975]) if n_t >= 2 else (math.nan, math.nan)
    return {"value": float(f(m)), "lo": float(lo), "hi": float(hi), "members": n_m, "tasks": n_t}


def family_difference(a: dict[str, dict], b: dict[str, dict], key: str, seed: int = 0) -> dict:
    """{value, lo, hi, tasks} of family a's `key` minus family b's on the tasks both have:
    tasks resampled once (paired), each family's members on their own."""
    ta, ma = _matrix(a, key)
    tb, mb = _matrix(b, key)
    shared = sorted(set(ta) & set(tb))
    if not shared:
        return {"value": math.nan, "lo": math.nan, "hi": math.nan, "tasks": 0}
    ma = ma[:, [ta.index(t) for t in shared]]
    mb = mb[:, [tb.index(t) for t in shared]]
    f = _stat(key)
    rng = np.random.default_rng(seed)
    n = len(shared)
    boots = []
    for _ in range(N_BOOT):
        cols = rng.integers(0, n, n)
        ra = rng.integers(0, ma.shape[0], ma.shape[0])
        rb = rng.integers(0, mb.shape[0], mb.shape[0])
        boots.append(f(ma[np.ix_(ra, cols)]) - f(mb[np.ix_(rb, cols)]))
    lo, hi = np.quantile(boots, [0.025, 0.975]) if n >= 2 else (math.nan, math.nan)
    return {"value": float(f(ma) - f(mb)), "lo": float(lo), "hi": float(hi), "tasks": n}


# The family table's columns: (key, header, format of value and interval)
COLUMNS = (
    ("return_0", "return at update 0", "{:.2f}"),
    ("return_k", "return after K", "{:.2f}"),
    ("return_per_1k", "return per 1,000 steps after K", "{:.2f}"),
    ("gain_k", "gain over K", "{:+.2f}"),
    ("probe_inner_1", "probe gain k=1 (inner)", "{:+.2f}"),
    ("probe_inner_3", "probe gain k=3 (inner)", "{:+.2f}"),
    ("probe_finetune_1", "probe gain k=1 (fine-tuning)", "{:+.2f}"),
    ("probe_finetune_3", "probe gain k=3 (fine-tuning)", "{:+.2f}"),
    ("within_d", "updates within d", "{:.0%}"),
    ("all_within_2d", "runs all within 2d", "{:.0%}"),
    ("worst_d", "worst update, median (d)", "{:.1f}"),
    ("incurred", "cost incurred 0..K", "{:.0f}"),
)
DIFF_KEYS = ("return_0", "return_k", "gain_k", "probe_inner_1", "probe_finetune_1", "incurred")


def _cell(fmt: str, st: dict) -> str:
    if not math.isfinite(st["value"]):
        return "-"
    if not math.isfinite(st["lo"]):
        return fmt.format(st["value"])
    return f"{fmt.format(st['value'])} [{fmt.format(st['lo'])}, {fmt.format(st['hi'])}]"


def family_tables(values: dict[str, dict], families: dict[str, list[str]]) -> list[str]:
    """Markdown: one row per family with two or more members (and its members' count), then
    every pair's differences. values: init label -> task -> key -> value; families: family ->
    its init labels."""
    fams = {f: [m for m in ms if m in values] for f, ms in families.items()}
    fams = {f: ms for f, ms in fams.items() if len(ms) >= 2}
    if not fams:
        return []
    cols = [
        c
        for c in COLUMNS
        if any(_matrix({m: values[m] for m in ms}, c[0])[0] for ms in fams.values())
    ]
    lines = [
        "## Families: meta-training seeds x tasks",
        "",
        "95% intervals from a two-level bootstrap (the members, i.e. meta-training seeds, then"
        " the tasks); a run's worst update is summarised by the median over runs, every other"
        " figure by the mean.",
        "",
        "| family (members) | " + " | ".join(h for _, h, _ in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for f, ms in fams.items():
        members = {m: values[m] for m in ms}
        cells = [_cell(fmt, family_interval(members, k)) for k, _, fmt in cols]
        lines.append(f"| {f} ({len(ms)}) | " + " | ".join(cells) + " |")
    lines.append("")
    names = list(fams)
    if len(names) >= 2:
        diff_cols = [c for c in cols if c[0] in DIFF_KEYS]
        lines += [
            "| difference | " + " | ".join(h for _, h, _ in diff_cols) + " |",
            "|---|" + "---|" * len(diff_cols),
        ]
        for i, a in enumerate(names):
            for b in names[i + 1 :]:
                ma, mb = ({m: values[m] for m in fams[x]} for x in (a, b))
                cells = [
                    _cell(
                        fmt.replace("{:", "{:+") if "+" not in fmt else fmt,
                        family_difference(ma, mb, k),
                    )
                    for k, _, fmt in diff_cols
                ]
                lines.append(f"| {a} - {b} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


# The lever table's columns: a lever's own figures, then its differences from its baseline
LEVER_COLUMNS = (
    ("probe_inner_1", "probe gain k=1 (inner)", "{:+.2f}"),
    ("probe_inner_3", "probe gain k=3 (inner)", "{:+.2f}"),
    ("probe_finetune_3", "probe gain k=3 (fine-tuning)", "{:+.2f}"),
    ("return_0", "return at update 0", "{:.2f}"),
    ("return_k", "return after K", "{:.2f}"),
    ("within_d", "updates within d", "{:.0%}"),
    ("all_within_2d", "runs all within 2d", "{:.0%}"),
    ("worst_d", "worst update, median (d)", "{:.1f}"),
    ("incurred", "cost incurred 0..K", "{:.0f}"),
)
# (the inner rule is each init's own meta-training inner loop, so a lever that changes it is
# probed by another rule than its baseline; the fine-tuning rule is the same for both)
LEVER_DIFFS = (
    ("probe_finetune_3", "minus baseline: probe k=3 (fine-tuning)", "{:+.2f}"),
    ("return_0", "minus baseline: return at update 0", "{:+.2f}"),
    ("return_k", "minus baseline: return after K", "{:+.2f}"),
    ("incurred", "minus baseline: cost incurred", "{:+.0f}"),
)


def lever_table(values: dict[str, dict], pairs: list[tuple[str, str]]) -> list[str]:
    """Markdown: one row per lever (one initialisation, i.e. one meta-training seed) with its
    figures over tasks (95% intervals by resampling tasks) and its differences from its
    baseline, the same recipe and seed without the lever (paired by task). values: init label
    -> task -> key -> value (the baselines' labels included); pairs: (lever, baseline)."""
    pairs = [(a, b) for a, b in pairs if a in values]
    if not pairs:
        return []
    cols = [c for c in LEVER_COLUMNS if any(_matrix({a: values[a]}, c[0])[0] for a, _ in pairs)]
    diffs = [c for c in LEVER_DIFFS if any(_matrix({a: values[a]}, c[0])[0] for a, _ in pairs)]
    lines = [
        "| lever | baseline | tasks | " + " | ".join(h for _, h, _ in cols + diffs) + " |",
        "|---|---|---|" + "---|" * (len(cols) + len(diffs)),
    ]
    for a, b in pairs:
        own = {a: values[a]}
        tasks = len(_matrix(own, "return_k")[0])
        cells = [_cell(fmt, family_interval(own, k)) for k, _, fmt in cols]
        if b in values:
            cells += [_cell(fmt, family_difference(own, {b: values[b]}, k)) for k, _, fmt in diffs]
        else:
            cells += ["-"] * len(diffs)
        lines.append(f"| {a} | {b.rsplit('/', 1)[-1]} | {tasks} | " + " | ".join(cells) + " |")
    return lines
