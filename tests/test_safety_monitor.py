"""The safety monitor through real processes: its e-stop, what the sim does under it, its forecast,
and the steps an e-stop holds kept out of learning.

Each test has its own ROS_DOMAIN_ID on localhost, ends every process it starts, and every
wait has a timeout."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from rosnodes import (
    SIM,
    _call_trigger,
    _env,
)
from rosproc import session, wait_until

from cmaml_ros.env.policies import goal_seeking_actions
from cmaml_ros.msgs_py import contract as C


def test_monitor_raises_and_clears_the_estop_and_the_sim_obeys(ros):
    import rclpy
    from std_msgs.msg import Bool

    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", *SIM, "-p", "estop_action:=hold")  # realtime's
    monitor = procs.start(
        "cmaml_ros.safety_monitor",
        "--ros-args",
        "-p",
        "cost_limit:=0.0",
        "-p",
        "estop_policy:=error",
        "-p",
        "clear_on_episode:=false",
        "-p",
        "allow_runtime_changes:=true",  # this test raises d at runtime
    )
    # both on the graph before the env asks the sim (a loaded machine starts them slowly: CI
    # once timed out waiting 20 s for the sim's parameter service)
    procs.wait_ready(sim)
    procs.wait_ready(monitor)
    with session():
        node = rclpy.create_node("estop_watch")
        inbox = Inbox(node)
        inbox.subscribe("e", Bool, "/" + C.ESTOP, C.LATCHED_QOS)
        env = _env()
        obs, _ = env.reset()
        estop = False
        cfg = env.cfg
        for _ in range(1500):  # steer into hazards: the hazard lidar as the goal
            seek = obs.copy()
            seek[:, 12:28] = obs[:, 28:44]
            obs, _, _, _, _info = env.step(goal_seeking_actions(seek, cfg))
            for _k, m in inbox.poll():
                estop = bool(m.data)
            if estop:
                break
        assert estop, "cost above d = 0 must trip the e-stop"

        def velocity(action):  # the velocimeter after one step
            return env.step(np.array([action]))[0][0, 3:6].copy()

        # The sim gets the (latched) e-stop a moment after this watcher: step until the
        # robot is held, then it must stay held under full throttle.
        assert wait_until(lambda: np.allclose(velocity([1.0, 1.0]), 0.0, atol=1e-9), 30, 0.0)
        held = [velocity([1.0, 1.0]) for _ in range(20)]
        assert np.allclose(held, 0.0, atol=1e-9), "the sim holds the robot while the e-stop is set"
        # Standing in a hazard the episode's cost keeps rising, so with d = 0 the monitor
        # would trip again at once; raise d first so that what is tested is the clear itself.
        cmd = ["param", "set", "/safety_monitor", "cost_limit", "1e6", "--timeout", "60"]
        r = subprocess.run(
            [sys.executable, "-m", "cmaml_ros.cli", *cmd],
            env=procs.env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0 and "set /safety_monitor cost_limit" in r.stdout, r.stderr
        assert _call_trigger("/" + C.CLEAR_ESTOP_SRV).success
        assert wait_until(lambda: any(not bool(m.data) for _k, m in inbox.poll()), 30)
        assert wait_until(lambda: np.abs(velocity([1.0, 0.0])).max() > 1e-3, 30, 0.0), (
            "cleared: the robot moves again"
        )
        env.close()
        node.destroy_node()


def test_the_cost_budget_warns_ahead_with_the_steps_left_until_d():
    from diagnostic_msgs.msg import DiagnosticStatus as DS

    from cmaml_ros.safety_monitor import CostBudget

    b = CostBudget(5.0, horizon=1000)
    assert b.steps_to_limit is None and b.level == DS.OK  # no cost yet: no forecast
    for k in range(1, 101):
        b.add(0.011, k)  # 1.1 in 100 steps
    # 354 more steps reach 4.994, 355 reach 5.005: d is passed 355 steps from now; by the
    # episode's end the cost would be 1.1 + 900 x 0.011 = 11
    assert b.steps_to_limit == 355 and b.projected == pytest.approx(11.0) and b.level == DS.WARN
    slow = CostBudget(5.0, horizon=1000)
    for k in range(1, 101):
        slow.add(0.001, k)  # 0.1 per 100 steps: d not within the episode
    assert slow.steps_to_limit is None and slow.level == DS.OK
    b.add(5.0, 101)
    assert b.steps_to_limit == 0 and b.level == DS.ERROR
    b.add(0.0, 0)  # a new episode's first frame
    assert b.cost == 0.0 and b.steps_to_limit is None


def test_in_lockstep_an_estop_ends_the_episode_with_a_terminal_step_and_nothing_frozen(ros):
    """The early-terminated MDP: the e-stopped step is terminal (its cost charged), the sim
    starts the next episode at once, and no step is ever held still for a learner to see."""
    from cmaml_ros.ros.calls import sim_stats

    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", *SIM)  # estop_action auto: end-episode in lockstep
    monitor = procs.start(
        "cmaml_ros.safety_monitor", "--ros-args", "-p", "cost_limit:=0.0", "-p", "estop_policy:=error"
    )  # fmt: skip
    procs.wait_ready(sim)
    procs.wait_ready(monitor)
    with session():
        env = _env()
        obs, _ = env.reset()
        ends = []
        for _ in range(3000):  # steer into hazards (the hazard lidar as the goal): d = 0 trips
            seek = obs.copy()
            seek[:, 12:28] = obs[:, 28:44]
            obs, _, term, trunc, info = env.step(goal_seeking_actions(seek, env.cfg))
            if term[0]:
                ends.append((int(info["episode"]["length"][0]), bool(trunc[0])))
            if len(ends) >= 2:
                break
        assert len(ends) >= 2, "cost above d = 0 ends episodes by e-stop"
        assert all(n < 1000 and not tr for n, tr in ends), ends  # terminal, not time-outs
        got: list[dict] = []  # sim/stats comes at 1 Hz: wait for one that counts both ends
        assert wait_until(lambda: int(got.append(sim_stats()) or got[-1]["estop_ends"]) >= 2, 30)
        env.close()
    assert int(got[-1]["estop_steps"]) == 0, got[-1]  # no step was ever held still


def test_steps_an_estop_holds_are_in_no_learning_batch(ros):
    """Realtime's e-stop holds the robot until cleared (estop_action hold): the sim marks those
    steps `held`, and the collector leaves them out of the batch; the step before a hold is
    terminal for learning, as a lockstep e-stop's is."""
    import rclpy
    import torch
    from std_msgs.msg import Bool

    from cmaml_ros.rl.buffer import Collector
    from cmaml_ros.rl.nets import CriticPair, GaussianPolicy

    _, procs = ros
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM, "-p", "estop_action:=hold"))
    with session():
        node = rclpy.create_node("estop_driver")
        pub = node.create_publisher(Bool, "/" + C.ESTOP, C.LATCHED_QOS)
        env = _env()
        seen: list[tuple[np.ndarray, bool]] = []  # (observation acted on, held) per step
        step = env.step

        def driven(actions):  # raise the e-stop at step 10, clear it after 25 held steps
            out = step(actions)
            held = bool(out[4]["held"][0])
            seen.append((last[0][0].astype(np.float32), held))
            last[0] = out[0].copy()
            if len(seen) == 10:
                pub.publish(Bool(data=True))
            if sum(h for _o, h in seen) == 25:
                pub.publish(Bool(data=False))
            return out

        torch.manual_seed(0)
        policy = GaussianPolicy(60, 2)
        collector = Collector(env, seed=0)
        last = [collector.obs.copy()]
        env.step = driven
        batch = collector.collect(policy, CriticPair(60), 400)
        env.close()
        node.destroy_node()
    held = np.array([h for _o, h in seen])
    at = np.flatnonzero(held)  # one hold: from after the e-stop to after its clear
    assert len(at) >= 25 and at[0] >= 10 and np.all(np.diff(at) == 1), at
    assert not held[-1], "cleared: the robot is driven again"
    assert batch.held_steps == held.sum() and batch.n == 400 - held.sum()
    kept = np.stack([o for o, h in seen if not h])
    assert np.array_equal(batch.raw_obs.numpy(), kept), "the kept samples, in order"
    assert batch.gae_inputs.done[at[0] - 1, 0] == 1.0, "the step before the hold is terminal"
    assert np.isfinite(batch.adv_r.numpy()).all() and batch.adv_r.shape == (batch.n,)
