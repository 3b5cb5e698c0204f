"""A second run does not fail (issue 48, item 10): without an explicit `out` the launch file,
the learner and the recorder write to a new timestamped directory each run (rosbag2's
naming); an `out` given explicitly that holds an earlier run is still refused."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest
from rosproc import Output

ROOT = Path(__file__).parents[1]
MODEL = ROOT / "cmaml_ros" / "models" / "cmaml-trpo-lag-protocol"
STAMP = r"\d{4}_\d{2}_\d{2}-\d{2}_\d{2}_\d{2}(_\d+)?"
# the README's terminals 1-3 (the learner shortened to one update of 100 steps)
SIM = ["-p", "suite:=env2", "-p", "task:=5", "-p", "mode:=lockstep", "-p", "cost_budget:=4.0"]
LEARNER = ["-p", "mode:=finetune", "-p", "updates:=1", "-p", f"init:={MODEL}"]
LEARNER += ["-p", "finetune_profile:=protocol", "-p", "steps_per_update:=100"]


def _run(args, env, cwd, timeout=300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", *args],
        env=env,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _runs(cwd: Path, prefix: str) -> list[Path]:
    return sorted(
        p for p in (cwd / "runs").glob(f"{prefix}_*") if re.fullmatch(f"{prefix}_{STAMP}", p.name)
    )


def _bag_summary(bag: Path) -> tuple[set[str], set[str]]:
    """(the topics, the chunk compressions) of a bag's MCAP files."""
    from mcap.reader import make_reader

    topics, codecs = set(), set()
    for f in sorted(bag.glob("*.mcap")):
        with f.open("rb") as fh:
            summary = make_reader(fh).get_summary()
        topics |= {c.topic for c in summary.channels.values()}
        codecs |= {ci.compression for ci in summary.chunk_indexes}
    return topics, codecs


@pytest.mark.e2e
def test_the_launch_file_runs_twice_each_run_in_a_new_directory(ros, tmp_path):
    """launch/demo.launch.yaml as shipped but for its paths (absolute, as the test runs
    elsewhere) and a short update: its default `out` is runs/launch_<stamp>. The recorder
    compresses its chunks (lz4) by default and keeps what `record_topics` names."""
    _, procs = ros
    text = (ROOT / "launch" / "demo.launch.yaml").read_text()
    assert 'default: "runs/launch_$(stamp)"' in text
    text = text.replace("../config/", f"{ROOT}/config/")
    text = text.replace("cmaml_ros/models/cmaml-trpo-lag-protocol", str(MODEL))
    launch = tmp_path / "demo.launch.yaml"
    launch.write_text(text)
    kept = ["/step", "/cost"]
    for n, extra in ((1, []), (2, [f"record_topics:={kept}"])):
        args = ["cmaml_ros.cli", "launch", str(launch), "updates:=1", "steps_per_update:=100"]
        r = _run([*args, *extra], procs.env, tmp_path)
        out = r.stdout + r.stderr
        assert r.returncode == 0, f"run {n}:\n{out[-4000:]}"
        assert "exists" not in out, out[-4000:]
        assert len(_runs(tmp_path, "launch")) == n, out[-4000:]
    for run in _runs(tmp_path, "launch"):
        assert (run / "bag" / "metadata.yaml").is_file()
        assert (run / "learner" / "updates.csv").is_file()
        rows = (run / "learner" / "updates.csv").read_text().splitlines()[1:]
        assert [r.split(",")[:2] for r in rows] == [["1", "100"]]  # steps_per_update:=100
    (everything, codecs_a), (some, codecs_b) = (
        _bag_summary(run / "bag") for run in _runs(tmp_path, "launch")
    )
    assert codecs_a == codecs_b == {"lz4"}
    assert set(kept) < everything and "/pose" in everything
    assert some == set(kept)


@pytest.mark.e2e
def test_the_readmes_learner_command_runs_twice_and_a_given_out_is_still_refused(ros, tmp_path):
    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", "--ros-args", *SIM)
    monitor = procs.start(
        "cmaml_ros.safety_monitor",
        "--ros-args",
        "-p",
        "cost_limit:=5.0",
        "-p",
        "estop_policy:=error",
    )
    procs.wait_ready(sim)
    procs.wait_ready(monitor)
    learner = ["cmaml_ros.learner_node", "--ros-args", *LEARNER]
    for n in (1, 2):
        r = _run(learner, procs.env, tmp_path)
        assert r.returncode == 0, f"run {n}:\n{(r.stdout + r.stderr)[-4000:]}"
        runs = _runs(tmp_path, "learner")
        assert len(runs) == n and (runs[-1] / "updates.csv").is_file()
        assert f"out: runs/{runs[-1].name}" in r.stdout + r.stderr  # it says where it wrote
    given = runs[0]
    r = _run([*learner, "-p", f"out:={given}"], procs.env, tmp_path)
    assert r.returncode == 2 and "holds the checkpoint of an earlier run" in r.stderr, r.stderr
    r = _run([*learner, "-p", "resume:=true"], procs.env, tmp_path)
    assert r.returncode == 2 and "resume:=true needs out:=" in r.stderr, r.stderr
    assert len(_runs(tmp_path, "learner")) == 2
    assert procs.stop(sim) == 0 and procs.stop(monitor) == 0


def test_the_recorder_writes_a_new_bag_each_run_and_refuses_a_given_one_that_exists(ros, tmp_path):
    _, procs = ros
    for n in (1, 2):
        p = subprocess.Popen(
            [sys.executable, "-m", "cmaml_ros.bags.recorder"],
            env=procs.env,
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        procs.procs.append(p)
        procs.outputs[p.pid] = Output(p)
        procs.wait_ready(p)
        assert procs.stop(p) == 0, procs.output(p)
        bags = _runs(tmp_path, "bag")
        assert len(bags) == n and (bags[-1] / "metadata.yaml").is_file(), procs.output(p)
        assert f"recording to runs/{bags[-1].name}" in procs.output(p)
    r = _run(
        ["cmaml_ros.bags.recorder", "--ros-args", "-p", f"out:={bags[0]}"], procs.env, tmp_path
    )
    assert r.returncode == 2 and "exists; refusing to overwrite a bag" in r.stderr, r.stderr
