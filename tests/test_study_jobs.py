"""A study's train and bench jobs: real `cmaml-ros train` and `bench` processes, resumed after a
Ctrl-C, a job run on the code of a commit, the report's tables and the export."""

import csv
import gzip
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from clirun import cli

from cmaml_ros.studies.jobs import child_env
from cmaml_ros.studies.stats import t975, t_interval
from cmaml_ros.studies.study import StudyError, load_study

ROOT = Path(__file__).parents[1]

STUDY = """
name: tiny-train
question: Does the code of a commit train as this checkout does?
workers: 2
train:
  now:
    suite: env1
    task: 1
    algo: trpo-lag
    steps: 2000
    seeds: [0]
    set: {num_envs: 1, steps_per_epoch: 1000, cost_limit: 5.0}
    vs: at-commit
  at-commit:
    suite: env1
    task: 1
    algo: trpo-lag
    steps: 1000
    seeds: [0]
    set: {num_envs: 1, steps_per_epoch: 1000, cost_limit: 5.0}
    commit: COMMIT
bench:
  env: {what: env, args: [--smoke]}
"""


def _head() -> str:
    r = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=30
    )
    if r.returncode != 0:
        pytest.skip("not a git checkout: a job at a commit needs the repository")
    return r.stdout.strip()


def _rows(path: Path) -> list[dict]:
    opener = gzip.open if path.suffix == ".gz" else open
    with opener(path, "rt", newline="") as f:
        return list(csv.DictReader(f))


def _wait_for(pred, timeout_s: float, what: str, proc):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return
        if proc.poll() is not None:
            raise AssertionError(f"exited {proc.returncode} before {what}: {proc.communicate()}")
        time.sleep(0.2)  # polling for the event (a file's contents), not a synchronisation
    raise AssertionError(f"timed out waiting for {what}")


@pytest.mark.e2e
def test_train_and_bench_jobs_run_resume_report_and_export(tmp_path):
    head = _head()
    path = tmp_path / "study.yaml"
    path.write_text(STUDY.replace("COMMIT", head[:10]))
    out, dest = tmp_path / "runs", tmp_path / "results"
    cmd = [sys.executable, "-m", "cmaml_ros.cli", "experiment", "run", str(path), "--out", str(out)]
    # Interrupted once a run has logged its first epoch: every run saves and the study stops
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        seed0 = out / "now" / "seed0" / "metrics.csv"
        _wait_for(
            lambda: seed0.exists() and len(seed0.read_text().splitlines()) >= 2,
            240,
            "an epoch",
            proc,
        )
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=30)
    assert proc.returncode == 130, stderr
    assert "resumes" in stdout
    # Resumed to the end
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    for seed in (0,):
        rows = _rows(out / "now" / f"seed{seed}" / "metrics.csv")
        epochs = [int(x["epoch"]) for x in rows]
        assert sorted(set(epochs)) == [1, 2], epochs  # resumed, none missing
        summary = json.loads((out / "now" / f"seed{seed}" / "summary.json").read_text())
        assert summary["status"] == "finished" and summary["env_steps"] == 2000
    # The job at a commit ran that commit's code (extracted, not this checkout)...
    job = json.loads((out / "at-commit" / "JOB.json").read_text())
    assert job["commit"] == head
    code = out / ".code" / head
    assert (code / "cmaml_ros" / "cli" / "__main__.py").exists()
    r = subprocess.run(  # what a job's process imports, run as the runner runs it
        [sys.executable, "-c", "import cmaml_ros; print(cmaml_ros.__file__)"],
        capture_output=True, text=True, timeout=60, env=child_env(code), cwd=code,
    )  # fmt: skip
    assert Path(r.stdout.strip()) == code / "cmaml_ros" / "__init__.py", r.stdout + r.stderr
    # ...and, this checkout's training code being HEAD's, its seed-0 run equals this one's
    # for the epochs both ran before the interruption touched either (epoch 1: one start)
    a = _rows(out / "at-commit" / "seed0" / "metrics.csv")
    b = _rows(out / "now" / "seed0" / "metrics.csv")
    for k in ("episode_return", "episode_cost", "lambda", "kl"):
        assert a[0][k] == b[0][k], k
    report = (out / "REPORT.md").read_text()
    assert "## Training runs" in report and "| now | env1/1 | trpo-lag | 5 | 1 of 1 |" in report
    import re

    # epoch 1 of both seed-0 runs is one computation (the later ones depend on where the
    # interruption fell)
    (equal,) = re.findall(r"\| now minus at-commit \| 1 \|.*\| (\d+) of 2 \|", report)
    assert int(equal) >= 1, report
    assert "## Benchmarks" in report and "bench env --smoke" in report
    assert (out / "train.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((out / "env" / "bench.json").read_text())
    r = cli("experiment", "status", str(path), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "now (train): epochs seed 0 2/2" in r.stdout, r.stdout
    assert (
        "at-commit (train): epochs seed 0 1/1" in r.stdout and "env (bench env): done" in r.stdout
    )
    # A run again redoes nothing (here, in this process: it starts no job)
    from cmaml_ros.studies.run import run_study

    before = (out / "now" / "seed0" / "metrics.csv").read_bytes()
    run_study(load_study(path), out, progress=False)
    assert (out / "now" / "seed0" / "metrics.csv").read_bytes() == before
    # Export: gzipped CSVs, summaries without this machine's paths, the same report
    r = cli("experiment", "export", str(path), "--out", str(out), "--to", str(dest))
    assert r.returncode == 0, r.stderr
    assert _rows(dest / "now" / "seed0" / "metrics.csv.gz") == _rows(
        out / "now" / "seed0" / "metrics.csv"
    )
    summary = json.loads((dest / "now" / "seed0" / "summary.json").read_text())
    assert "out" not in summary and str(tmp_path) not in json.dumps(summary)
    assert (dest / "REPORT.md").read_text() == report
    assert not (dest / ".code").exists()


def test_a_changed_train_job_is_refused_not_mixed(tmp_path):
    """A run directory made by other settings is an error naming them."""
    from cmaml_ros.studies.jobs import JobError, check_run_matches, load_train_jobs

    (jobs,) = load_train_jobs(
        {
            "j": {
                "suite": "env1",
                "task": 1,
                "algo": "trpo-lag",
                "steps": 20000,
                "set": {"cost_limit": 5.0},
            }
        },
        "s.yaml",
    )
    d = tmp_path / "seed0"
    d.mkdir()
    cfg = {
        "rl": {**jobs.config(0).to_dict(), "cost_limit": 10.0},
        "run": {"suite": "env1", "task": 1},
    }
    (d / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(JobError, match="differs from the study's in cost_limit"):
        check_run_matches(d, jobs, 0)
    cfg["rl"]["cost_limit"] = 5.0
    (d / "config.json").write_text(json.dumps(cfg))
    check_run_matches(d, jobs, 0)


BASE = "name: s\ntrain:\n  j: {suite: env1, task: 1, algo: trpo-lag, steps: 20000}\n"


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("name: s\n", "no jobs"),
        (BASE.replace("steps: 20000", "steps: 10"), "at least one epoch"),
        (BASE.replace("task: 1", "task: -3"), "task"),
        (BASE.replace("algo: trpo-lag", "algo: sac"), "algo must be one of"),
        (BASE.replace("}", ", set: {critic_lrr: 1}}"), "unknown RL settings"),
        (BASE.replace("}", ", set: {seed: 1}}"), "seed and algo are keys of the job"),
        (BASE.replace("}", ", commit: main}"), "hex commit"),
        (BASE.replace("}", ", seeds: [1, 1]}"), "distinct seeds"),
        (BASE.replace("}", ", vs: j}"), "vs must name another train job"),
        (BASE.replace("}", ", wall: 3}"), "unknown keys \\['wall'\\]"),
        (BASE + "bench:\n  j: {what: env}\n", "job keys must differ"),
        (BASE + "bench:\n  b: {what: fast}\n", "what must be one of"),
        (BASE + "bench:\n  b: {what: env, args: [--out, x]}\n", "--json and --out"),
        (BASE + "inits:\n  random: {}\n", "missing key 'profile'"),
    ],
)
def test_bad_train_and_bench_jobs_are_refused_with_the_reason(tmp_path, text, message):
    path = tmp_path / "study.yaml"
    path.write_text(text)
    with pytest.raises(StudyError, match=message):
        load_study(path)


def test_the_t_interval():
    assert t975(1) == 12.706 and t975(30) == 2.042
    assert abs(t975(60) - 2.000) < 1e-3 and abs(t975(120) - 1.980) < 1e-3
    m, lo, hi = t_interval([1.0, 2.0, 3.0])
    assert m == 2.0 and abs(hi - m - 4.303 / 3**0.5) < 1e-9 and abs(m - lo - (hi - m)) < 1e-12
    m, lo, hi = t_interval([4.0])
    assert m == 4.0 and lo != lo and hi != hi  # nan: no interval from one run
