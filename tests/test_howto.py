"""docs/howto.md's commands run as written: each bash block marked `<!-- howto: suite -->`
here in `make test`, each marked `bench` (ROS stacks, minutes) in `make test-bench`; `none`
marks a block that is not run as written (it leaves processes running), and the test says
which tests cover it. Blocks run in order, in one $OUT, as a reader would run them; each
in its own ROS domain on localhost, with a timeout."""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "howto.md"
BLOCK = re.compile(r"<!-- howto: (\w+) -->\n```bash\n(.*?)```", re.S)


def blocks(kind: str) -> list[str]:
    return [body for k, body in BLOCK.findall(PAGE.read_text()) if k == kind]


def run_blocks(kind: str, out: Path, timeout_s: float) -> None:
    from rosproc import next_domain

    env = {
        **os.environ,
        "OUT": str(out),
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
        "ROS_DOMAIN_ID": str(next_domain()),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
    }
    for body in blocks(kind):
        done = subprocess.run(
            ["bash", "-euo", "pipefail", "-c", body],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout_s,
        )
        assert done.returncode == 0, f"{body}\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"


def test_every_block_is_marked_and_every_mark_is_known():
    text = PAGE.read_text()
    assert text.count("```bash") == len(BLOCK.findall(text)) + 1  # + the set-up block
    assert {k for k, _ in BLOCK.findall(text)} <= {"suite", "bench", "none"}
    # the one block not run names the tests that cover what it does
    nothing = blocks("none")
    assert len(nothing) == 2 and "lifecycle" in nothing[0] and "viz:=true" in nothing[0]
    assert "colcon build" in nothing[1]
    for covers in ("tests/test_deploy_node.py", "tests/test_viz.py", "tests/test_colcon.py"):
        assert covers in text


@pytest.mark.e2e
def test_the_train_block_runs(tmp_path):
    run_blocks("suite", tmp_path, timeout_s=300)
    assert (tmp_path / "train" / "checkpoint.json").is_file()


@pytest.mark.bench
def test_the_meta_training_and_ros_blocks_run(tmp_path):
    run_blocks("bench", tmp_path, timeout_s=600)
    assert (tmp_path / "meta" / "init.safetensors").is_file()
    assert (tmp_path / "ft" / "finetune.csv").is_file()
    assert (tmp_path / "risk.json").is_file() and (tmp_path / "risk.png").is_file()
    assert (tmp_path / "minari" / "cmaml_ros" / "bags-v0" / "data" / "main_data.hdf5").is_file()
    assert (tmp_path / "filter" / "demo.png").is_file()
    for init in ("random", "shipped"):
        assert (tmp_path / "risk-bags" / f"{init}-1" / "bag" / "metadata.yaml").is_file()
    assert "ready:" in (tmp_path / "filter" / "logs" / "safety_filter.log").read_text()
    # bags -> train-critic --target risk -> the critic rule in the command path -> fine-tuning
    # that learns from what it saw: the learner's log counts the interventions it was told of
    assert (tmp_path / "risk-filter.safetensors").is_file()
    assert "ready:" in (tmp_path / "filter-critic" / "logs" / "safety_filter.log").read_text()
    from cmaml_ros.demo import filter_status

    with (tmp_path / "filter-critic" / "learner" / "updates.csv").open() as f:
        seen = sum(int(r["interventions"]) for r in csv.DictReader(f))
    guard = filter_status(tmp_path / "filter-critic" / "bag")
    assert guard is not None and guard["rule"] == "critic"
    assert 0 < seen == int(guard["interventions"]), (seen, guard)
