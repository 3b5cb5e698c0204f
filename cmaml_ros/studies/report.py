"""A study's report: its tables and verdicts as markdown (REPORT.md) and its figures, made
from the run directory's rows (or an export's gzipped copies). The statistics are `stats.py`'s;
how targets are judged is in `study.py`'s docstring."""

from __future__ import annotations

import csv
import gzip
import math
from pathlib import Path

import numpy as np

from cmaml_ros.studies import stats as fstats
from cmaml_ros.studies.jobs import bench_report, run_dir, train_report
from cmaml_ros.studies.study import (
    Study,
    StudyError,
    Target,
    init_cost_limit,
    init_profile,
    load_study,
)


def study_rows(out: Path, study: Study) -> list[dict]:
    """The fine-tuning rows of the inits of `study` that have run (in `out`)."""
    # matplotlib and MuJoCo and torch load only when this runs (the module imports without them)
    from cmaml_ros.studies.plots import read_finetune

    present = []
    for s in study.inits:
        for name in ("finetune.csv", "finetune.csv.gz"):
            if (out / s.key / "finetune" / name).exists():
                present.append(out / s.key / "finetune" / name)
                break
    return read_finetune(present) if present else []


def _spent_rows(rows: list[dict]) -> list[dict]:
    """Rows whose `spent` is the cost the run incurred over every env step of rollouts
    0..step (read_finetune's `incurred`; NaN where a row cannot say)."""
    out = []
    for _init, runs in fstats.runs_by_init(rows).items():
        for run in runs.values():
            total = 0.0
            for s in sorted(run):
                total += run[s].get("incurred", math.nan)
                out.append({**run[s], "spent": total})
    return out


def _meta_rows(path: Path) -> list[dict]:
    """A meta-training's metrics.csv (or the .gz an export made of it) as floats, [] when
    absent; '' (a column an older run did not write) reads as nan, as in cmaml.read_rows
    (which reads no .gz, and imports torch)."""
    if not path.exists() and Path(f"{path}.gz").exists():
        path = Path(f"{path}.gz")
    if not path.exists():
        return []
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as f:
        return [
            {k: float(v) if v not in ("", None) else math.nan for k, v in r.items()}
            for r in csv.DictReader(f)
        ]


def _meta_second_half(rows: list[dict]) -> dict | None:
    """The mean episode cost (meta and adapted) over the second half of a meta-training's
    rows (`_meta_rows`), with its bootstrap interval; None with fewer than two rows."""
    if len(rows) < 2:
        return None
    half = rows[len(rows) // 2 :]
    vals = [
        r[k]
        for r in half
        for k in ("meta_cost", "adapted_cost")
        if not math.isnan(r.get(k, math.nan))
    ]
    if not vals:
        return None
    v = np.array(vals)
    rng = np.random.default_rng(0)
    boots = v[rng.integers(0, len(v), size=(fstats.N_BOOT, len(v)))].mean(1)
    lo, hi = np.quantile(boots, [0.025, 0.975])
    return {"value": float(v.mean()), "lo": float(lo), "hi": float(hi), "iterations": len(half)}


def judge(op: str, target: float, lo: float, hi: float) -> str:
    """met / missed / inconclusive, by the 95% interval [lo, hi]."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return "no interval"
    strict = op in (">", "<")
    if op in (">=", ">"):
        if lo > target or (lo == target and not strict):
            return "met"
        return "missed" if hi < target or (hi == target and strict) else "inconclusive"
    if hi < target or (hi == target and not strict):
        return "met"
    return "missed" if lo > target or (lo == target and strict) else "inconclusive"


def evaluate_target(t: Target, study: Study, out: Path, rows, safety, fstat) -> list[dict]:
    """One row per comparison: value, interval and verdict."""
    spec = next(s for s in study.inits if s.label == t.init)
    d = init_cost_limit(study, spec)
    results = []

    def add(label, value, lo, hi):
        results.append(
            {
                "target": f"{t.init}: {label} {t.op} {t.value:g}",
                "value": value,
                "lo": lo,
                "hi": hi,
                "verdict": judge(t.op, t.value, lo, hi),
                "note": t.note,
            }
        )

    if t.stat in fstats.PER_RUN_KEYS:
        st = safety.get(t.init)
        if st is None:
            add(t.stat, math.nan, math.nan, math.nan)
        else:
            add(t.stat, st[t.stat], st[f"{t.stat}_lo"], st[f"{t.stat}_hi"])
    elif t.stat in ("return_after_k", "cost_after_k", "spent"):
        st = fstat.get(t.init)
        key = {"return_after_k": "return", "cost_after_k": "cost", "spent": "spent"}[t.stat]
        if st is None:
            add(t.stat, math.nan, math.nan, math.nan)
        else:
            add(t.stat, st[f"{key}_mean"][-1], st[f"{key}_lo"][-1], st[f"{key}_hi"][-1])
    elif t.stat in ("return_vs", "spent_vs"):
        key = "return" if t.stat == "return_vs" else "spent"
        src = rows if key == "return" else _spent_rows(rows)
        others = [s.label for s in study.inits if s.label != t.init] if t.vs == "each" else [t.vs]
        for other in others:
            diff = fstats.paired_difference(src, t.init, other, study.steps, key=key)
            add(f"{key} minus {other}'s", diff["mean"], diff["lo"], diff["hi"])
    elif t.stat == "meta_cost_second_half":
        m = _meta_second_half(_meta_rows(out / spec.key / "meta" / "metrics.csv"))
        label = f"meta-training cost, second half (d = {d:g})"
        if m is None:
            add(label, math.nan, math.nan, math.nan)
        else:
            add(label, m["value"], m["lo"], m["hi"])
    return results


def study_report(study: Study, out: str | Path, figures: bool = True, write: bool = True) -> str:
    """The study's tables and verdicts as markdown (also written to OUT/REPORT.md unless
    `write` is false), and its figures (OUT/finetune.png, OUT/finetune_runs.png,
    OUT/meta_training.png where an init meta-trains, OUT/train.png) when `figures` is true."""
    out = Path(out)
    rows = study_rows(out, study)
    ran = any(
        (run_dir(out, j, seed) / "metrics.csv").exists()
        or (run_dir(out, j, seed) / "metrics.csv.gz").exists()
        for j in study.train
        for seed in j.seeds
    ) or any((out / j.key / "bench.txt").exists() for j in study.bench)
    if not rows and not ran:
        raise StudyError(f"{out} holds no results of study {study.name!r} yet")
    lines = [f"# Study {study.name}", ""]
    if study.question:
        lines += [study.question, ""]
    if not rows:  # (with fine-tuning results, its line below names the file's hash)
        lines += [f"Study file sha256 {study.sha256[:12]}.", ""]
    if rows:
        lines += _finetune_report(study, out, rows, figures)
    elif study.inits:
        lines += ["No fine-tuning results yet.", ""]
    lines += train_report(study.train, out, figures)
    lines += bench_report(study.bench, out)
    text = "\n".join(lines)
    if write:
        (out / "REPORT.md").write_text(text)
    return text


def _reproduction(study: Study, out: Path, rows: list[dict]) -> list[str]:
    """How many of this study's fine-tuning rows equal, in every column, the row of the same
    (initialisation, task, seed, step) in the study it reproduces."""
    root = Path(__file__).resolve().parents[2]
    other = root / study.reproduces
    try:
        theirs = study_rows(other, load_study(other / "study.yaml"))
    except (StudyError, OSError) as e:
        return [f"## Reproduces {study.reproduces}", "", f"Cannot read it: {e}", ""]

    def key(r):
        return (r["init"], r["task"], r["seed"], r["step"])

    def cell_same(x, y):
        if isinstance(x, np.ndarray):
            return np.array_equal(x, y)
        # NaN: a column neither logged (rows from before it existed)
        return x == y or (isinstance(x, float) and isinstance(y, float) and x != x and y != y)

    def same(a, b):
        return b is not None and a.keys() == b.keys() and all(cell_same(a[k], b[k]) for k in a)

    index = {key(r): r for r in theirs}
    lines = [
        f"## Reproduces {study.reproduces}",
        "",
        "| initialisation | rows | equal in every column | absent there |",
        "|---|---|---|---|",
    ]
    for init in dict.fromkeys(r["init"] for r in rows):
        mine = [r for r in rows if r["init"] == init]
        equal = sum(same(r, index.get(key(r))) for r in mine)
        absent = sum(key(r) not in index for r in mine)
        lines.append(f"| {init} | {len(mine)} | {equal} | {absent} |")
    return [*lines, ""]


PER_TASK_MAX = 4  # a study of this few tasks (e.g. the paper's two rollouts) shows each one


def _per_task_table(rows: list[dict], k: int) -> list[str]:
    """Each task's rollout cost and return at a few steps, the mean over its seeds, for a
    study of at most PER_TASK_MAX tasks."""
    tasks = sorted({r["task"] for r in rows})
    if len(tasks) > PER_TASK_MAX:
        return []
    steps = sorted({0, 1, min(5, k), min(10, k), k})
    cell = {}
    for r in rows:
        cell.setdefault((r["task"], r["init"], r["step"]), []).append(r)
    inits = list(dict.fromkeys(r["init"] for r in rows))
    head = " | ".join(f"cost {s}" for s in steps)
    lines = [
        "## Per task (mean over seeds)",
        "",
        f"| task | initialisation | seeds | {head} | return 0 | return {k} |",
        "|---|---|---|" + "---|" * (len(steps) + 2),
    ]
    for t in tasks:
        for i in inits:
            at = {s: cell.get((t, i, s), []) for s in steps}
            if not at[0]:
                continue
            costs = " | ".join(
                f"{np.mean([r['cost'] for r in at[s]]):.1f}" if at[s] else "-" for s in steps
            )
            ret = [np.mean([r["return"] for r in at[s]]) if at[s] else math.nan for s in (0, k)]
            lines.append(f"| {t} | {i} | {len(at[0])} | {costs} | {ret[0]:.2f} | {ret[1]:.2f} |")
    return [*lines, ""]


def _filter_table(rows: list[dict]) -> list[str]:
    """Where a safety filter ran (rows that log interventions, some of them non-zero): per
    init, the interventions per run over rollouts 0..K and the share of runs with one."""
    logged = [r for r in rows if math.isfinite(r.get("interventions", math.nan))]
    if not logged or not any(r["interventions"] for r in logged):
        return []
    lines = [
        "## Safety filter: interventions",
        "",
        "| initialisation | runs | interventions per run, 0..K [95% CI] | runs with one |",
        "|---|---|---|---|",
    ]
    rng = np.random.default_rng(0)
    for init, runs in sorted(fstats.runs_by_init(logged).items()):
        per_task: dict[int, list[float]] = {}
        for (task, _seed), by_step in runs.items():
            per_task.setdefault(task, []).append(sum(r["interventions"] for r in by_step.values()))
        v = np.array([np.mean(x) for x in per_task.values()])
        every = [x for xs in per_task.values() for x in xs]
        if len(v) >= 2:
            boots = v[rng.integers(0, len(v), size=(2000, len(v)))].mean(axis=1)
            lo, hi = np.quantile(boots, [0.025, 0.975])
            cell = f"{v.mean():.1f} [{lo:.1f}, {hi:.1f}]"
        else:
            cell = f"{v.mean():.1f}"
        share = np.mean([x > 0 for x in every])
        lines.append(f"| {init} | {len(every)} | {cell} | {100 * share:.0f}% |")
    return [*lines, ""]


def _probe_rows(study: Study, out: Path) -> list[dict]:
    # torch and MuJoCo load only when this runs (the module imports without them)
    from cmaml_ros.meta.probe import read_probe

    rows = []
    for spec in study.inits:
        for name in ("probe.csv", "probe.csv.gz"):
            if (out / spec.key / "probe" / name).exists():
                rows += read_probe(out / spec.key / "probe" / name)
                break
    return rows


def _probe_and_family_report(study: Study, out: Path, rows: list[dict], d: float) -> list[str]:
    """The adaptability probe per init (where probed), then the family table (inits that
    name a family: meta-training seeds x tasks)."""
    # torch and MuJoCo load only when this runs (the module imports without them)
    from cmaml_ros.meta.probe import gain_stats, probe_table
    from cmaml_ros.studies import family as ffamily

    lines = []
    prows = _probe_rows(study, out)
    if prows:
        steps = sorted({r["step"] for r in prows})
        lines += [
            "## Adaptability probe",
            "",
            f"The return gain and cost change after k = 1..{max(steps)} adaptation steps from "
            "each initialisation (meta/probe.py): `inner` the meta-training inner loop, "
            "`finetune` the fine-tuning rule; a task's probe seeds averaged, 95% intervals over "
            "tasks.",
            "",
            *probe_table(gain_stats(prows)),
        ]
    families: dict[str, list[str]] = {}
    for spec in study.inits:
        if spec.family:
            families.setdefault(spec.family, []).append(spec.label)
    if families:
        rollout = init_profile(study, study.inits[0]).steps_per_rollout
        values = ffamily.per_task_values(rows, d, rollout)
        ffamily.add_probe_values(values, prows)
        lines += ffamily.family_tables(values, families)
    return lines


def _random_label(study: Study) -> str:
    """The label of the study's random initialisation: the init that names no
    initialisation, no meta-training and none to copy ("random" when there is none)."""
    for i in study.inits:
        if not (i.init or i.meta_train or i.meta_seed or i.meta_from):
            return i.label
    return "random"


def _finetune_report(study: Study, out: Path, rows: list[dict], figures: bool) -> list[str]:
    d = study.cost_limit if study.cost_limit is not None else init_cost_limit(study, study.inits[0])
    fstat = fstats.finetune_stats(rows, d)
    safety = fstats.per_run_safety(rows, d)
    lines = []
    tasks = study.tasks if isinstance(study.tasks, str) else f"{len(study.tasks)} listed tasks"
    lines += [
        f"Study file sha256 {study.sha256[:12]}; profile {study.profile}; tasks: {tasks}; "
        f"K = {study.steps}; {study.seeds} seed(s) per task; d = {d:g}.",
        "",
        "## Per run",
        "",
        fstats.per_run_table(safety, d),
        "## Where the rollouts above d come from",
        "",
        fstats.spike_table(fstats.spike_sources(rows, d)),
        "## Means over tasks",
        "",
        fstats.summary_table(fstat, d, rows, random=_random_label(study)),
    ]
    lines += _per_task_table(rows, study.steps)
    lines += _filter_table(rows)
    lines += _probe_and_family_report(study, out, rows, d)
    if study.reproduces:
        lines += _reproduction(study, out, rows)
    # each meta-training's rows, read once for the table and the figure
    meta_runs = {
        spec.label: m
        for spec in study.inits
        if (m := _meta_rows(out / spec.key / "meta" / "metrics.csv"))
    }
    meta = []
    for spec in study.inits:
        m = _meta_second_half(meta_runs.get(spec.label, []))
        if m is not None:
            meta.append(
                f"| {spec.label} | {m['value']:.1f} ({m['value'] / d:.2f} d) "
                f"[{m['lo']:.1f}, {m['hi']:.1f}] | {m['iterations']} |"
            )
    if meta:
        lines += [
            "## Meta-training rollouts, second half",
            "",
            "| initialisation | mean episode cost (meta and adapted) [95% CI] | iterations |",
            "|---|---|---|",
            *meta,
            "",
        ]
    if study.targets:
        lines += [
            "## Targets (judged by the 95% interval)",
            "",
            "| target | value | 95% CI | verdict |",
            "|---|---|---|---|",
        ]
        for t in study.targets:
            for r in evaluate_target(t, study, out, rows, safety, fstat):
                lines.append(
                    f"| {r['target']} | {r['value']:.3g} | [{r['lo']:.3g}, {r['hi']:.3g}] "
                    f"| {r['verdict']} |"
                )
        lines.append("")
    if figures:
        # matplotlib and MuJoCo and torch load only when this runs (the module imports without them)
        from cmaml_ros.studies.plots import plot_finetune, plot_meta_training, plot_per_run

        plot_finetune(rows, d, out / "finetune.png", f"study {study.name}")
        plot_per_run(rows, d, out / "finetune_runs.png", f"study {study.name}: per run")
        lines += ["![means](finetune.png)", "", "![per run](finetune_runs.png)", ""]
        if meta_runs:  # the meta-trainings' cost per iteration (the eta ablation's figure)
            plot_meta_training(meta_runs, d, out / "meta_training.png")
            lines += ["![meta-training](meta_training.png)", ""]
    return lines
