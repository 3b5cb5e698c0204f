"""Running a study (`run_study`: meta-training, fine-tuning, training and benchmark jobs, each
resumed where it stopped), what of it is done (`study_status`) and its export into a
results folder (`export_study`)."""

from __future__ import annotations

import gzip
import hashlib
import json
import math
import os
import shutil
import sys
from pathlib import Path

from cmaml_ros.env import task_suite
from cmaml_ros.provenance import stamp
from cmaml_ros.studies.jobs import JobError, run_bench_jobs, run_dir, run_train_jobs
from cmaml_ros.studies.progress import pack_path, read_manifest
from cmaml_ros.studies.report import study_report
from cmaml_ros.studies.study import (
    Study,
    StudyError,
    check_meta_matches,
    init_cost_limit,
    init_profile,
    require_frozen,
    runs_test_tasks,
    seed_path,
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
    the benchmarks (jobs.py); resumes what exists. meta_only: the meta-training alone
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
        prof = init_profile(study, spec)
        d = init_cost_limit(study, spec)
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
                    probe=False,  # probed below, with this init's fine-tuning rule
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
            _probe_init(study, spec, src, prof, out, d, workers, progress)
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
        _probe_init(study, spec, src, prof, out, d, workers, progress)
    if meta_only:
        return out
    try:
        run_train_jobs(study.train, out, workers or 1, progress=progress, only=only)
        run_bench_jobs(study.bench, out, progress=progress, only=only)
    except JobError as e:
        raise StudyError(str(e)) from None
    return out


def _probe_init(study, spec, src: str, prof, out: Path, d: float, workers, progress) -> None:
    """The init's adaptability probe (meta/probe.py) on the study's tasks, in
    OUT/<init>/probe, where its profile asks for one (probe_steps > 0) and it is not there
    yet (a probe.json marks it done)."""
    # torch and MuJoCo load only when this runs (the module imports without them)
    from cmaml_ros.meta.probe import probe

    if prof.probe_steps <= 0:
        return
    if progress and not (out / spec.key / "probe" / "probe.json").exists():
        print(f"== {spec.key}: probe ({prof.probe_steps} steps)", flush=True)
    tasks = list(study.tasks) if isinstance(study.tasks, tuple) else study.tasks
    probe(
        src,
        prof,
        out / spec.key / "probe",
        tasks=tasks,
        cost_limit=d,
        workers=workers,
        name=spec.label,
        algo=spec.algo,
        progress=progress,
    )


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
        prof = init_profile(study, spec)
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
        if prof.probe_steps > 0:
            probed = (out / spec.key / "probe" / "probe.json").exists()
            parts.append("probe done" if probed else "probe not yet")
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
    "meta/init.safetensors",  # each meta-training's weights (WEIGHTS.json: their sha256)
    "meta/init.json",
    "probe/probe.csv",
    "probe/probe.json",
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
        elif rel in ("finetune/config.json", "probe/probe.json"):  # init: relative to the run
            cfg = json.loads(src.read_text())
            cfg["init"] = run_relative(cfg.get("init"), out)
            target.write_text(json.dumps(cfg, indent=1) + "\n")
        else:
            shutil.copyfile(src, target)
    if (out / "STAMP.json").exists():
        shutil.copyfile(out / "STAMP.json", dest / "STAMP.json")
    weights = {
        spec.key: {
            name: hashlib.sha256((dest / spec.key / "meta" / name).read_bytes()).hexdigest()
            for name in ("init.safetensors", "init.json")
        }
        for spec in study.inits
        if (dest / spec.key / "meta" / "init.safetensors").exists()
    }
    if weights:  # what a claim about these initialisations can be checked against
        (dest / "WEIGHTS.json").write_text(json.dumps(weights, indent=1, sort_keys=True) + "\n")
    study_report(study, dest)
    return dest
