"""Tasks in lockstep on one env (`LockstepCollector`, `worker.run_tasks`) give, bit for bit,
what each task gives on an env of its own."""

import numpy as np
import pytest
import torch

from cmaml_ros.env import VectorEnv, task_suite
from cmaml_ros.meta.cmaml import MetaTrainer
from cmaml_ros.meta.profiles import load_profile
from cmaml_ros.meta.worker import lockstep_groups, run_serial, run_tasks
from cmaml_ros.rl.buffer import Batch, Collector, LockstepCollector
from cmaml_ros.rl.nets import CriticPair, GaussianPolicy

TASKS, SEEDS, N = [task_suite("env2").seeds[0], 26, 35], [4, 9, 1], 2
SHORT = {"max_episode_steps": 150}  # truncated episodes inside a rollout


def _assert_same_batch(a: Batch, b: Batch) -> None:
    for name in ("obs_norm", "act", "logp", "adv_r", "adv_c", "ret_r", "ret_c", "raw_obs"):
        assert torch.equal(getattr(a, name), getattr(b, name)), name
    for name in ("episode_returns", "episode_costs", "episode_lengths"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.cost_rate == b.cost_rate and a.held_steps == b.held_steps == 0


def _policies(obs_dim: int, equal: bool) -> list[GaussianPolicy]:
    torch.manual_seed(0)
    pols = [GaussianPolicy(obs_dim, 2, log_std=-0.5) for _ in TASKS]
    for k, p in enumerate(pols):
        with torch.no_grad():
            p.mean_net[-1].bias.fill_(0.5)  # circling: into hazards, so gated episodes end
            if equal:
                p.load_state_dict(pols[0].state_dict())
            else:  # as adapted copies: other weights, other normalisers
                for q in p.mean_net.parameters():
                    q.add_(0.2 * torch.randn_like(q))
                p.obs_norm.update(torch.randn(50, obs_dim) * (k + 1))
    return pols


@pytest.mark.parametrize("equal", [True, False], ids=["equal-policies", "per-task-policies"])
@pytest.mark.parametrize("budget", [None, 1.5], ids=["ungated", "gated"])
def test_lockstep_collector_equals_a_collector_per_task(equal, budget):
    big = VectorEnv(
        "env2", N * len(TASKS), tasks=[t for t in TASKS for _ in range(N)], config=SHORT
    )
    lock = LockstepCollector(big, len(TASKS), SEEDS, cost_budget=budget)
    own = [
        Collector(VectorEnv("env2", N, tasks=[t] * N, config=SHORT), seed=s, cost_budget=budget)
        for t, s in zip(TASKS, SEEDS, strict=True)
    ]
    pols = _policies(big.single_observation_space.shape[0], equal)
    torch.manual_seed(1)
    critics = [CriticPair(big.single_observation_space.shape[0]) for _ in TASKS]
    ended = terminal = 0
    for _ in range(2):  # the env's state carries over between epochs in both
        batches = lock.collect(pols, critics, 160)
        for g, col in enumerate(own):
            ref = col.collect(pols[g], critics[g], 160)
            _assert_same_batch(batches[g], ref)
            ended += len(ref.episode_lengths)
            terminal += int((ref.episode_lengths < SHORT["max_episode_steps"]).sum())
    assert ended > 0  # episodes ended inside the rollouts (bootstrapped truncations)
    if budget is not None:
        assert terminal > 0  # ... and gated, terminal ones
    big.close()
    for col in own:
        col.env.close()


def test_lockstep_collector_refuses_groups_that_do_not_split_the_slots():
    env = VectorEnv("env2", 5, tasks=[26] * 5)
    with pytest.raises(ValueError, match="do not split into 2 groups"):
        LockstepCollector(env, 2, [0, 1])
    with pytest.raises(ValueError, match="need 5 seeds"):
        LockstepCollector(env, 5, [0, 1])
    env.close()


def test_lockstep_groups_keep_job_order_and_bound_the_group_size():
    jobs = list(range(19))
    for workers in (1, 2, 3, 7):
        groups = lockstep_groups(jobs, workers)
        assert [j for g in groups for j in g] == jobs
        assert len(groups) >= min(workers, len(jobs)) and max(map(len, groups)) <= 8
        assert max(map(len, groups)) - min(map(len, groups)) <= 1
    assert lockstep_groups([], 2) == [] and lockstep_groups([5], 4) == [[5]]


def _trainer(tmp_path, **kw):
    prof = load_profile(
        "smoke", meta_batch=3, num_envs=2, steps_per_env=150, inner_steps=2, meta_iterations=1, **kw
    )
    return MetaTrainer("cmaml-trpo-lag", prof, tmp_path, workers=1)


def _assert_same_result(a, b) -> None:
    assert a.task == b.task
    for name in ("policy_grad", "eta_grad", "adapted_flat", "meta_obs", "meta_ret_c"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None and y is None) or torch.equal(x, y), name
    assert all(torch.equal(x, y) for x, y in zip(a.critic_grad, b.critic_grad, strict=True))
    assert a.norm_stats[0] == b.norm_stats[0]
    assert all(torch.equal(x, y) for x, y in zip(a.norm_stats[1:], b.norm_stats[1:], strict=True))
    for name in ("meta_return", "meta_cost", "adapted_return", "adapted_cost"):
        x, y = getattr(a, name), getattr(b, name)
        assert x == y or (np.isnan(x) and np.isnan(y)), name
    assert repr(a.inner) == repr(b.inner)  # (repr: exact, and NaN equals NaN)


def test_tasks_in_lockstep_give_each_task_s_own_result(tmp_path):
    jobs = _trainer(tmp_path).jobs(0)
    for j in jobs:
        j.meta_critic_data = True
    per_task = run_serial(jobs)
    for a, b in zip(run_tasks(jobs), per_task, strict=True):
        _assert_same_result(a, b)
    assert len({float(r.policy_grad.norm()) for r in per_task}) == 3  # three different tasks


def test_tasks_in_lockstep_must_share_the_env():
    from dataclasses import replace

    prof = load_profile("smoke", meta_batch=2, num_envs=2, steps_per_env=50, meta_iterations=1)
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        jobs = MetaTrainer("cmaml-trpo-lag", prof, d, workers=1).jobs(0)
    with pytest.raises(ValueError, match="must share steps_per_env"):
        run_tasks([jobs[0], replace(jobs[1], steps_per_env=60)])


def test_fine_tuning_runs_in_lockstep_give_each_run_s_own_rows(tmp_path):
    from cmaml_ros.meta.finetune import FinetuneJob, finetune_rl_config, run_finetune, run_finetunes
    from cmaml_ros.rl.algos import Agent, agent_state

    prof = load_profile("smoke", num_envs=2, steps_per_env=200)
    cfg = finetune_rl_config(prof, "trpo-lag")
    cfg.cost_budget = 1.5  # gated episodes end inside the rollouts
    agent = Agent(60, 2, cfg)
    with torch.no_grad():
        agent.policy.mean_net[-1].bias.fill_(0.5)  # circling: into hazards, through the gate
    init = agent_state(agent)
    jobs = [
        FinetuneJob("circling", init, "trpo-lag", cfg.to_dict(), "env2", False, t, s, 1, 2, 300)
        for t, s in ((TASKS[0], 0), (TASKS[2], 0), (TASKS[0], 1))
    ]
    jobs.append(  # a random init beside them
        FinetuneJob(
            "random", None, "trpo-lag", cfg.to_dict(), "env2", False, TASKS[1], 0, 1, 2, 300
        )
    )
    together = run_finetunes(jobs)
    alone = [run_finetune(j) for j in jobs]
    assert repr(together) == repr(alone)  # every row, every cell, exactly
    outcomes = {
        repr([(r["return"], r["cost"], r["episode_costs"]) for r in rows]) for rows in alone
    }
    assert len(outcomes) == 4  # four different runs
    ended = [c for rows in alone for r in rows for c in r["episode_costs"].split(";") if c != "-"]
    assert ended and all(float(c) <= cfg.cost_budget + 1 for c in ended)


def test_a_safety_filter_in_lockstep_gives_each_group_its_own_collectors_batch():
    """The lidar rule between the policies and the env: each group's batch, interventions
    included, equals its own Collector's under the same rule, bit for bit."""
    from cmaml_ros.env import suite_config
    from cmaml_ros.safety.filters import LidarRule

    rule = LidarRule(suite_config("env2"))
    big = VectorEnv(
        "env2", N * len(TASKS), tasks=[t for t in TASKS for _ in range(N)], config=SHORT
    )
    lock = LockstepCollector(big, len(TASKS), SEEDS, safety_filter=rule, intervention_cost=1.0)
    own = [
        Collector(
            VectorEnv("env2", N, tasks=[t] * N, config=SHORT),
            seed=s,
            safety_filter=rule,
            intervention_cost=1.0,
        )
        for t, s in zip(TASKS, SEEDS, strict=True)
    ]
    pols = _policies(big.single_observation_space.shape[0], False)
    torch.manual_seed(1)
    critics = [CriticPair(big.single_observation_space.shape[0]) for _ in TASKS]
    hits = 0
    for g, batch in enumerate(lock.collect(pols, critics, 160)):
        ref = own[g].collect(pols[g], critics[g], 160)
        _assert_same_batch(batch, ref)
        assert batch.interventions == ref.interventions
        hits += batch.interventions
    assert hits > 0  # the circling policies meet hazards: the rule acted
    big.close()
    for col in own:
        col.env.close()
