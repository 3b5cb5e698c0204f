"""A study's `train` and `bench` jobs: single-task training runs and benchmarks, as data.

    train:
      trpo-lag-goal1:                 # the job's key: its runs go to OUT/<key>/seed<S>/
        suite: goal1
        task: random                  # a layout seed, or random (a fresh layout each episode)
        algo: trpo-lag
        steps: 10000000               # env steps per run
        seeds: 3                      # seeds 0, 1, 2 (or a list of seeds)
        set: {cost_limit: 25}         # RLConfig fields (`cmaml-ros train --set`)
        window: 1000000               # the report's final window (default: the last 10%)
      trpo-lag-before:
        {suite: env1, task: 0, algo: trpo-lag, steps: 1000000, seeds: 3, commit: 7ef4969}
      trpo-lag-now:
        {suite: env1, task: 0, algo: trpo-lag, steps: 1000000, seeds: 3, vs: trpo-lag-before}
    bench:
      train-env1: {what: train, args: [--suites, env1]}   # `cmaml-ros bench train --suites env1`

Each run is `cmaml-ros train` (or `bench`) in a process of its own, so every job is what its
command line would give and resumes as that command resumes (`--resume`: a run stopped
anywhere loses at most its current epoch). `commit:` runs the job on the code of that commit
(extracted once with `git archive` into OUT/.code/<commit>/, never a checkout of this
repository), e.g. the code before a change, so a before/after table is one study at one
commit. Training runs go `workers` at a time; benchmarks run after them, one at a time,
alone (a benchmark beside training measures the training). Every job records the commit its
code came from in OUT/<key>/JOB.json.

The report: per job, the mean episode return and cost over the final window (the mean over
seeds, with a Student-t 95% interval over seeds), the wall time of a run's epochs and its env
steps/s; `vs`: the paired difference over shared seeds against another job, with its
interval; a figure of the curves (OUT/train.png); each benchmark's table as it printed it.
"""

from __future__ import annotations

import csv
import gzip
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cmaml_ros.env import task_suite
from cmaml_ros.env.config import SUITES
from cmaml_ros.provenance import stamp
from cmaml_ros.rl.config import ALGOS, RLConfig, build_config, paper_cost_limit
from cmaml_ros.studies.stats import t_interval

TRAIN_KEYS = {"suite", "task", "algo", "steps", "seeds", "set", "commit", "window", "vs"}
BENCH_KEYS = {"what", "args", "commit"}
BENCH_KINDS = ("env", "train", "ros", "scale", "bag")
# Settings a train command line names as flags at every commit (older code has no --set)
_FLAGS = {
    "cost_limit": "--cost-limit",
    "num_envs": "--num-envs",
    "steps_per_epoch": "--steps-per-epoch",
}
_COMMIT = re.compile(r"^[0-9a-f]{7,40}$")
# A child's log kept for an error message: its last lines only
_LOG_TAIL = 4000


class JobError(ValueError):
    """A train or bench job that cannot be run as written, or one that failed."""


@dataclass(frozen=True)
class TrainJob:
    key: str
    suite: str
    task: int | str
    algo: str
    steps: int
    seeds: tuple[int, ...]
    set: dict = field(default_factory=dict)
    commit: str | None = None
    window: int = 0  # env steps; 0: the last 10% of the run
    vs: str | None = None

    def config(self, seed: int):
        """The RLConfig this job's run with `seed` trains with (the current code's)."""
        return build_config(
            ("the paper's d", {"algo": self.algo, "cost_limit": paper_cost_limit(self.algo)}),
            ("study set", self.set),
            ("seed", {"seed": seed}),
        )

    @property
    def final_window(self) -> int:
        return self.window or max(1, self.steps // 10)


@dataclass(frozen=True)
class BenchJob:
    key: str
    what: str
    args: tuple[str, ...] = ()
    commit: str | None = None


def _need(ok: bool, path, what: str) -> None:
    if not ok:
        raise JobError(f"study {path}: {what}")


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _commit(spec: dict, path, where: str) -> str | None:
    """A job's `commit:` (lower-case hex), or None for this checkout's code."""
    commit = spec.get("commit")
    if commit is None:
        return None
    commit = str(commit).lower()
    _need(bool(_COMMIT.match(commit)), path, f"{where}: commit must be a hex commit id")
    return commit


def load_train_jobs(raw, path) -> tuple[TrainJob, ...]:
    if raw is None:
        return ()
    _need(isinstance(raw, dict) and raw, path, "train must be a non-empty mapping of jobs")
    fields = set(RLConfig().to_dict())
    jobs = []
    for key, spec in raw.items():
        where = f"train job {key!r}"
        _need(isinstance(spec, dict), path, f"{where} must be a mapping")
        bad = sorted(set(spec) - TRAIN_KEYS)
        _need(not bad, path, f"{where}: unknown keys {bad}; valid: {sorted(TRAIN_KEYS)}")
        for k in ("suite", "task", "algo", "steps"):
            _need(k in spec, path, f"{where}: missing key {k!r}")
        _need(spec["suite"] in SUITES, path, f"{where}: suite must be one of {sorted(SUITES)}")
        task = spec["task"]
        if task != "random":
            _need(_is_int(task), path, f"{where}: task must be a layout seed or random")
            try:
                task_suite(spec["suite"]).check(task)
            except ValueError as e:
                raise JobError(f"study {path}: {where}: {e}") from None
        _need(spec["algo"] in ALGOS, path, f"{where}: algo must be one of {', '.join(ALGOS)}")
        seeds = spec.get("seeds", 1)
        if _is_int(seeds):
            _need(seeds >= 1, path, f"{where}: seeds >= 1")
            seeds = tuple(range(seeds))
        else:
            _need(
                isinstance(seeds, list)
                and seeds
                and all(_is_int(s) and s >= 0 for s in seeds)
                and len(set(seeds)) == len(seeds),
                path,
                f"{where}: seeds must be a count or a list of distinct seeds >= 0",
            )
            seeds = tuple(seeds)
        sets = spec.get("set") or {}
        _need(isinstance(sets, dict), path, f"{where}: set must be a mapping of RL settings")
        unknown = sorted(set(sets) - fields)
        _need(not unknown, path, f"{where}: set: unknown RL settings {unknown}")
        _need(
            "seed" not in sets and "algo" not in sets,
            path,
            f"{where}: set: seed and algo are keys of the job",
        )
        commit = _commit(spec, path, where)
        window = spec.get("window", 0)
        _need(_is_int(window) and window >= 0, path, f"{where}: window must be env steps >= 0")
        job = TrainJob(
            key=str(key),
            suite=spec["suite"],
            task=task,
            algo=spec["algo"],
            steps=spec["steps"],
            seeds=seeds,
            set=sets,
            commit=commit,
            window=window,
            vs=spec.get("vs"),
        )
        try:
            cfg = job.config(seeds[0])
        except (TypeError, ValueError) as e:
            raise JobError(f"study {path}: {where}: {e}") from None
        _need(
            _is_int(job.steps) and job.steps >= cfg.steps_per_epoch,
            path,
            f"{where}: steps must be at least one epoch ({cfg.steps_per_epoch})",
        )
        jobs.append(job)
    keys = {j.key for j in jobs}
    for j in jobs:
        _need(
            j.vs is None or (j.vs in keys and j.vs != j.key),
            path,
            f"train job {j.key!r}: vs must name another train job",
        )
    return tuple(jobs)


def load_bench_jobs(raw, path) -> tuple[BenchJob, ...]:
    if raw is None:
        return ()
    _need(isinstance(raw, dict) and raw, path, "bench must be a non-empty mapping of jobs")
    jobs = []
    for key, spec in raw.items():
        where = f"bench job {key!r}"
        _need(isinstance(spec, dict), path, f"{where} must be a mapping")
        bad = sorted(set(spec) - BENCH_KEYS)
        _need(not bad, path, f"{where}: unknown keys {bad}; valid: {sorted(BENCH_KEYS)}")
        _need(
            spec.get("what") in BENCH_KINDS,
            path,
            f"{where}: what must be one of {', '.join(BENCH_KINDS)}",
        )
        args = spec.get("args") or []
        _need(
            isinstance(args, list) and all(isinstance(a, str | int | float) for a in args),
            path,
            f"{where}: args must be a list of command-line words",
        )
        args = tuple(str(a) for a in args)
        _need(
            not {"--json", "--out"} & set(args),
            path,
            f"{where}: args: --json and --out are the runner's",
        )
        commit = _commit(spec, path, where)
        jobs.append(BenchJob(str(key), spec["what"], args, commit))
    return tuple(jobs)


# --- running ---------------------------------------------------------------------------------


def _package_root() -> Path:
    return Path(__file__).resolve().parents[2]


def code_root(commit: str | None, out: Path) -> tuple[Path, str]:
    """(the directory to put on PYTHONPATH, the full commit id) for a job's code: this
    checkout's for None; else that commit's tree, extracted once under OUT/.code/."""
    if commit is None:
        return _package_root(), stamp().get("commit") or "unknown"
    repo = _package_root()
    try:
        full = subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "--verify", f"{commit}^{{commit}}"],
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError) as e:
        raise JobError(f"cannot ask git for commit {commit}: {e}") from None
    if full.returncode != 0:
        raise JobError(f"commit {commit} is not in the repository at {repo}")
    sha = full.stdout.strip()
    dest = out / ".code" / sha
    if not (dest / ".complete").exists():
        tmp = out / ".code" / f"{sha}.tmp"
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir(parents=True)
        # git archive, not a worktree: nothing registered in the repository, and the tree is
        # exactly the commit's tracked files
        with subprocess.Popen(
            ["git", "-C", str(repo), "archive", "--format=tar", sha], stdout=subprocess.PIPE
        ) as arch:
            subprocess.run(
                ["tar", "-x", "-C", str(tmp)], stdin=arch.stdout, check=True, timeout=300
            )
            arch.stdout.close()
            if arch.wait(timeout=300) != 0:
                raise JobError(f"git archive {sha} failed")
        (tmp / ".complete").write_text(sha + "\n")
        if dest.exists():
            shutil.rmtree(dest)
        tmp.rename(dest)
    return dest, sha


def child_env(root: Path) -> dict:
    """The environment of a job's process, run with cwd=root: `python -m` puts the working
    directory first on sys.path, so the job imports root's cmaml_ros and no other (every path
    it is given is absolute)."""
    return {**os.environ, "PYTHONPATH": str(root)}


def run_dir(out: Path, job: TrainJob, seed: int) -> Path:
    return out / job.key / f"seed{seed}"


def _summary(d: Path) -> dict | None:
    try:
        return json.loads((d / "summary.json").read_text())
    except (OSError, ValueError):
        return None


def train_done(d: Path, job: TrainJob) -> bool:
    s = _summary(d)
    return bool(s) and s.get("status") == "finished" and int(s.get("env_steps", 0)) >= job.steps


def check_run_matches(d: Path, job: TrainJob, seed: int) -> None:
    """A run directory already there must be this job's run: its suite, task and every
    setting the job names (a study edited since is an error, never a silent mix)."""
    try:
        cfg = json.loads((d / "config.json").read_text())
    except (OSError, ValueError) as e:
        raise JobError(f"train job {job.key!r}: {d / 'config.json'} unreadable: {e}") from None
    rl, run = cfg.get("rl", {}), cfg.get("run", {})
    want = {"algo": job.algo, "seed": seed, "cost_limit": job.config(seed).cost_limit, **job.set}
    diff = [k for k, v in want.items() if json.dumps(rl.get(k)) != json.dumps(v)]
    if run.get("suite") != job.suite or run.get("task") != job.task:
        diff.insert(0, f"task ({run.get('suite')}/{run.get('task')} there)")
    if diff:
        raise JobError(
            f"train job {job.key!r}: the run in {d} differs from the study's in "
            + ", ".join(diff)
            + "; remove it to train afresh"
        )


def train_command(job: TrainJob, seed: int, d: Path, resume: bool) -> list[str]:
    cmd = [
        sys.executable, "-m", "cmaml_ros.cli", "train",
        "--suite", job.suite, "--task", str(job.task), "--algo", job.algo,
        "--steps", str(job.steps), "--seed", str(seed), "--out", str(d),
        "--resume" if resume else "--force",
    ]  # fmt: skip
    for k, v in job.set.items():
        cmd += [_FLAGS[k], str(v)] if k in _FLAGS else ["--set", f"{k}={json.dumps(v)}"]
    return cmd


def _tail(path: Path) -> str:
    try:
        return path.read_bytes()[-_LOG_TAIL:].decode(errors="replace")
    except OSError:
        return ""


def _epochs(d: Path) -> int:
    try:
        with (d / "metrics.csv").open("rb") as f:
            return max(0, sum(1 for _ in f) - 1)
    except OSError:
        return 0


def _write_job(out: Path, key: str, what: dict) -> None:
    (out / key).mkdir(parents=True, exist_ok=True)
    (out / key / "JOB.json").write_text(json.dumps(what, indent=1) + "\n")


def run_train_jobs(jobs, out: Path, workers: int, progress: bool = True, only=None) -> None:
    """Every unfinished (job, seed) run, `workers` at a time, each `cmaml-ros train` in its
    own process (its own session: a Ctrl-C reaches it once, from here, so it saves and
    stops). Raises KeyboardInterrupt once the children have saved."""
    out = out.resolve()  # the children run elsewhere (child_env)
    pending = []
    for job in jobs:
        if only and job.key not in only:
            continue
        root, sha = code_root(job.commit, out)
        _write_job(
            out, job.key, {"kind": "train", "commit": sha, "asked": job.commit or "this checkout"}
        )
        for seed in job.seeds:
            d = run_dir(out, job, seed)
            if train_done(d, job):
                continue
            resume = (d / "checkpoint.json").exists()
            if resume or (d / "config.json").exists():
                check_run_matches(d, job, seed)
            pending.append((job, seed, d, resume, root))
    if not pending:
        return
    total = {id(p): math.ceil(p[0].steps / p[0].config(p[1]).steps_per_epoch) for p in pending}
    bar = tqdm(total=sum(total.values()), desc="train jobs", unit="epoch", disable=not progress)
    bar.update(sum(_epochs(p[2]) for p in pending))
    running: list[tuple] = []
    queue = list(pending)
    interrupted = False
    try:
        while queue or running:
            while queue and len(running) < workers:
                job, seed, d, resume, root = item = queue.pop(0)
                d.mkdir(parents=True, exist_ok=True)
                log = (out / job.key / f"seed{seed}.log").open("ab")
                proc = subprocess.Popen(
                    train_command(job, seed, d, resume), stdout=log, stderr=subprocess.STDOUT,
                    env=child_env(root), start_new_session=True, cwd=root,
                )  # fmt: skip
                running.append((item, proc, log, _epochs(d)))
                if progress:
                    bar.write(f"== {job.key} seed {seed}: {'resume' if resume else 'start'}")
            time.sleep(2.0)  # a progress poll (the runs' own pace is epochs of seconds)
            still = []
            for item, proc, log, seen in running:
                now = _epochs(item[2])
                bar.update(max(0, now - seen))
                if proc.poll() is None:
                    still.append((item, proc, log, now))
                    continue
                log.close()
                job, seed = item[0], item[1]
                if proc.returncode != 0 or not train_done(item[2], job):
                    raise JobError(
                        f"train job {job.key!r} seed {seed} exited {proc.returncode}; its log "
                        f"({out / job.key / f'seed{seed}.log'}) ends:\n{_tail(out / job.key / f'seed{seed}.log')}"
                    )
            running = still
    except KeyboardInterrupt:
        interrupted = True
    finally:
        for _item, proc, _log, _seen in running:  # save and stop (train checkpoints on SIGINT)
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for _item, proc, log, _seen in running:
            try:
                proc.wait(timeout=120)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=30)
            log.close()
        bar.close()
    if interrupted:
        raise KeyboardInterrupt


def run_bench_jobs(jobs, out: Path, progress: bool = True, only=None) -> None:
    """Each benchmark not yet run, one at a time: `cmaml-ros bench WHAT ARGS --out` in its
    own process; its table (stdout) is kept beside its JSON."""
    out = out.resolve()  # the children run elsewhere (child_env)
    for job in jobs:
        if only and job.key not in only:
            continue
        d = out / job.key
        if (d / "bench.json").exists() and (d / "bench.txt").exists():
            continue
        root, sha = code_root(job.commit, out)
        _write_job(
            out, job.key, {"kind": "bench", "commit": sha, "asked": job.commit or "this checkout"}
        )
        if progress:
            print(f"== {job.key}: bench {job.what} {' '.join(job.args)}", flush=True)
        cmd = [
            sys.executable,
            "-m",
            "cmaml_ros.cli",
            "bench",
            job.what,
            *job.args,
            "--out",
            str(d / "bench.json.tmp"),
        ]
        r = subprocess.run(
            cmd,
            capture_output=True,
            env=child_env(root),
            cwd=root,
            timeout=6 * 3600,
        )
        (d / "bench.log").write_bytes(r.stderr[-(1 << 20) :])
        if r.returncode != 0:
            raise JobError(
                f"bench job {job.key!r} exited {r.returncode}:\n{r.stderr[-_LOG_TAIL:].decode(errors='replace')}"
            )
        (d / "bench.txt").write_bytes(r.stdout[-(1 << 20) :])
        os.replace(d / "bench.json.tmp", d / "bench.json")


# --- the report ------------------------------------------------------------------------------


def read_run(d: Path) -> list[dict]:
    """A run's epochs (metrics.csv or .csv.gz), one row per epoch (a row written again after
    a resume replaces the earlier one)."""
    path = d / "metrics.csv"
    opener = open
    if not path.exists():
        path, opener = d / "metrics.csv.gz", gzip.open
    if not path.exists():
        return []
    with opener(path, "rt", newline="") as f:
        by_epoch = {}
        for r in csv.DictReader(f):
            try:
                row = {k: float(v) if v not in ("", None) else math.nan for k, v in r.items()}
            except ValueError as e:
                raise JobError(f"{path}: not a metrics file: {e}") from None
            by_epoch[int(row["epoch"])] = row
    return [by_epoch[e] for e in sorted(by_epoch)]


def run_figures(job: TrainJob, rows: list[dict]) -> dict:
    """One run's report figures: final-window return and cost, wall time and env steps/s."""
    if not rows:
        return {}
    end = rows[-1]["env_steps"]
    last = [r for r in rows if r["env_steps"] > end - job.final_window] or rows[-1:]
    wall = 0.0
    prev = 0.0
    for r in rows:
        n = r["env_steps"] - prev
        prev = r["env_steps"]
        if r["env_steps_per_s"] > 0:
            wall += n / r["env_steps_per_s"]
    return {
        "return": float(np.nanmean([r["episode_return"] for r in last])),
        "cost": float(np.nanmean([r["episode_cost"] for r in last])),
        "env_steps": int(end),
        "wall_s": wall,
        "steps_per_s": end / wall if wall > 0 else math.nan,
    }


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "-"
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min" if s < 7200 else f"{s / 3600:.1f} h"


def _fmt(m, lo, hi, digits=2) -> str:
    if not math.isfinite(m):
        return "-"
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return f"{m:.{digits}f}"
    return f"{m:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


# What an epoch learned (metrics.csv's columns but its timings): equal in all of them means
# the two runs computed the same thing, bit for bit as far as the log shows
LEARNING_COLUMNS = (
    "env_steps", "episode_return", "episode_cost", "episode_length", "episodes", "lambda",
    "kl", "entropy", "explained_variance_r", "explained_variance_c", "line_search_step",
    "cpo_case",
)  # fmt: skip


def _same_learning(a: dict, b: dict) -> bool:
    def same(x, y):
        return x == y or (x != x and y != y)  # nan (e.g. no cpo_case for TRPO) is nan

    return all(same(a.get(k), b.get(k)) for k in LEARNING_COLUMNS)


def train_report(jobs, out: Path, figures: bool = True) -> list[str]:
    if not jobs:
        return []
    runs = {(j.key, s): read_run(run_dir(out, j, s)) for j in jobs for s in j.seeds}
    per = {}  # finished runs only: a run still going has no final window yet
    for job in jobs:
        per[job.key] = {
            s: run_figures(job, runs[job.key, s])
            for s in job.seeds
            if train_done(run_dir(out, job, s), job)
        }
    lines = [
        "## Training runs",
        "",
        "Final window: the mean over its epochs, per finished run; the table gives the mean "
        "over seeds with its 95% t interval. Wall time: a run's epochs (rollout and update).",
        "",
        "| job | task | algo | d | seeds done | final window | return | cost | wall per run | env steps/s | code |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for job in jobs:
        figs = [f for f in per[job.key].values() if f]
        done = sum(train_done(run_dir(out, job, s), job) for s in job.seeds)
        d = job.config(job.seeds[0]).cost_limit
        code = _job_commit(out, job.key)
        r = t_interval([f["return"] for f in figs])
        c = t_interval([f["cost"] for f in figs])
        wall = np.mean([f["wall_s"] for f in figs]) if figs else math.nan
        sps = np.mean([f["steps_per_s"] for f in figs]) if figs else math.nan
        lines.append(
            f"| {job.key} | {job.suite}/{job.task} | {job.algo} | {d:g} | {done} of {len(job.seeds)} "
            f"| {job.final_window:,} steps | {_fmt(*r)} | {_fmt(*c, digits=1)} "
            f"| {_duration(wall)} | {sps:,.0f} | {code} |".replace("| nan |", "| - |")
        )
    lines.append("")
    pairs = [j for j in jobs if j.vs]
    if pairs:
        lines += [
            "### Paired differences (over shared seeds, 95% t interval)",
            "",
            "| job minus vs | seeds | return | cost | epochs equal in every learning column |",
            "|---|---|---|---|---|",
        ]
        for job in pairs:
            a, b = per[job.key], per[job.vs]
            shared = [s for s in job.seeds if a.get(s) and b.get(s)]
            dr = t_interval([a[s]["return"] - b[s]["return"] for s in shared])
            dc = t_interval([a[s]["cost"] - b[s]["cost"] for s in shared])
            equal = total = 0
            for s in shared:
                ra, rb = runs[job.key, s], runs[job.vs, s]
                total += max(len(ra), len(rb))
                equal += sum(_same_learning(x, y) for x, y in zip(ra, rb, strict=False))
            lines.append(
                f"| {job.key} minus {job.vs} | {len(shared)} | {_fmt(*dr)} "
                f"| {_fmt(*dc, digits=1)} | {equal} of {total} |"
            )
        lines.append("")
    lines += ["Per run (return, cost over the final window):", ""]
    for job in jobs:
        cells = [
            f"seed {s}: {f['return']:.2f}, {f['cost']:.1f}" for s, f in per[job.key].items() if f
        ]
        lines.append(f"- {job.key}: " + ("; ".join(cells) or "none yet"))
    lines.append("")
    if figures and any(f for p in per.values() for f in p.values()):
        plot_train_jobs(jobs, runs, out / "train.png")
        lines += ["![training curves](train.png)", ""]
    return lines


def _job_commit(out: Path, key: str) -> str:
    try:
        return json.loads((out / key / "JOB.json").read_text())["commit"][:7]
    except (OSError, ValueError, KeyError, TypeError):
        return "-"


def plot_train_jobs(jobs, runs: dict, path: Path) -> Path:
    """Each job's curves (runs: (job key, seed) -> its epochs, as read_run gives them)."""
    # matplotlib loads only when a figure is drawn
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (after the backend is chosen)

    fig, (ax_r, ax_c) = plt.subplots(1, 2, figsize=(12, 4.5))
    limits = set()
    for i, job in enumerate(jobs):
        color = f"C{i % 10}"
        mine = [runs[job.key, s] for s in job.seeds if runs[job.key, s]]
        if not mine:
            continue
        n = min(len(r) for r in mine)
        x = np.array([r["env_steps"] for r in mine[0][:n]])
        for ax, key in ((ax_r, "episode_return"), (ax_c, "episode_cost")):
            ys = np.array([[row[key] for row in r[:n]] for r in mine])
            k = max(1, n // 50)  # a moving mean over ~2% of the run
            smooth = np.array([np.convolve(y, np.ones(k) / k, mode="valid") for y in ys])
            xs = x[k - 1 :]
            ax.plot(xs, smooth.mean(0), color=color, label=f"{job.key} ({len(mine)} seeds)")
            if len(mine) > 1:
                ax.fill_between(xs, smooth.min(0), smooth.max(0), color=color, alpha=0.15)
        limits.add(job.config(job.seeds[0]).cost_limit)
    for d in sorted(limits):
        ax_c.axhline(d, color="k", ls="--", lw=1)
    ax_r.set(
        xlabel="env steps", ylabel="episode return", title="return (mean over seeds; band: min-max)"
    )
    ax_c.set(xlabel="env steps", ylabel="episode cost", title="cost (dashed: d)")
    ax_r.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def bench_report(jobs, out: Path) -> list[str]:
    lines = []
    for job in jobs:
        txt = out / job.key / "bench.txt"
        if not txt.exists():
            continue
        if not lines:
            lines = ["## Benchmarks", ""]
        lines += [
            f"### {job.key}: `cmaml-ros bench {job.what} {' '.join(job.args)}` at {_job_commit(out, job.key)}",
            "",
            "```",
            txt.read_text(errors="replace").rstrip(),
            "```",
            "",
        ]
    return lines
