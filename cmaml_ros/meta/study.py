"""Studies as data: a YAML file names a question, the settings, the initialisations, the task
set, the seeds and the targets; `run_study` makes every output and `study_report` every table
and verdict from them.

A study file (`results/<study>/study.yaml`):

    name: protocol-validation
    question: Which fine-tuning rule keeps every update near d on the validation tasks?
    profile: safe-quick            # the base profile
    set: {finetune_seeds: 1}       # profile overrides for every initialisation
    env: {MKL_CBWR: AVX2}          # environment pinned for the whole run (reproducibility.md)
    tasks: validation              # a task set (env/tasks.py) or a list of ids
    steps: 20                      # K
    seeds: 1
    cost_limit: 5.0                # d (default: the profile's)
    inits:
      cmaml-trpo-lag: {meta_train: cmaml-trpo-lag}          # meta-trained here
      cmaml-other-rule: {meta_from: cmaml-trpo-lag, set: {...}}  # the same init, another rule
      shipped: {init: cmaml_ros/models/cmaml-trpo-lag-protocol}  # a given initialisation
      random: {}                                            # a random initialisation
      pretrain: {meta_train: pretrain-trpo-lag, set: {finetune_lambda: reset}}
      again: {meta_train: cmaml-trpo-lag, meta_seed: results/x/cmaml/meta}  # made elsewhere
    targets:
      - {init: cmaml-trpo-lag, stat: frac_updates_within_d, op: ">=", value: 0.95}
      - {init: cmaml-trpo-lag, stat: return_vs, vs: random, op: ">", value: 0}

Each init may carry its own `set` (on top of the study's), `algo` (the fine-tuning
optimiser), `cost_limit` and `name` (the CSV's init column; default: its key). Outputs go
to `OUT/<init>/meta` (meta-training) and `OUT/<init>/finetune/finetune.csv` (each its own
run directory: a fresh fine-tuning run clears only its own); both resume. `OUT/STAMP.json`
records the commit, the study file's sha256 and the machine.

Targets are judged by their 95% interval, never the point estimate: ">=" / ">" is met when
the interval's lower end clears the value, missed when its upper end does not reach it, and
inconclusive between; "<=" / "<" mirror that.
Statistics: every key of `stats.PER_RUN_KEYS`; `return_after_k`, `cost_after_k`,
`spent` (mean over tasks, with its interval); `return_vs` / `spent_vs` (the paired
difference against the init named by `vs`, over shared tasks); `meta_cost_second_half`
(the mean episode cost of the meta-training rollouts, meta and adapted, over the second half
of the iterations; a bootstrap over iterations, which ignores their autocorrelation).
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from cmaml_ros.env import task_suite
from cmaml_ros.env.tasks import FRESH_SETS
from cmaml_ros.files import TooLarge, read_bounded
from cmaml_ros.meta import stats as fstats
from cmaml_ros.meta.profiles import Profile, load_profile, migrate_legacy
from cmaml_ros.meta.study_jobs import (
    BenchJob,
    JobError,
    TrainJob,
    bench_report,
    load_bench_jobs,
    load_train_jobs,
    run_bench_jobs,
    run_dir,
    run_train_jobs,
    train_report,
)
from cmaml_ros.meta.study_progress import pack_path, read_manifest
from cmaml_ros.meta.variants import META_ALGOS
from cmaml_ros.provenance import stamp
from cmaml_ros.rl.config import ALGOS, RLConfig

TOP_KEYS = {
    "name",
    "question",
    "profile",
    "set",
    "env",
    "tasks",
    "steps",
    "seeds",
    "cost_limit",
    "inits",
    "targets",
    "workers",
    "train",
    "bench",
    "reproduces",
}
INIT_KEYS = {"meta_train", "meta_seed", "meta_from", "init", "set", "algo", "cost_limit", "name"}
TARGET_KEYS = {"init", "stat", "op", "value", "vs", "note"}
OPS = {">=", ">", "<=", "<"}
EXTRA_STATS = {
    "return_after_k",
    "cost_after_k",
    "spent",
    "return_vs",
    "spent_vs",
    "meta_cost_second_half",
}
MAX_STUDY_BYTES = 1 << 20


class StudyError(ValueError):
    """A study file that cannot be run as written."""


@dataclass(frozen=True)
class InitSpec:
    key: str
    meta_train: str | None = None  # a meta-training algorithm to run here
    meta_seed: str | None = None  # ...or its finished run made elsewhere, copied in and checked
    meta_from: str | None = None  # or another init's meta-training (the same initialisation)
    init: str | None = None  # or a given initialisation (run directory / checkpoint)
    set: dict = field(default_factory=dict)
    algo: str = "trpo-lag"
    cost_limit: float | None = None
    name: str | None = None

    @property
    def label(self) -> str:
        return self.name or self.key


@dataclass(frozen=True)
class Target:
    init: str
    stat: str
    op: str
    value: float
    vs: str | None = None
    note: str = ""


@dataclass(frozen=True)
class Study:
    name: str
    question: str
    profile: str
    set: dict
    env: dict
    tasks: str | tuple[int, ...]
    steps: int
    seeds: int
    cost_limit: float | None
    inits: tuple[InitSpec, ...]
    targets: tuple[Target, ...]
    workers: int | None = None
    path: str = ""
    sha256: str = ""
    train: tuple[TrainJob, ...] = ()
    bench: tuple[BenchJob, ...] = ()
    reproduces: str | None = None  # a results folder whose rows this study's should equal

    @property
    def job_keys(self) -> list[str]:
        return [i.key for i in self.inits] + [j.key for j in self.train + self.bench]


def _need(ok: bool, path, what: str) -> None:
    if not ok:
        raise StudyError(f"study {path}: {what}")


def load_study(path: str | Path) -> Study:
    """Read and check a study file; every error names the file and the key."""
    path = Path(path)
    _need(path.is_file(), path, "no such file")
    try:
        raw_bytes = read_bounded(path, MAX_STUDY_BYTES, "study")
    except (TooLarge, OSError) as e:
        raise StudyError(str(e)) from None
    try:
        raw = yaml.safe_load(raw_bytes)
    except yaml.YAMLError as e:
        raise StudyError(f"study {path}: not valid YAML: {e}") from None
    _need(isinstance(raw, dict), path, "must be a mapping")
    unknown = sorted(set(raw) - TOP_KEYS)
    _need(not unknown, path, f"unknown keys {unknown}; valid: {sorted(TOP_KEYS)}")
    _need("name" in raw, path, "missing key 'name'")
    _need(
        any(raw.get(k) for k in ("inits", "train", "bench")),
        path,
        "no jobs: give inits (meta-training and fine-tuning), train or bench",
    )
    if raw.get("inits"):
        _need("profile" in raw, path, "missing key 'profile' (the inits' base profile)")
    try:
        train_jobs = load_train_jobs(raw.get("train"), path)
        bench_jobs = load_bench_jobs(raw.get("bench"), path)
    except JobError as e:
        raise StudyError(str(e)) from None
    name = raw["name"]
    _need(
        isinstance(name, str) and name.replace("-", "").replace("_", "").isalnum(),
        path,
        f"name must be letters, digits, - and _, got {name!r}",
    )
    sets = raw.get("set") or {}
    env = raw.get("env") or {}
    _need(isinstance(sets, dict), path, "set must be a mapping of profile fields")
    _need(
        isinstance(env, dict) and all(isinstance(v, str | int) for v in env.values()),
        path,
        "env must map names to strings",
    )
    tasks = raw.get("tasks", "heldout")
    if isinstance(tasks, list):
        _need(all(isinstance(t, int) for t in tasks) and tasks, path, "tasks: a list of ints")
        tasks = tuple(tasks)
    else:
        _need(isinstance(tasks, str), path, "tasks must be a task set name or a list of ids")
    steps, seeds = raw.get("steps", 20), raw.get("seeds", 1)
    for k, v in (("steps", steps), ("seeds", seeds)):
        _need(isinstance(v, int) and not isinstance(v, bool) and v >= 1, path, f"{k} >= 1")
    d = raw.get("cost_limit")
    _need(
        d is None or (isinstance(d, int | float) and math.isfinite(d) and d >= 0),
        path,
        "cost_limit must be a number >= 0",
    )
    if raw.get("inits"):
        try:
            load_profile(raw["profile"], **sets)
        except (ValueError, TypeError) as e:
            raise StudyError(f"study {path}: profile with set: {e}") from None
    inits_raw = raw.get("inits") or {}
    _need(isinstance(inits_raw, dict), path, "inits must be a mapping")
    inits = []
    for key, spec in inits_raw.items():
        spec = spec or {}
        _need(isinstance(spec, dict), path, f"init {key!r} must be a mapping")
        bad = sorted(set(spec) - INIT_KEYS)
        _need(not bad, path, f"init {key!r}: unknown keys {bad}; valid: {sorted(INIT_KEYS)}")
        sources = [k for k in ("meta_train", "meta_from", "init") if spec.get(k)]
        _need(
            len(sources) <= 1,
            path,
            f"init {key!r}: one of meta_train, meta_from, init, not {sources}",
        )
        if spec.get("meta_train"):
            _need(
                spec["meta_train"] in META_ALGOS,
                path,
                f"init {key!r}: meta_train must be one of {', '.join(META_ALGOS)}",
            )
        seed_dir = spec.get("meta_seed")
        if seed_dir is not None:
            _need(bool(spec.get("meta_train")), path, f"init {key!r}: meta_seed needs meta_train")
            found = seed_path(path, str(seed_dir))
            _need(
                (found / "summary.json").is_file() and (found / "init.safetensors").is_file(),
                path,
                f"init {key!r}: meta_seed {seed_dir} is no finished meta-training "
                "(summary.json and init.safetensors)",
            )
        algo = spec.get("algo", "trpo-lag")
        _need(algo in ALGOS, path, f"init {key!r}: algo must be one of {', '.join(ALGOS)}")
        own = spec.get("set") or {}
        _need(isinstance(own, dict), path, f"init {key!r}: set must be a mapping")
        try:
            load_profile(raw["profile"], **{**sets, **own})
        except (ValueError, TypeError) as e:
            raise StudyError(f"study {path}: init {key!r}: {e}") from None
        inits.append(
            InitSpec(
                key=str(key),
                meta_train=spec.get("meta_train"),
                meta_seed=spec.get("meta_seed"),
                meta_from=spec.get("meta_from"),
                init=spec.get("init"),
                set=own,
                algo=algo,
                cost_limit=spec.get("cost_limit"),
                name=spec.get("name"),
            )
        )
    labels = [i.label for i in inits]
    _need(len(set(labels)) == len(labels), path, f"init names must differ, got {labels}")
    keys = [i.key for i in inits] + [j.key for j in train_jobs + bench_jobs]
    dup = sorted({k for k in keys if keys.count(k) > 1})
    _need(not dup, path, f"job keys must differ across inits, train and bench: {dup}")
    trained = {i.key for i in inits if i.meta_train}
    for i in inits:
        _need(
            i.meta_from is None or i.meta_from in trained,
            path,
            f"init {i.key!r}: meta_from must name an init with meta_train ({sorted(trained)})",
        )
    targets = []
    for t in raw.get("targets") or []:
        _need(isinstance(t, dict), path, "each target must be a mapping")
        bad = sorted(set(t) - TARGET_KEYS)
        _need(not bad, path, f"target {t}: unknown keys {bad}")
        _need(t.get("init") in labels, path, f"target {t}: init must be one of {labels}")
        stat = t.get("stat")
        _need(
            stat in fstats.PER_RUN_KEYS or stat in EXTRA_STATS,
            path,
            f"target {t}: unknown stat {stat!r}",
        )
        _need(t.get("op") in OPS, path, f"target {t}: op must be one of {sorted(OPS)}")
        _need(isinstance(t.get("value"), int | float), path, f"target {t}: value must be a number")
        if stat in ("return_vs", "spent_vs"):
            vs = t.get("vs")
            _need(vs in labels or vs == "each", path, f"target {t}: vs must be an init or each")
        targets.append(
            Target(t["init"], stat, t["op"], float(t["value"]), t.get("vs"), t.get("note", ""))
        )
    workers = raw.get("workers")
    _need(workers is None or (isinstance(workers, int) and workers >= 1), path, "workers >= 1")
    reproduces = raw.get("reproduces")
    _need(
        reproduces is None or (isinstance(reproduces, str) and ".." not in Path(reproduces).parts),
        path,
        "reproduces must be a results folder (e.g. results/protocol-test)",
    )
    return Study(
        name=name,
        question=str(raw.get("question", "")),
        profile=raw.get("profile", ""),
        set=sets,
        env={k: str(v) for k, v in env.items()},
        tasks=tasks,
        steps=steps,
        seeds=seeds,
        cost_limit=None if d is None else float(d),
        inits=tuple(inits),
        targets=tuple(targets),
        workers=workers,
        path=str(path),
        sha256=hashlib.sha256(raw_bytes).hexdigest(),
        train=train_jobs,
        bench=bench_jobs,
        reproduces=reproduces,
    )


def seed_path(study_path: str | Path, given: str) -> Path:
    """A meta_seed as written: absolute, relative to the current directory, or else relative
    to the repository that holds the study file (results/<study>/study.yaml)."""
    p = Path(given)
    if p.is_absolute() or p.exists():
        return p
    study_path = Path(study_path).resolve()
    if study_path.parent.parent.name == "results":
        return study_path.parents[2] / p
    return p


def runs_test_tasks(study: Study) -> bool:
    """Whether a study fine-tunes on a fresh test set (`test`, `test2`, or any of their ids
    in a list): such a study must be frozen before it runs."""
    if isinstance(study.tasks, str):
        return study.tasks in FRESH_SETS
    suite = task_suite(load_profile(study.profile, **study.set).suite)
    return not suite.fresh_members.isdisjoint(study.tasks)


def require_frozen(study: Study) -> str:
    """The commit that freezes a study file: it must be tracked by git and unchanged there
    (the test set is run once, on a configuration committed before the run)."""
    path = Path(study.path).resolve()
    try:
        tracked = subprocess.run(
            ["git", "-C", str(path.parent), "ls-files", "--error-unmatch", path.name],
            capture_output=True,
            timeout=10,
        )
        clean = subprocess.run(
            ["git", "-C", str(path.parent), "diff", "--quiet", "HEAD", "--", path.name],
            capture_output=True,
            timeout=10,
        )
        head = subprocess.run(
            ["git", "-C", str(path.parent), "log", "-1", "--format=%H", "--", path.name],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError) as e:
        raise StudyError(
            f"study {study.path}: cannot ask git whether it is committed: {e}"
        ) from None
    if tracked.returncode != 0 or clean.returncode != 0 or not head:
        raise StudyError(
            f"study {study.path} runs the test set: commit it first, unchanged (its commit is "
            "the freeze the results are stamped with)"
        )
    return head


def env_mismatch(study: Study) -> dict:
    """The study's pinned environment variables that this process lacks (they must be set
    before torch loads its BLAS: the runner re-executes itself with them)."""
    return {k: v for k, v in study.env.items() if os.environ.get(k) != v}


def _profile(study: Study, spec: InitSpec):

    return load_profile(study.profile, **{**study.set, **spec.set})


def _cost_limit(study: Study, spec: InitSpec) -> float:
    if spec.cost_limit is not None:
        return float(spec.cost_limit)
    if study.cost_limit is not None:
        return study.cost_limit
    return float(_profile(study, spec).cost_limit)


# Profile keys that do not change what meta-training computes: fine-tuning's, and the
# worker count (runs are equal across worker counts on one machine: reproducibility.md).
_NOT_META = ("finetune_", "workers")


def with_defaults(recorded: dict) -> dict:
    """A profile as a meta-training recorded it, with every setting newer than the record at
    its default (a new field's default keeps the behaviour from before it)."""
    out = migrate_legacy(recorded)  # inner-loop keys recorded before `rl:` (profiles.py)
    for f in dataclasses.fields(Profile):
        if f.name not in out and f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.name not in out and f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def comparable(profile: dict) -> dict:
    """A profile's settings as a recorded or a loaded profile compare: legacy keys migrated,
    newer settings at their defaults, and rl as the full RLConfig it gives (an entry at its
    default is the same setting as no entry)."""
    out = with_defaults(profile)
    out["rl"] = {**RLConfig().to_dict(), **(out.get("rl") or {})}
    return out


def check_meta_matches(m: Path, spec: InitSpec, prof, d: float) -> None:
    """A meta-training directory already there (resumed, or copied in from an earlier study)
    must be the one this init asks for: its algorithm, d and every profile setting that
    meta-training reads. A mismatch is an error naming the settings, never a silent reuse."""
    try:
        cfg = json.loads((m / "config.json").read_text())
    except (OSError, ValueError) as e:
        raise StudyError(f"init {spec.key!r}: {m / 'config.json'} unreadable: {e}") from e
    want, there = comparable(prof.to_dict()), comparable(cfg.get("profile", {}))
    diff = [
        k
        for k in sorted(set(there) | set(want))
        if not k.startswith(_NOT_META)
        and json.dumps(there.get(k), sort_keys=True) != json.dumps(want.get(k), sort_keys=True)
    ]
    if cfg.get("algo") != spec.meta_train:
        diff.insert(0, f"algo ({cfg.get('algo')} there, {spec.meta_train} asked)")
    if cfg.get("cost_limit") != d:
        diff.insert(0, f"cost_limit ({cfg.get('cost_limit')} there, {d:g} asked)")
    if diff:
        raise StudyError(
            f"init {spec.key!r}: the meta-training in {m} differs from the study's in "
            + ", ".join(diff)
            + "; remove it to meta-train afresh"
        )


def run_study(
    study: Study,
    out: str | Path,
    workers: int | None = None,
    progress: bool = True,
    only: list[str] | None = None,
    meta_only: bool = False,
) -> Path:
    """Meta-train (where asked) and fine-tune every initialisation, then the train jobs and
    the benchmarks (study_jobs.py); resumes what exists. meta_only: the meta-training alone
    (fine-tuning later, e.g. once its rule is chosen)."""
    # MuJoCo and torch load only when this runs (the module imports without them)
    from cmaml_ros.meta.cmaml import meta_train
    from cmaml_ros.meta.finetune import finetune

    out = Path(out)
    frozen = require_frozen(study) if runs_test_tasks(study) else None
    out.mkdir(parents=True, exist_ok=True)
    stamp_path = out / "STAMP.json"
    runs = json.loads(stamp_path.read_text()).get("runs", []) if stamp_path.exists() else []
    runs.append(
        {**stamp(), "study_sha256": study.sha256, "env": study.env, "frozen_commit": frozen}
    )
    stamp_path.write_text(json.dumps({"study": study.name, "runs": runs}, indent=1) + "\n")
    workers = workers or study.workers
    for spec in study.inits:
        if only and spec.key not in only:
            continue
        prof = _profile(study, spec)
        d = _cost_limit(study, spec)
        src = spec.init or "random"
        if spec.meta_train:
            m = out / spec.key / "meta"
            summary = m / "summary.json"
            if spec.meta_seed and not m.exists():  # checked below as if it had run here
                shutil.copytree(seed_path(study.path, spec.meta_seed), m)
                if progress:
                    print(f"== {spec.key}: meta-training from {spec.meta_seed}", flush=True)
            finished = summary.exists() and json.loads(summary.read_text())["status"] == "finished"
            if finished or (m / "config.json").exists():
                check_meta_matches(m, spec, prof, d)
            if not finished:
                if progress:
                    print(f"== {spec.key}: meta-train {spec.meta_train}", flush=True)
                s = meta_train(
                    spec.meta_train,
                    prof,
                    m,
                    force=not (m / "checkpoint.json").exists(),
                    resume=(m / "checkpoint.json").exists(),
                    cost_limit=d,
                    workers=workers,
                    progress=progress,
                )
                if s["status"] != "finished":
                    raise KeyboardInterrupt  # interrupted: saved, resumes next time
            src = str(m)
        elif spec.meta_from:
            m = out / spec.meta_from / "meta"
            summary = m / "summary.json"
            if not (summary.exists() and json.loads(summary.read_text())["status"] == "finished"):
                if meta_only:
                    continue
                raise StudyError(f"init {spec.key!r}: {spec.meta_from}'s meta-training is not done")
            src = str(m)
        if meta_only:
            continue
        ft = out / spec.key / "finetune"  # its own run directory: never the meta one
        done = ft / ".done"
        if done.exists():
            continue
        if progress:
            print(f"== {spec.key}: finetune ({spec.algo}, d = {d:g})", flush=True)
        finetune(
            src,
            prof,
            ft,
            algo=spec.algo,
            tasks=list(study.tasks) if isinstance(study.tasks, tuple) else study.tasks,
            steps=study.steps,
            seeds=study.seeds,
            cost_limit=d,
            workers=workers,
            force=not (ft / "finetune.csv").exists(),
            resume=(ft / "finetune.csv").exists(),
            progress=progress,
            name=spec.label,
        )
        done.touch()
    if meta_only:
        return out
    try:
        run_train_jobs(study.train, out, workers or 1, progress=progress, only=only)
        run_bench_jobs(study.bench, out, progress=progress, only=only)
    except JobError as e:
        raise StudyError(str(e)) from None
    return out


# --- the report --------------------------------------------------------------------------


def _rows(out: Path, study: Study) -> list[dict]:
    # matplotlib and MuJoCo and torch load only when this runs (the module imports without them)
    from cmaml_ros.meta.plots import read_finetune

    present = []
    for s in study.inits:
        for name in ("finetune.csv", "finetune.csv.gz"):
            if (out / s.key / "finetune" / name).exists():
                present.append(out / s.key / "finetune" / name)
                break
    return read_finetune(present) if present else []


def _spent_rows(rows: list[dict]) -> list[dict]:
    """Rows whose `spent` is the run's cost summed over steps 0..step."""
    out = []
    for _init, runs in fstats.runs_by_init(rows).items():
        for run in runs.values():
            total = 0.0
            for s in sorted(run):
                total += run[s]["cost"]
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
    d = _cost_limit(study, spec)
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
    rows = _rows(out, study)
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


def restrict_study(study: Study, keys: list[str]) -> Study:
    """The study with only the jobs KEYS (inits, train or bench keys) and the targets of the
    inits kept; a target compared `vs: each` then meets only the inits kept."""
    bad = sorted(set(keys) - set(study.job_keys))
    if bad:
        raise StudyError(f"{bad} are not jobs of study {study.name} ({sorted(study.job_keys)})")
    kept = set(keys)
    inits = tuple(i for i in study.inits if i.key in kept)
    labels = {i.label for i in inits}  # targets name inits by label
    return dataclasses.replace(
        study,
        inits=inits,
        targets=tuple(
            t for t in study.targets if t.init in labels and t.vs in (None, "each", *labels)
        ),
        train=tuple(j for j in study.train if j.key in kept),
        bench=tuple(j for j in study.bench if j.key in kept),
    )


def _reproduction(study: Study, out: Path, rows: list[dict]) -> list[str]:
    """How many of this study's fine-tuning rows equal, in every column, the row of the same
    (initialisation, task, seed, step) in the study it reproduces."""
    root = Path(__file__).resolve().parents[2]
    other = root / study.reproduces
    try:
        theirs = _rows(other, load_study(other / "study.yaml"))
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


def _random_label(study: Study) -> str:
    """The label of the study's random initialisation: the init that names no
    initialisation, no meta-training and none to copy ("random" when there is none)."""
    for i in study.inits:
        if not (i.init or i.meta_train or i.meta_seed or i.meta_from):
            return i.label
    return "random"


def _finetune_report(study: Study, out: Path, rows: list[dict], figures: bool) -> list[str]:
    d = study.cost_limit if study.cost_limit is not None else _cost_limit(study, study.inits[0])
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
        from cmaml_ros.meta.plots import plot_finetune, plot_meta_training, plot_per_run

        plot_finetune(rows, d, out / "finetune.png", f"study {study.name}")
        plot_per_run(rows, d, out / "finetune_runs.png", f"study {study.name}: per run")
        lines += ["![means](finetune.png)", "", "![per run](finetune_runs.png)", ""]
        if meta_runs:  # the meta-trainings' cost per iteration (the eta ablation's figure)
            plot_meta_training(meta_runs, d, out / "meta_training.png")
            lines += ["![meta-training](meta_training.png)", ""]
    return lines


def _lines(path: Path) -> int:
    """Data rows of a CSV (or its .gz), 0 when absent."""
    for p, opener in ((path, open), (Path(f"{path}.gz"), gzip.open)):
        if p.exists():
            with opener(p, "rt", newline="") as f:
                return max(0, sum(1 for _ in f) - 1)
    return 0


def study_status(study: Study, out: str | Path) -> str:
    """What of a study's run directory is done: each init's meta-training iterations and
    fine-tuning rows, each training run's epochs, each benchmark (a run resumes from here)."""

    out = Path(out)
    lines = [f"study {study.name} in {out}:"]
    for spec in study.inits:
        prof = _profile(study, spec)
        parts = []
        if spec.meta_train:
            total = (
                prof.pretrain_epochs
                if spec.meta_train.startswith("pretrain-")
                else (prof.meta_iterations)
            )
            parts.append(f"meta-train {_lines(out / spec.key / 'meta' / 'metrics.csv')}/{total}")
        suite = task_suite(prof.suite)
        if isinstance(study.tasks, tuple):
            n_tasks = len(study.tasks)
        else:
            n_tasks = len(suite.task_set(study.tasks))
            n_tasks = min(n_tasks, prof.finetune_tasks) if prof.finetune_tasks else n_tasks
        rows = _lines(out / spec.key / "finetune" / "finetune.csv")
        total = n_tasks * study.seeds * (study.steps + 1)
        done = (out / spec.key / "finetune" / ".done").exists()
        parts.append(f"finetune {rows}/{total} rows" + (" (done)" if done else ""))
        lines.append(f"  {spec.key}: " + ", ".join(parts))
    for job in study.train:
        epochs = math.ceil(job.steps / job.config(job.seeds[0]).steps_per_epoch)
        cells = [
            f"seed {seed} {_lines(run_dir(out, job, seed) / 'metrics.csv')}/{epochs}"
            for seed in job.seeds
        ]
        lines.append(f"  {job.key} (train): epochs " + ", ".join(cells))
    for job in study.bench:
        state = "done" if (out / job.key / "bench.json").exists() else "not run"
        lines.append(f"  {job.key} (bench {job.what}): {state}")
    pack = pack_path(study)
    if pack.exists():
        m = read_manifest(pack)
        lines.append(
            f"  saved progress: {pack.name} beside the study file, {m.get('files')} files, "
            f"saved {m.get('saved')}"
            if m
            else f"  saved progress: {pack} (unreadable)"
        )
    return "\n".join(lines)


def study_dict(study: Study) -> dict:
    """The study as loaded (for the stamp and for tests)."""
    d = dataclasses.asdict(study)
    d["inits"] = [dataclasses.asdict(i) for i in study.inits]
    d["targets"] = [dataclasses.asdict(t) for t in study.targets]
    return d


def reexec_with_env(study: Study) -> None:
    """Replace this process by itself with the study's environment pinned (MKL reads
    MKL_CBWR when it loads, so it cannot be changed in a running process)."""
    env = {**os.environ, **study.env}
    os.execvpe(sys.executable, [sys.executable, "-m", "cmaml_ros.cli", *sys.argv[1:]], env)


_EXPORTED_INIT = (
    "finetune/finetune.csv",
    "finetune/config.json",
    "meta/metrics.csv",
    "meta/metrics.csv.gz",  # a meta-training copied in from an earlier study's export
    "meta/config.json",
    "meta/summary.json",
)


def run_relative(path, out: Path):
    """A path inside the run directory `out` as the run directory's own (e.g. `cmaml/meta`);
    any other as given (random, a repository path)."""
    if not isinstance(path, str):
        return path
    try:
        return str(Path(path).resolve().relative_to(Path(out).resolve()))
    except ValueError:
        return path


def export_study(study: Study, out: str | Path, dest: str | Path) -> Path:
    """Copy a study's results into `dest` (a results/<study>/ folder): every finetune.csv,
    meta-training and training metrics.csv gzip-compressed, the runs' configs and summaries,
    the benchmarks' JSON and tables, STAMP.json, and the report with its figures made there
    from the copies."""
    out, dest = Path(out), Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    wanted = [(spec.key, rel) for spec in study.inits for rel in _EXPORTED_INIT]
    for job in study.train:
        wanted.append((job.key, "JOB.json"))
        for seed in job.seeds:
            for rel in ("metrics.csv", "config.json", "summary.json"):
                wanted.append((job.key, f"seed{seed}/{rel}"))
    for job in study.bench:
        wanted += [(job.key, rel) for rel in ("JOB.json", "bench.json", "bench.txt")]
    for key, rel in wanted:
        src = out / key / rel
        if not src.exists():
            continue
        target = dest / key / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        if rel.endswith(".csv"):
            # mtime 0: the same CSV gives the same bytes (no spurious diffs in git)
            with (
                src.open("rb") as f,
                open(f"{target}.gz", "wb") as raw,
                gzip.GzipFile(fileobj=raw, mode="wb", mtime=0) as g,
            ):
                shutil.copyfileobj(f, g)
        elif rel.endswith("summary.json"):  # without the paths of the machine that ran it
            summary = json.loads(src.read_text())
            for k in ("out", "curves"):
                summary.pop(k, None)
            target.write_text(json.dumps(summary, indent=1) + "\n")
        elif rel == "finetune/config.json":  # its init inside the run: relative to the run
            cfg = json.loads(src.read_text())
            cfg["init"] = run_relative(cfg.get("init"), out)
            target.write_text(json.dumps(cfg, indent=1) + "\n")
        else:
            shutil.copyfile(src, target)
    if (out / "STAMP.json").exists():
        shutil.copyfile(out / "STAMP.json", dest / "STAMP.json")
    study_report(study, dest)
    return dest
