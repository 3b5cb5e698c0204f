"""Studies as data: a YAML file names a question, the settings, the initialisations, the task
set, the seeds and the targets; `run.run_study` makes every output and
`report.study_report` every table and verdict from them.
This module holds the file's format, its loading and checks; `run.py` runs a study
(and reports its status, exports it), `report.py` makes its report.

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
optimiser), `cost_limit`, `name` (the CSV's init column; default: its key) and `family`
(the method it is one meta-training seed of: the report's family table resamples a family's
seeds and tasks, studies/family.py). Where the profile asks for it (`probe_steps`), every init
is also probed (meta/probe.py) into `OUT/<init>/probe/`. Outputs go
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

import dataclasses
import hashlib
import json
import math
import os
import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from cmaml_ros.env import task_suite
from cmaml_ros.env.tasks import FRESH_SETS
from cmaml_ros.files import TooLarge, read_bounded
from cmaml_ros.meta.profiles import Profile, load_profile, merge_rl_keys, migrate_legacy
from cmaml_ros.meta.variants import META_ALGOS
from cmaml_ros.rl.config import ALGOS, RLConfig
from cmaml_ros.studies import stats as fstats
from cmaml_ros.studies.jobs import (
    BenchJob,
    JobError,
    TrainJob,
    load_bench_jobs,
    load_train_jobs,
)

# A study file's keys, with what each means (docs/reference.md lists them from here).
TOP_KEYS = {
    "name": "the study's name: its results folder, results/<name>/",
    "question": "what the study asks, in words (its README answers it)",
    "profile": "the profile every init starts from (a name, or a YAML path)",
    "set": "profile keys set for every init (docs/reference.md, Profile keys)",
    "env": "environment variables for the runs (e.g. a thread count), recorded in STAMP.json",
    "tasks": "the tasks fine-tuned on: a task set name (default heldout; validation, test2, safety-test, ...) or a list of ids",
    "steps": "K: fine-tuning updates per run (default 20)",
    "seeds": "fine-tuning seeds per task (default 1)",
    "cost_limit": "d for every init (default: the profile's)",
    "inits": "the initialisations, by key (the init keys below)",
    "targets": "verdicts to report: init, stat, op, value, vs, note",
    "workers": "parallel runs (default: the profile's)",
    "train": "single-task training jobs (suite, task, algo, steps, seeds, set)",
    "bench": "benchmark jobs",
    "reproduces": "a results folder whose rows this study's must equal",
}
INIT_KEYS = {
    "meta_train": "a meta-training (or pretraining) algorithm to run here",
    "meta_seed": "or that algorithm's finished run made elsewhere, copied in and checked",
    "meta_from": "or another init's meta-training (the same initialisation)",
    "init": "or a given initialisation (a run directory or checkpoint; none: random)",
    "set": "profile keys for this init, on top of the study's set (rl, finetune_rl merged)",
    "algo": "the fine-tuning algorithm (trpo-lag or cpo)",
    "cost_limit": "d for this init",
    "name": "the name its rows carry (default: the key)",
    "family": "the method it is one meta-training seed of (families of seeds)",
}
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
    family: str | None = None  # the method it is one seed of (studies/family.py)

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
    unknown = sorted(set(raw) - TOP_KEYS.keys())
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
        bad = sorted(set(spec) - INIT_KEYS.keys())
        _need(not bad, path, f"init {key!r}: unknown keys {bad}; valid: {sorted(INIT_KEYS)}")
        sources = [k for k in ("meta_train", "meta_from", "init") if spec.get(k)]
        _need(
            len(sources) <= 1,
            path,
            f"init {key!r}: one of meta_train, meta_from, init, not {sources}",
        )
        fam = spec.get("family")
        _need(
            fam is None or (isinstance(fam, str) and fam.strip() == fam and fam != ""),
            path,
            f"init {key!r}: family must be a name (the method this init is one seed of)",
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
            load_profile(raw["profile"], **merge_rl_keys(sets, own))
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
                family=spec.get("family"),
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
    """Whether a study fine-tunes on a fresh test set (`env.tasks.FRESH_SETS`: test, test2,
    safety-test, test3, safety-test2, or any of their ids in a list): such a study must be
    frozen before it runs."""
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


def init_profile(study: Study, spec: InitSpec):
    """The profile an init runs with: the study's base profile, its `set`, then the init's."""
    return load_profile(study.profile, **merge_rl_keys(study.set, spec.set))


def init_cost_limit(study: Study, spec: InitSpec) -> float:
    """An init's d: its own cost_limit, else the study's, else its profile's."""
    if spec.cost_limit is not None:
        return float(spec.cost_limit)
    if study.cost_limit is not None:
        return study.cost_limit
    return float(init_profile(study, spec).cost_limit)


# Profile keys that do not change what meta-training computes: fine-tuning's, and the
# worker count (runs are equal across worker counts on one machine: reproducibility.md).
_NOT_META = ("finetune_", "workers", "probe_")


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


def study_dict(study: Study) -> dict:
    """The study as loaded (for the stamp and for tests)."""
    d = dataclasses.asdict(study)
    d["inits"] = [dataclasses.asdict(i) for i in study.inits]
    d["targets"] = [dataclasses.asdict(t) for t in study.targets]
    return d
