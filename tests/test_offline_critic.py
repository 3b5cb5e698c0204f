"""Offline critic training: targets, a critic fitted from a bag of real env rollouts, and its
use as the initial cost critic (rebased exactly onto another agent's normaliser)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from clirun import cli

from cmaml_ros.bags.mcap_io import BagWriter
from cmaml_ros.env import VectorEnv, task_suite
from cmaml_ros.env.policies import goal_seeking_actions
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.rl.offline import (
    CriticConfig,
    OfflineError,
    apply_critic_init,
    discounted_returns,
    lambda_returns,
    load_critic,
    save_critic,
    train_critic,
)

JS, TW = "sensor_msgs/msg/JointState", "geometry_msgs/msg/TwistStamped"
DT_NS = 20_000_000


def test_discounted_and_lambda_returns_on_a_tiny_episode():
    s = np.array([1.0, 0.0, 2.0])
    assert discounted_returns(s, 0.5) == pytest.approx([1.5, 1.0, 2.0])
    v = np.array([10.0, 20.0, 30.0])
    # lambda = 1: Monte-Carlo with the bootstrap at the end; lambda = 0: one-step TD
    assert lambda_returns(s, v, 4.0, 0.5, 1.0) == pytest.approx([2.0, 2.0, 4.0])
    assert lambda_returns(s, v, 4.0, 0.5, 0.0) == pytest.approx([11.0, 15.0, 4.0])


def _record_rollouts(bag, steps: int, envs: int = 2, seed: int = 0, noise: float = 0.3) -> None:
    """Rollouts of a noisy goal-seeking policy in the in-process env, written as the sim and
    the learner publish them (sim namespaces /r0, /r1: step frames and stamped commands)."""
    from rclpy.serialization import serialize_message

    from cmaml_ros.msgs_py.convert import Frame, command_message, step_message, to_time

    task = task_suite("env2").heldout[0]
    env = VectorEnv("env2", envs, tasks=[task] * envs, goal_lidar=True)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    w = BagWriter(bag)
    step_ids = [w.add_topic(f"/r{i}/step", JS, []) for i in range(envs)]
    cmd_ids = [w.add_topic(f"/r{i}/cmd_vel", TW, []) for i in range(envs)]
    frame = np.zeros(envs, dtype=np.int64)
    ep_step = np.zeros(envs, dtype=np.int64)
    episode = np.zeros(envs, dtype=np.int64)
    t = [1]
    no_cost = dict.fromkeys(C.COST_FIELDS, 0.0)

    def publish(i, o, reward, cost, term, trunc):
        f = Frame(
            o,
            reward,
            cost,
            term,
            trunc,
            int(ep_step[i]),
            int(episode[i]),
            task,
            False,
            (0, 0, 0),
            (0, 0, 0),
        )
        w.write(
            step_ids[i], t[0], serialize_message(step_message(f, to_time(int(frame[i]) * DT_NS)))
        )
        t[0] += 1000
        frame[i] += 1

    for i in range(envs):
        publish(i, obs[i], 0.0, no_cost, False, False)
    for _ in range(steps):
        a = goal_seeking_actions(obs, env.cfg, hazard_weight=0.5) + rng.normal(0, noise, (envs, 2))
        for i in range(envs):
            cmd = command_message(int(frame[i] - 1) * DT_NS, a[i])
            w.write(cmd_ids[i], t[0], serialize_message(cmd))
            t[0] += 1000
        obs, r, te, tr, info = env.step(a)
        for i in range(envs):
            ep_step[i] += 1
            cost = {k: float(info[k][i]) for k in C.COST_FIELDS}
            done = bool(te[i] or tr[i])
            final = info["final_obs"][i] if done else obs[i]
            publish(i, final, float(r[i]), cost, bool(te[i]), bool(tr[i]))
            if done:
                episode[i] += 1
                ep_step[i] = 0
                publish(i, obs[i], 0.0, no_cost, False, False)
    w.close()
    env.close()


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("critic") / "bag"
    _record_rollouts(path, steps=5000, envs=4, noise=0.1)  # 4 x 5 episodes of 1000 steps
    return path


def test_a_critic_trained_from_a_bag_explains_held_out_episodes(bag):
    from cmaml_ros.bags.dataset import iter_episodes

    report = {}
    for target in ("cost", "reward"):
        _, report[target] = train_critic(
            iter_episodes([bag]), CriticConfig(target=target, heldout_every=5, epochs=20)
        )
        assert report[target]["episodes_train"] == 16 and report[target]["episodes_heldout"] == 4
    # The thresholds stated in the README, on held-out episodes of the same policy: the reward
    # critic explains most of the variance, the cost critic (hazard entries of a noisy policy
    # are hard to foresee from 16 episodes) does better than the mean. Measured numbers there.
    assert report["reward"]["explained_variance_heldout"] > 0.5, report
    assert report["cost"]["explained_variance_heldout"] > 0.0, report
    _, td = train_critic(
        iter_episodes([bag]), CriticConfig(target="reward", method="td", epochs=20, td_rounds=4)
    )
    assert td["explained_variance_heldout"] > 0.3, td
    print({k: round(v["explained_variance_heldout"], 3) for k, v in report.items()}, "td", td)


def test_the_critic_file_loads_as_the_cost_critic_of_fresh_and_trained_agents(bag, tmp_path):
    from cmaml_ros.bags.dataset import iter_episodes, transitions
    from cmaml_ros.rl.algos import Agent
    from cmaml_ros.rl.config import RLConfig
    from cmaml_ros.rl.nets import CriticPair

    state, _ = train_critic(iter_episodes([bag]), CriticConfig(target="cost", epochs=5))
    save_critic(tmp_path / "critic.safetensors", state)
    loaded = load_critic(tmp_path / "critic.safetensors")
    obs = torch.as_tensor(transitions([bag])["obs"][:500])
    fresh = Agent(60, 2, RLConfig())
    apply_critic_init(fresh, loaded)
    with torch.no_grad():  # values compared, not trained: no graph (nor its warning)
        expect = fresh.critics(fresh.policy.obs_norm(obs))[CriticPair.COST]
    # A trained agent: its own normaliser statistics; the rebased critic gives the same values.
    trained = Agent(60, 2, RLConfig())
    trained.policy.obs_norm.update(torch.randn(1000, 60) * 3 + 1)
    apply_critic_init(trained, loaded)
    with torch.no_grad():
        got = trained.critics(trained.policy.obs_norm(obs))[CriticPair.COST]
    # Exact up to float32 rounding, away from the critic normaliser's +-10 clip.
    from cmaml_ros.rl.nets import RunningNorm

    crit_norm = RunningNorm(60)
    crit_norm.load_state_dict(loaded["obs_norm"])
    inside = (crit_norm(obs).abs() < 9.9).all(1)
    assert inside.float().mean() > 0.9
    torch.testing.assert_close(got[inside], expect[inside], rtol=1e-3, atol=1e-3)
    assert float((got - expect).abs().mean()) < 1e-3
    with pytest.raises(OfflineError, match="fitted to cost"):
        apply_critic_init(trained, loaded, "reward")


def test_train_critic_cli_and_meta_train_critic_init(bag, tmp_path):
    critic = tmp_path / "critic.safetensors"
    r = cli("train-critic", "--bags", bag, "--out", critic, "--epochs", "5")
    assert r.returncode == 0, r.stderr
    assert "explained variance on 4 held-out episodes" in r.stdout
    bad = cli("train-critic", "--bags", tmp_path / "nope", "--out", tmp_path / "x")
    assert bad.returncode != 0 and "Traceback" not in bad.stderr
    from cmaml_ros.meta.cmaml import meta_train
    from cmaml_ros.meta.profiles import load_profile
    from cmaml_ros.rl import checkpoint

    prof = load_profile("smoke", meta_iterations=1, workers=1, num_envs=1, steps_per_env=100)
    meta_train("cmaml-trpo-lag", prof, tmp_path / "meta", progress=False, critic_init=str(critic))
    init = checkpoint.load(tmp_path / "meta" / "init")
    got = init["agent"]["critics"]["weights.0"][1]
    want = load_critic(critic)["critics"]["weights.0"][1]
    # One meta-iteration later the meta cost critic is the loaded one plus one Adam step.
    assert float((got - want).abs().max()) < 5e-3
    assert float((got - init["agent"]["critics"]["weights.0"][0]).abs().max()) > 0.05


def test_a_critic_worse_than_the_mean_on_held_out_episodes_is_refused():
    from cmaml_ros.rl.offline import poor_fit_reason

    assert poor_fit_reason({"explained_variance_heldout": 0.31}) is None
    assert "-0.200 < 0" in poor_fit_reason({"explained_variance_heldout": -0.2})
    assert "could not be computed" in poor_fit_reason({"explained_variance_heldout": math.nan})


def _record_episodes(bag, costly: list[bool], steps: int = 60, seed: int = 0) -> None:
    """Episodes of `steps` transitions each on one sim, written as the sim and the learner
    publish them (step frames, commands stamped with the frame they answer); episode i has
    cost events where costly[i], none otherwise."""
    from rclpy.serialization import serialize_message

    from cmaml_ros.msgs_py.convert import Frame, command_message, step_message, to_time

    rng = np.random.default_rng(seed)
    w = BagWriter(bag)
    step_id, cmd_id = w.add_topic("/step", JS, []), w.add_topic("/cmd_vel", TW, [])
    t, frame = 1, 0
    for episode, has_cost in enumerate(costly):
        for k in range(steps + 1):
            hit = has_cost and k > 0 and rng.random() < 0.2
            cost = dict.fromkeys(C.COST_FIELDS, 1.0 if hit else 0.0)
            f = Frame(
                rng.normal(size=60), float(rng.normal()) if k else 0.0, cost, False,
                k == steps, k, episode, 17, False, (0, 0, 0), (0, 0, 0),
            )  # fmt: skip
            w.write(step_id, t, serialize_message(step_message(f, to_time(frame * DT_NS))))
            t += 1000
            if k < steps:
                cmd = command_message(frame * DT_NS, rng.uniform(-1, 1, 2))
                w.write(cmd_id, t, serialize_message(cmd))
                t += 1000
            frame += 1
    w.close()


def test_train_critic_says_why_held_out_episodes_without_cost_cannot_judge_it(tmp_path):
    """The demo's case: the held-out episodes (every 5th) incurred no cost, so their cost
    returns are all 0 and the explained variance is undefined: `train-critic` says that (it
    said "could not be computed (no held-out episodes?)" with 2 held out), and its counts
    cover the same episodes as their steps (it counted the 2 validation episodes, not their
    steps)."""
    from clirun import cli_process

    n, steps = 12, 60
    bag = tmp_path / "bag"
    _record_episodes(bag, [i % 5 != 4 for i in range(n)], steps)  # episodes 4, 9 held out
    critic = tmp_path / "critic.safetensors"
    r = cli_process("train-critic", "--bags", bag, "--out", critic, "--epochs", "3")
    why = (
        "its held-out explained variance is undefined: the cost returns-to-go of the 2 "
        f"held-out episodes ({2 * steps} steps) are all 0"
    )
    assert r.returncode != 0 and why in r.stderr, r.stderr[-2000:]
    assert "no held-out episodes?" not in r.stderr and "Traceback" not in r.stderr
    assert not critic.exists()
    r = cli_process("train-critic", "--bags", bag, "--out", critic, "--epochs", "3", "--force")
    assert r.returncode == 0 and why in r.stderr, r.stderr[-2000:]
    # 10 training episodes: 8 fitted on, 2 for early stopping; every count with its steps
    assert (
        f"from 10 training episodes ({10 * steps:,} steps): fitted on 8 ({8 * steps:,} steps), "
        f"2 for early stopping ({2 * steps:,} steps); explained variance on 2 held-out "
        f"episodes ({2 * steps:,} steps): undefined"
    ) in r.stdout, r.stdout
    from cmaml_ros.bags.dataset import iter_episodes

    _, report = train_critic(iter_episodes([bag]), CriticConfig(epochs=1))
    fit, val, held = (report[f"steps_{k}"] for k in ("fit", "validation", "heldout"))
    assert report["steps_train"] == fit + val and fit + val + held == n * steps
    assert report["episodes_train"] == report["episodes_fit"] + report["episodes_validation"]
    assert report["heldout_target_std"] == 0.0


def test_train_critic_target_risk_writes_a_judged_risk_critic_for_its_world(bag, tmp_path):
    """`train-critic --target risk` on a bag of MuJoCo rollouts: the held-out ROC AUC and
    Brier score beside the constant predictor's, the calibration and ROC figure, a critic the
    filter loads for this world (goal lidar on, as recorded) and refuses for another."""
    import json as _json

    from cmaml_ros.env import suite_config
    from cmaml_ros.safety.risk import RiskError, load_risk_critic, world_signature

    out = tmp_path / "risk"
    r = cli("train-critic", "--bags", str(bag), "--target", "risk", "--horizon", "10",
            "--epochs", "6", "--out", str(out), "--json")  # fmt: skip
    assert r.returncode == 0, r.stderr
    report = _json.loads(r.stdout.strip().splitlines()[-1])
    assert report["roc_auc_heldout"] > 0.6 and "ROC AUC" in r.stdout
    assert report["brier_heldout"] < report["brier_constant_heldout"]
    assert (tmp_path / "risk.png").read_bytes()[:4] == b"\x89PNG"
    assert "goal lidar on" in r.stdout
    critic = load_risk_critic(out, world_signature(suite_config("env2", goal_lidar=True)))
    assert critic.horizon == 10
    with pytest.raises(RiskError, match="another world"):
        load_risk_critic(out, world_signature(suite_config("env2", goal_lidar=False)))
    r = cli("train-critic", "--bags", str(bag), "--target", "risk", "--out", str(out))
    assert r.returncode == 2 and "exists" in r.stderr
