"""The offline safe-RL round trip (issue 49): a real sim driven by a policy and recorded to a
real MCAP bag, the bag exported as DSRL's HDF5, a cost-aware behaviour clone (BC-Safe, rl/bc.py)
trained on it by `cmaml-ros offline-train`, and that policy deployed back through the deploy
node, whose commands are the clone's mean action on the frames it answers."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from clirun import cli_process
from rosproc import session, wait_recorded, wait_recorder_matched, wait_until

from cmaml_ros.env import task_suite
from cmaml_ros.msgs_py import contract as C

pytestmark = pytest.mark.e2e

TASK = task_suite("env2").seeds[0]
BUDGET = 2.0  # the sim's gate: the forward-driving episodes end gated, the idle one is safe
SIM = (
    "--ros-args", "-p", "suite:=env2", "-p", f"task:={TASK}", "-p", "mode:=lockstep",
    "-p", f"cost_budget:={BUDGET}",
)  # fmt: skip


def test_record_export_clone_the_safe_episodes_and_deploy_the_clone_back(ros, tmp_path):
    import h5py

    from cmaml_ros.learner.vector_env import RosVectorEnv
    from cmaml_ros.meta.finetune import load_init
    from cmaml_ros.rl.algos import agent_from_state

    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", *SIM)
    procs.wait_ready(sim)
    bag = tmp_path / "bag"
    rec = procs.start(
        "cmaml_ros.bags.recorder", "--ros-args", "-p", f"out:={bag}", "-p", "discover_s:=0.3",
        "-p", "topics:=['/step','/cmd_vel','/episode']",
    )  # fmt: skip
    # Two behaviours: forward and turning into hazards (gated, cost > 2), and turning on the
    # spot to the time limit (cost 0 on this layout), then a few steps left open.
    rng = np.random.default_rng(0)
    drive = [(1.0, 0.3)] * 210
    safe = [(0.0, float(rng.normal(0.3, 0.05))) for _ in range(1100)]
    actions = drive + safe + [(0.0, 0.0)] * 5
    costs, lengths = [], []
    with session():
        env = RosVectorEnv([""], suite="env2", timeout_s=20.0, node_name="roundtrip_env")
        wait_recorder_matched(env, extra_topics=["/episode"])
        env.reset()
        ep_cost, ep_len = 0.0, 0
        for a in actions:
            _o, _r, term, trunc, info = env.step(np.array([a]))
            ep_cost, ep_len = ep_cost + float(info["cost"][0]), ep_len + 1
            if term[0] or trunc[0]:
                costs.append(ep_cost)
                lengths.append(ep_len)
                ep_cost, ep_len = 0.0, 0
        n_ends = len(costs)
        wait_recorded(
            env.node,
            {"/cmd_vel": len(actions), "/step": 1 + len(actions) + 1, "/episode": 2 * n_ends},
        )
        env.close()
    assert procs.stop(rec) == 0
    d = BUDGET + 0.5  # the clone's d: the gated episodes (cost > 2) are above it
    safe_eps = [n for c, n in zip(costs, lengths, strict=True) if c <= d]
    assert any(c > d for c in costs) and safe_eps, costs

    r = cli_process("bag", "export", bag, "--format", "dsrl", "--out", tmp_path / "dsrl",
                    "--json", timeout=300, env=procs.env)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    data = tmp_path / "dsrl" / "dataset.hdf5"
    pol_dir = tmp_path / "bc"
    r = cli_process("offline-train", data, "--cost-limit", d, "--epochs", 30,
                    "--out", pol_dir, timeout=300, env=procs.env)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    report = json.loads((pol_dir / "report.json").read_text())
    assert report["episodes"] == n_ends and report["episodes_kept"] == len(safe_eps)
    assert report["steps_kept"] == sum(safe_eps)  # the safe behaviour's steps, no driving
    with h5py.File(data) as h:
        assert h["observations"].shape[0] == sum(lengths)
    assert report["final"]["mse"] < report["constant_mse"]
    name, state = load_init(str(pol_dir))
    assert name == "bc-safe"
    agent = agent_from_state(state, obs_dim=60)

    # Deployed back: the deploy node's commands are the clone's mean on each frame it answers.
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from cmaml_ros.msgs_py.convert import decode_step
    from cmaml_ros.ros.session import Inbox

    dep = procs.start(
        "cmaml_ros.deploy_node", "--ros-args", "-p", f"policy:={pol_dir}",
        "-p", "autostart:=true",
    )  # fmt: skip
    n = 100
    with session():
        node = rclpy.create_node("roundtrip_watch")
        inbox = Inbox(node)
        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        inbox.subscribe("cmd", TwistStamped, C.CMD_VEL, deep)
        inbox.subscribe("step", JointState, C.STEP, deep)
        cmds, frames = {}, {}

        def paired() -> list[int]:
            for k, m in inbox.poll():
                stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                if k == "cmd":
                    cmds[stamp] = (m.twist.linear.x, m.twist.angular.z)
                else:
                    frames[stamp] = decode_step(m)[0]
            return sorted(set(cmds) & set(frames))

        assert wait_until(lambda: len(paired()) >= n, 180), (len(cmds), len(frames))
        stamps = paired()[:n]
        node.destroy_node()
    procs.stop(dep)
    assert "configured: policy bc-safe" in procs.output(dep)
    # one frame at a time, as the node computes it (a batch's rows round differently)
    want = np.array(
        [agent.policy.act(torch.as_tensor(frames[s][None]), deterministic=True)[0][0].numpy()
         for s in stamps]
    ).astype(np.float64)  # fmt: skip
    got = np.array([cmds[s] for s in stamps])
    # the safe behaviour's commands (turn on the spot), not the driving one's (1.0, 0.3)
    assert np.abs(got[:, 0]).max() < 0.2 and np.abs(got[:, 1] - 0.3).max() < 0.2, got
    assert np.array_equal(got, want), np.abs(got - want).max()
