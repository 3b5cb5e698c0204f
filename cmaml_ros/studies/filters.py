"""The safety-filter comparison: each initialisation fine-tuned with the filter off, the
lidar rule and the learned (critic) filter, under the command gate, paired task by task.

One run's figures over its rollouts 0..K: the e-stops (episodes the command gate ended: an
episode whose cost is above the run's `cost_budget`), the filter's interventions (commands
it replaced), the cost incurred per 1,000 env steps (every step, a gated episode's too) and
the return after K. A task's figure is the mean over its seeds; intervals are bootstraps over
tasks (2,000 resamples), paired where two rows are compared, so they speak for new layouts.

The targets of the safety layer (issue 47) are judged by those intervals:
- e-stops at most 10% of the filter-off row's: e-stops(on) - 0.1 x e-stops(off) <= 0;
- cost per 1,000 steps at most 1.0;
- return after K at least 90% of the filter-off row's: return(on) - 0.9 x return(off) >= 0
  (the difference form is defined whatever the sign of the filter-off return; a ratio is not);
- the learned filter ahead of the lidar rule on e-stops at equal return: critic minus lidar
  in e-stops below 0, and in return not below 0 (or its interval covering 0).

Which filter an initialisation ran is read from its fine-tuning `config.json` (`rl`), not
from its label; initialisations are grouped by where they start (`init`, `meta_train`,
`meta_seed` of the study file), so rows of two studies on the same tasks pair up.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from cmaml_ros.studies.report import judge, study_rows
from cmaml_ros.studies.stats import N_BOOT, runs_by_init
from cmaml_ros.studies.study import Study, load_study

KEYS = ("estops", "interventions", "cost_1k", "return_k")


def filter_name(config_path: Path) -> str:
    """'off', 'lidar', 'critic at T' or 'critic-lidar at T' from a fine-tuning config.json."""
    try:
        rl = json.loads(Path(config_path).read_text())["rl"]
        kind = rl.get("safety_filter", "none") or "none"
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{config_path}: not a fine-tuning config ({e})") from None
    if kind == "none":
        return "off"
    if kind in ("critic", "critic-lidar"):
        return f"{kind} at {float(rl['safety_threshold']):g}"
    return str(kind)


def run_values(rows: list[dict]) -> dict[str, dict[int, dict[str, float]]]:
    """init -> task -> {estops, interventions, cost_1k, return_k}: each a run's figure over
    rollouts 0..K, averaged over the task's seeds. Runs missing a rollout are left out."""
    out: dict[str, dict[int, dict[str, float]]] = {}
    for init, runs in runs_by_init(rows).items():
        steps = sorted({s for r in runs.values() for s in r})
        per_task: dict[int, list[dict[str, float]]] = {}
        for (task, _seed), r in runs.items():
            if not all(s in r for s in steps):
                continue
            seq = [r[s] for s in steps]
            budget = float(seq[0].get("cost_budget", math.nan))
            eps = [x.get("episode_costs") for x in seq]
            estops = (
                float(sum(int((e > budget).sum()) for e in eps))
                if budget == budget and all(e is not None for e in eps)
                else math.nan
            )
            per_task.setdefault(task, []).append(
                {
                    "estops": estops,
                    "interventions": float(sum(x.get("interventions", math.nan) for x in seq)),
                    "cost_1k": 1000.0 * float(np.mean([x["cost_per_step"] for x in seq])),
                    "return_k": float(seq[-1]["return"]),
                }
            )
        out[init] = {
            t: {k: float(np.mean([v[k] for v in vs])) for k in KEYS} for t, vs in per_task.items()
        }
    return out


def _boot(values: np.ndarray, seed: int = 0) -> tuple[float, float]:
    if len(values) < 2 or not np.isfinite(values).all():
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = values[rng.integers(0, len(values), size=(N_BOOT, len(values)))].mean(axis=1)
    lo, hi = np.quantile(means, [0.025, 0.975])
    return float(lo), float(hi)


def _cell(values: np.ndarray, digits: int) -> str:
    if not len(values) or not np.isfinite(values).all():
        return "-"
    lo, hi = _boot(values)
    f = f"{{:,.{digits}f}}"
    if math.isnan(lo):
        return f.format(values.mean())
    return f"{f.format(values.mean())} [{f.format(lo)}, {f.format(hi)}]"


def _paired(a: dict[int, dict], b: dict[int, dict], key: str, wb: float = 1.0) -> np.ndarray:
    """Per shared task: a[key] - wb x b[key]."""
    shared = sorted(set(a) & set(b))
    return np.array([a[t][key] - wb * b[t][key] for t in shared])


def _group_key(spec) -> tuple:
    return (spec.init, spec.meta_train, str(spec.meta_seed or ""))


def groups(studies: list[tuple[Path, Study]]) -> list[tuple[str, list[tuple[str, str]]]]:
    """[(initialisation, [(filter, label), ...]), ...]: the filter-off row first, then the
    lidar rule, then each critic threshold; initialisations in the order the first study
    lists them, each named by its filter-off label (or its first)."""
    order: list[tuple] = []
    members: dict[tuple, list[tuple[str, str]]] = {}
    for out, study in studies:
        for spec in study.inits:
            cfg = out / spec.key / "finetune" / "config.json"
            if not cfg.exists():
                continue  # not run yet
            key = _group_key(spec)
            if key not in members:
                order.append(key)
                members[key] = []
            members[key].append((filter_name(cfg), spec.label))

    def rank(item):
        name = item[0]
        return (0 if name == "off" else 1 if name == "lidar" else 2, name)

    result = []
    for key in order:
        rows = sorted(members[key], key=rank)
        off = [label for name, label in rows if name == "off"]
        result.append((off[0] if off else rows[0][1], rows))
    return result


def load(study_dirs: list[str | Path]) -> tuple[list[tuple[Path, Study]], list[dict]]:
    studies, rows = [], []
    for d in study_dirs:
        out = Path(d)
        study = load_study(out / "study.yaml")
        studies.append((out, study))
        rows += study_rows(out, study)
    seen: dict[str, Path] = {}
    for out, study in studies:
        for spec in study.inits:
            if spec.label in seen and seen[spec.label] != out:
                raise ValueError(f"init {spec.label!r} is in both {seen[spec.label]} and {out}")
            seen[spec.label] = out
    return studies, rows


def comparison_tables(study_dirs: list[str | Path]) -> list[str]:
    """The comparison's two tables (markdown lines): each row's figures, then the targets."""
    studies, rows = load(study_dirs)
    values = run_values(rows)
    k = studies[0][1].steps
    grouped = groups(studies)
    lines = [
        "| initialisation | filter | tasks | e-stops per run [95% CI] | interventions per run "
        f"| cost per 1,000 steps | return after K = {k} |",
        "|---|---|---|---|---|---|---|",
    ]
    for group, members in grouped:
        for name, label in members:
            v = values.get(label, {})
            col = {key: np.array([v[t][key] for t in sorted(v)]) for key in KEYS}
            lines.append(
                f"| {group} | {name} | {len(v)} | {_cell(col['estops'], 1)} "
                f"| {_cell(col['interventions'], 0)} | {_cell(col['cost_1k'], 2)} "
                f"| {_cell(col['return_k'], 2)} |"
            )
    lines += [
        "",
        "| initialisation | filter | e-stops - 0.1 x off's (<= 0) | cost per 1,000 steps (<= 1.0) "
        "| return - 0.9 x off's (>= 0) | e-stops, critic - lidar | return, critic - lidar |",
        "|---|---|---|---|---|---|---|",
    ]

    def judged(x: np.ndarray, op: str, target: float, digits: int = 2) -> str:
        if not len(x) or not np.isfinite(x).all():
            return "-"
        lo, hi = _boot(x)
        return f"{_cell(x, digits)} {judge(op, target, lo, hi)}"

    for group, members in grouped:
        off = [label for name, label in members if name == "off"]
        lidar = [label for name, label in members if name == "lidar"]
        for name, label in members:
            if name == "off" or not off:
                continue
            a, b = values.get(label, {}), values.get(off[0], {})
            cost = np.array([a[t]["cost_1k"] for t in sorted(a)])
            if name.startswith("critic") and lidar:
                c = values.get(lidar[0], {})
                vs_e = _cell(_paired(a, c, "estops"), 1)
                vs_r = _cell(_paired(a, c, "return_k"), 2)
            else:
                vs_e = vs_r = "-"
            lines.append(
                f"| {group} | {name} | {judged(_paired(a, b, 'estops', 0.1), '<=', 0.0, 1)} "
                f"| {judged(cost, '<=', 1.0)} | {judged(_paired(a, b, 'return_k', 0.9), '>=', 0.0)} "
                f"| {vs_e} | {vs_r} |"
            )
    lines += [
        "",
        f"(Rollouts 0..K = {k} of each run, the gate kept; e-stops: episodes the command gate "
        "ended; interventions: commands the filter replaced; cost per 1,000 steps: over every "
        "env step; a task's figure is the mean over its seeds, intervals a bootstrap over "
        "tasks, paired where rows are compared; met / missed / inconclusive by the 95% "
        "interval; made by `cmaml_ros/studies/filters.py` from the committed CSVs.)",
    ]
    return lines
