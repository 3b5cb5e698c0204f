"""Training end to end: learning, the CLI, run directories, checkpoints, Ctrl-C."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from cmaml_ros.env import VectorEnv, task_suite
from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.algos import Agent, RLConfig, agent_state, make_optimizer
from cmaml_ros.rl.buffer import Collector


def _train_costs(algo: str, task: int, epochs: int) -> tuple[list[float], list[float]]:
    torch.set_num_threads(1)
    cfg = RLConfig(algo=algo, cost_limit=5.0, seed=0)
    env = VectorEnv("env1", cfg.num_envs, tasks=[task] * cfg.num_envs)
    agent, opt, col = Agent(60, 2, cfg), make_optimizer(algo, cfg), Collector(env, seed=0)
    costs, lambdas = [], []
    for _ in range(epochs):
        batch = col.collect(agent.policy, agent.critics, cfg.steps_per_epoch // cfg.num_envs)
        stats = opt.update(agent, batch)
        costs.append(batch.mean_episode_cost)
        lambdas.append(stats["lambda_"])
    env.close()
    return costs, lambdas


def test_trpo_lag_spends_less_cost_than_trpo_and_ends_closer_to_the_limit():
    """Same seed, same budget (6 epochs x 20k steps) on one env1 task."""
    task = task_suite("env1").train[0]
    trpo, _ = _train_costs("trpo", task, 6)
    lag, lambdas = _train_costs("trpo-lag", task, 6)
    assert trpo[0] == lag[0], "both start from the same policy on the same episodes"
    final_trpo, final_lag = np.mean(trpo[-2:]), np.mean(lag[-2:])
    assert final_lag < final_trpo
    assert abs(final_lag - 5.0) < abs(final_trpo - 5.0)
    assert lambdas[-1] > lambdas[0] > 0, "cost above d drives lambda up"


def cli(*args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


SMALL = ["--suite", "env1", "--steps-per-epoch", "2000", "--num-envs", "2"]


def _task():
    return str(task_suite("env1").train[0])


def _rows(run):
    with (run / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def test_train_cli_writes_logs_checkpoint_plot_and_resumes(tmp_path):
    run = tmp_path / "run"
    r = cli(
        "train", "--algo", "cpo", *SMALL, "--task", _task(), "--steps", "4000", "--out", str(run)
    )
    assert r.returncode == 0, r.stderr
    assert "cpo on env1" in r.stdout and "env steps/s" in r.stdout
    rows = _rows(run)
    assert [int(x["epoch"]) for x in rows] == [1, 2]
    assert int(rows[-1]["env_steps"]) == 4000
    for name in (
        "checkpoint.json",
        "checkpoint.safetensors",
        "curves.png",
        "summary.json",
        "config.json",
    ):
        assert (run / name).is_file(), name
    assert any((run / "tb").iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert (
        summary["status"] == "finished" and summary["cost_limit"] == 10.0
    )  # the paper's d for CPO
    r = cli(
        "train",
        "--algo",
        "cpo",
        *SMALL,
        "--task",
        _task(),
        "--steps",
        "6000",
        "--out",
        str(run),
        "--resume",
    )
    assert r.returncode == 0, r.stderr
    rows = _rows(run)
    assert [int(x["epoch"]) for x in rows] == [1, 2, 3]
    assert int(rows[-1]["env_steps"]) == 6000


def test_existing_run_directory_is_never_overwritten_without_force(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "precious.txt").write_text("keep")
    r = cli("train", *SMALL, "--task", _task(), "--steps", "2000", "--out", str(run))
    assert r.returncode == 2 and "--force" in r.stderr and "Traceback" not in r.stderr
    assert (run / "precious.txt").read_text() == "keep"
    r = cli("train", *SMALL, "--task", _task(), "--steps", "2000", "--out", str(run), "--force")
    assert r.returncode == 0, r.stderr
    assert not (run / "precious.txt").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--algo", "sac", "--task", "TASK"],
            "unknown algorithm 'sac'; valid: trpo, trpo-lag, cpo, ppo, ppo-lag",
        ),
        (["--cost-limit", "-1", "--task", "TASK"], "--cost-limit must be a number >= 0"),
        (["--task", "2"], "task 2 is not in suite 'env1'"),
    ],
)
def test_bad_training_arguments_are_clean_errors(tmp_path, args, message):
    args = [_task() if a == "TASK" else a for a in args]
    r = cli("train", *SMALL, *args, "--steps", "2000", "--out", str(tmp_path / "r"))
    assert r.returncode == 2
    assert message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "r").exists() or not any((tmp_path / "r").iterdir())


def test_resume_from_a_corrupt_or_foreign_checkpoint_is_a_clean_error(tmp_path):
    run = tmp_path / "run"
    assert (
        cli("train", *SMALL, "--task", _task(), "--steps", "2000", "--out", str(run)).returncode
        == 0
    )
    st = run / "checkpoint.safetensors"
    st.write_bytes(st.read_bytes()[:100])
    r = cli("train", *SMALL, "--task", _task(), "--steps", "4000", "--out", str(run), "--resume")
    assert r.returncode == 2 and "corrupt" in r.stderr and "Traceback" not in r.stderr
    # A checkpoint made for another observation size.
    other = Agent(48, 2, RLConfig())
    checkpoint.save(
        run / "checkpoint",
        {
            "agent": agent_state(other),
            "epoch": 1,
            "env_steps": 2000,
            "spec": {"suite": "env1", "task": int(_task())},
            "torch_rng": [],
        },
    )
    r = cli("train", *SMALL, "--task", _task(), "--steps", "4000", "--out", str(run), "--resume")
    assert r.returncode == 2 and "size 48" in r.stderr and "has 60" in r.stderr
    (run / "checkpoint.json").write_text('{"format": "something-else"}')
    r = cli("train", *SMALL, "--task", _task(), "--steps", "4000", "--out", str(run), "--resume")
    assert r.returncode == 2 and "not a cmaml-ros checkpoint" in r.stderr


def test_ctrl_c_saves_a_checkpoint_and_exits_cleanly(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "cmaml_ros.cli",
            "train",
            *SMALL,
            "--task",
            _task(),
            "--steps",
            "400000",
            "--out",
            str(run),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.time() + 120
        while time.time() < deadline and not (  # a logged epoch, then its checkpoint
            (run / "metrics.csv").exists()
            and len(_rows(run)) >= 1
            and (run / "checkpoint.json").exists()
        ):
            time.sleep(0.2)
        assert (run / "checkpoint.json").exists()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    summary = json.loads((run / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    state = checkpoint.load(run / "checkpoint")
    assert state["epoch"] >= 1
    assert os.path.getsize(run / "curves.png") > 0


def test_goal1_trains_on_a_fresh_layout_every_episode(tmp_path):
    run = tmp_path / "goal1"
    r = cli(
        "train", *SMALL, "--suite", "goal1", "--task", "random", "--cost-limit", "25",
        "--steps", "2000", "--out", str(run),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "goal1" in r.stdout
    summary = json.loads((run / "summary.json").read_text())
    assert summary["task"] == "random" and summary["cost_limit"] == 25.0
    assert int(_rows(run)[-1]["env_steps"]) == 2000
    r = cli("train", *SMALL, "--suite", "goal1", "--task", "fresh", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "'random'" in r.stderr
