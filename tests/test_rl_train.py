"""Training end to end: learning, the CLI, run directories, checkpoints, Ctrl-C."""

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch
from clirun import cli

from cmaml_ros.env import task_suite
from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.algos import Agent, agent_state, make_optimizer
from cmaml_ros.rl.config import RLConfig


def test_a_trpo_lag_step_lowers_the_cost_surrogate_where_trpo_does_not():
    """One update on the same batch (costs grow with turning left, rewards with going
    forward; J_c = 20 > d = 5): with the PID's lambda (15 after one update at Ki = 1) the
    TRPO-Lag step moves down the cost surrogate; TRPO's step ignores it. (A learning run on
    the real world is docs/rl.md's, made by `history/scripts/single_task_runs.sh` at 94e7df2.)"""
    from batches import synthetic_batch

    def cost_surrogate_change(algo, **kw):
        cfg = RLConfig(algo=algo, cost_limit=5.0, seed=3, **kw)
        agent = Agent(8, 2, cfg)
        batch = synthetic_batch(agent.policy)
        stats = make_optimizer(algo, cfg).update(agent, batch)
        with torch.no_grad():
            ratio = torch.exp(agent.policy.log_prob(batch.obs_norm, batch.act) - batch.logp)
        return float((ratio * batch.adv_c).mean()), stats["lambda_"]

    trpo, _ = cost_surrogate_change("trpo")
    lag, lam = cost_surrogate_change(
        "trpo-lag", lambda_optimizer="pid", pid_kp=0.0, pid_ki=1.0, pid_kd=0.0
    )
    assert lam == pytest.approx(15.001)
    assert lag < 0.0 and lag < trpo - 0.01, (lag, trpo)
    # With a safety margin the multiplier aims at (1 - m) d = 3: the error is 17, not 15.
    _, lam = cost_surrogate_change(
        "trpo-lag", lambda_optimizer="pid", pid_kp=0.0, pid_ki=1.0, pid_kd=0.0, cost_margin=0.4
    )
    assert lam == pytest.approx(17.001)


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
            "argument --algo: invalid choice: 'sac' (choose from 'trpo', 'trpo-lag', 'cpo', 'ppo', 'ppo-lag')",
        ),
        (["--cost-limit", "-1", "--task", "TASK"], "--cost-limit must be a number >= 0"),
        (["--task", "2"], "task 2 is not in suite 'env1'"),
        (["--cost-margin", "1", "--task", "TASK"], "cost_margin must be in [0, 1), got 1.0"),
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


def test_an_update_in_its_own_process_equals_the_same_update_here():
    """UpdateProcess (the realtime learner's update, off the acting loop's GIL): the agent it
    returns is the one an update in this process makes, bit for bit; a failure is raised."""
    from batches import synthetic_batch

    from cmaml_ros.rl.update_process import UpdateError, UpdateProcess

    torch.set_num_threads(1)
    cfg = RLConfig(algo="trpo-lag", cost_limit=5.0, seed=3, lambda_optimizer="pid")
    agent = Agent(8, 2, cfg)
    batch = synthetic_batch(agent.policy)
    up = UpdateProcess(agent_state(agent), "trpo-lag")
    try:
        up.start(batch)
        with pytest.raises(RuntimeError, match="already running"):
            up.start(batch)
        state, stats = up.result(timeout_s=120)
        here = make_optimizer("trpo-lag", cfg).update(agent, batch)
        assert stats["lambda_"] == here["lambda_"]
        mine = agent_state(agent)
        for part in ("policy", "critics"):
            for k, v in mine[part].items():
                assert torch.equal(state[part][k], v), (part, k)
        assert state["lagrange"] == mine["lagrange"]
        up.start("not a batch")
        with pytest.raises(UpdateError, match="failed in its process"):
            up.result(timeout_s=120)
    finally:
        up.close()
    # it left when asked (exit code 0), not killed after close()'s timeout (-9): a learner's
    # Ctrl-C after an update once waited that timeout out every time
    assert not up.proc.is_alive() and up.proc.exitcode == 0


def test_realtime_priority_is_taken_or_refused_with_a_reason():
    """SCHED_FIFO for a control loop where the OS allows it; where it refuses, a warning that
    says what is needed, and the normal scheduler (in a child: never this test process)."""
    code = (
        "import os, sys\n"
        "from cmaml_ros.ros.sched import set_realtime_priority\n"
        "class Log:\n"
        "    def warning(self, m): print('WARN', m)\n"
        "    def info(self, m): print('INFO', m)\n"
        "ok = set_realtime_priority(5, Log())\n"
        "fifo = os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO\n"
        "print('OK' if ok == fifo else 'MISMATCH')\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "OK" in r.stdout, r.stdout + r.stderr
    assert "SCHED_FIFO at priority 5" in r.stdout or "needs CAP_SYS_NICE" in r.stdout


def test_time_slice_is_set_on_every_thread_and_not_inherited_by_the_update_process():
    """A short fair-scheduler slice for a loop (ros/sched.py): every thread of the process has it,
    a thread started later inherits it; the update process started from there with
    `reset_time_slice` as its child_init (as the learner node does) runs at the kernel's slice
    (and nice 10), not the loop's. Where the kernel lacks custom slices, a warning that says so
    and False (in a child: never this test process)."""
    code = (
        "import os, threading, torch\n"
        "from batches import synthetic_batch\n"
        "from cmaml_ros.rl.algos import Agent, agent_state\n"
        "from cmaml_ros.rl.config import RLConfig\n"
        "from cmaml_ros.rl.update_process import UpdateProcess\n"
        "from cmaml_ros.ros.sched import reset_time_slice, set_time_slice, time_slice_ns\n"
        "class Log:\n"
        "    def warning(self, m): print('WARN', m)\n"
        "    def info(self, m): print('INFO', m)\n"
        "ok = set_time_slice(300, Log())\n"
        "if ok:\n"
        "    tids = [int(t) for t in os.listdir('/proc/self/task')]\n"
        "    assert all(time_slice_ns(t) == 300_000 for t in tids), tids\n"
        "    got = []\n"
        "    t = threading.Thread(target=lambda: got.append(time_slice_ns(threading.get_native_id())))\n"
        "    t.start(); t.join()\n"
        "    assert got == [300_000], got\n"
        "    agent = Agent(8, 2, RLConfig(algo='trpo-lag', cost_limit=5.0, seed=3))\n"
        "    kernels = time_slice_ns(os.getppid())\n"
        "    up = UpdateProcess(agent_state(agent), 'trpo-lag', child_init=reset_time_slice)\n"
        "    try:\n"
        "        up.start(synthetic_batch(agent.policy)); up.result(timeout_s=120)\n"
        "        child = time_slice_ns(up.proc.pid)\n"
        "        assert child == kernels and kernels != 300_000, (child, kernels)\n"
        "        assert os.getpriority(os.PRIO_PROCESS, up.proc.pid) == 10\n"
        "    finally:\n"
        "        up.close()\n"
        "print('OK' if ok else 'OFF')\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([os.path.dirname(__file__), *sys.path])}
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=180, env=env
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "OK" in r.stdout or ("OFF" in r.stdout and "Linux >= 6.12" in r.stdout), r.stdout
    with pytest.raises(SystemExit, match=r"100\.\.100000"):
        from cmaml_ros.ros.sched import set_time_slice

        set_time_slice(50, None)


def _circling_agent(cfg: RLConfig) -> Agent:
    """An agent whose policy drives at [0.5, 0.5] everywhere, its noise negligible: on env2's
    first task it circles through hazards (~179 cost an episode)."""
    agent = Agent(60, 2, cfg)
    with torch.no_grad():
        last = agent.policy.mean_net[-1]
        last.weight.zero_()
        last.bias.fill_(0.5)
        agent.policy.log_std.fill_(-12.0)
    return agent


def test_a_cost_budget_ends_each_rollout_episode_terminal_at_most_1_above_it():
    """RLConfig.cost_budget (the early-terminated MDP, in process): circling at [0.5, 0.5] on
    this env2 task costs ~179 an episode; with the budget every episode of the rollout ends,
    terminal, by the step that passes it, so none costs more than budget + 1, and the steps
    after it are a new episode's. Without it the same rollout's episodes run on."""
    import numpy as np

    from cmaml_ros.env import VectorEnv
    from cmaml_ros.rl.buffer import Collector

    task = task_suite("env2").seeds[0]
    cfg = RLConfig(cost_budget=5.0, num_envs=2, steps_per_epoch=1200)
    cfg.validate()
    agent = _circling_agent(cfg)
    costs = {}
    for budget in (None, cfg.cost_budget):
        env = VectorEnv("env2", 2, tasks=[task, task])
        batch = Collector(env, seed=0, cost_budget=budget).collect(agent.policy, agent.critics, 600)
        costs[budget] = (list(batch.episode_costs), batch)
        env.close()
    gated, batch = costs[cfg.cost_budget]
    assert len(gated) >= 4 and all(cfg.cost_budget < c <= cfg.cost_budget + 1 for c in gated)
    assert not costs[None][0], "without the budget no 1000-step episode ends within 600 steps"
    # each gated end is terminal in the batch (not a truncation bootstrapped past the gate)
    assert float(batch.gae_inputs.done.sum()) == len(gated) and not batch.gae_inputs.trunc_at
    assert np.isfinite(batch.adv_r.numpy()).all()
    with pytest.raises(ValueError, match=r"cost_budget must be >= 0, got -1\.0"):
        RLConfig(cost_budget=-1.0).validate()


def test_the_rate_cost_measure_lets_lambda_see_how_often_the_gate_ends_episodes():
    """RLConfig.cost_measure = "rate": J_c is the rollout's cost per step over every step x
    the episode length. Circling through hazards under a gate at 5, each episode ends near 6,
    so "episode" sees J_c <= 6, while "rate" sees what a full episode at the rollout's rate
    costs (~50 here: each reset starts away from the hazard); the multiplier and CPO's
    constraint both take that J_c."""
    from cmaml_ros.env import VectorEnv
    from cmaml_ros.rl.algos import make_optimizer
    from cmaml_ros.rl.buffer import Collector

    task = task_suite("env2").seeds[0]
    seen = {}
    for measure in ("episode", "rate"):
        for algo in ("trpo-lag", "cpo"):
            cfg = RLConfig(algo=algo, cost_budget=5.0, num_envs=2, steps_per_epoch=1200)
            cfg.cost_measure = measure
            cfg.validate()
            agent = _circling_agent(cfg)
            env = VectorEnv("env2", 2, tasks=[task, task])
            batch = Collector(env, seed=0, cost_budget=5.0).collect(
                agent.policy, agent.critics, 600
            )
            env.close()
            make_optimizer(algo, cfg).update(agent, batch)
            seen[measure, algo] = agent.lagrange.last_jc
            expect = batch.mean_episode_cost if measure == "episode" else batch.cost_rate * 1000
            assert seen[measure, algo] == pytest.approx(expect)
    assert seen["episode", "trpo-lag"] <= 6.0 and seen["rate", "trpo-lag"] > 5 * 6.0
    with pytest.raises(ValueError, match="cost_measure must be episode or rate"):
        RLConfig(cost_measure="per-minute").validate()
