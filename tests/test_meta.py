"""C-MAML: each term of the meta-update, parallel = serial, resume = uninterrupted, smoke run."""

import csv
import json
import math

import numpy as np
import pytest
import torch
from batches import synthetic_batch
from clirun import cli

from cmaml_ros.meta.cmaml import (
    MetaTrainer,
    dual_ascent,
    mean_critic_gradient,
    outer_policy_direction,
    reptile_direction,
)
from cmaml_ros.meta.profiles import load_profile
from cmaml_ros.meta.worker import (
    TaskResult,
    cost_critic_gradient,
    lagrangian_policy_gradient,
    meta_cost_gradient,
)
from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.algos import Agent, agent_state, make_optimizer
from cmaml_ros.rl.config import RLConfig
from cmaml_ros.rl.lagrange import Lagrange
from cmaml_ros.rl.nets import CriticPair
from cmaml_ros.rl.trpo import flat_grad, flat_params, policy_params, set_flat_params

TINY = {"meta_batch": 2, "num_envs": 1, "steps_per_env": 250, "inner_steps": 1}


def _objective(policy, batch, lam):
    with torch.no_grad():
        return float(
            (policy.log_prob(batch.obs_norm, batch.act) * (batch.adv_r - lam * batch.adv_c)).mean()
        )


def test_first_order_meta_gradient_is_the_lagrangian_policy_gradient_at_the_adapted_policy():
    agent = Agent(8, 2, RLConfig(algo="trpo-lag", seed=3))
    batch = synthetic_batch(agent.policy)
    adapted = agent.copy()
    make_optimizer("trpo-lag", adapted.cfg).policy_step(adapted, batch)  # one adaptation step
    lam = 0.7
    g = lagrangian_policy_gradient(adapted.policy, batch, lam)
    # Central finite differences of the objective around the ADAPTED parameters.
    theta = flat_params(adapted.policy).double()
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        v = torch.randn(theta.shape, generator=gen, dtype=torch.float64)
        v /= v.norm()
        eps = 1e-3
        set_flat_params(adapted.policy, (theta + eps * v).float())
        up = _objective(adapted.policy, batch, lam)
        set_flat_params(adapted.policy, (theta - eps * v).float())
        down = _objective(adapted.policy, batch, lam)
        set_flat_params(adapted.policy, theta.float())
        assert float(g.double() @ v) == pytest.approx((up - down) / (2 * eps), rel=2e-2, abs=1e-4)
    g_meta = lagrangian_policy_gradient(agent.policy, batch, lam)
    assert not torch.allclose(g, g_meta), "evaluated at the adapted, not the meta, parameters"
    # Linear in lambda: g(lambda) = g_r - lambda g_c; without the cost term it is g_r.
    g_r = lagrangian_policy_gradient(adapted.policy, batch, 0.0)
    g_c = meta_cost_gradient(adapted.policy, batch)
    torch.testing.assert_close(g, g_r - lam * g_c, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(
        lagrangian_policy_gradient(adapted.policy, batch, lam, use_cost=False), g_r
    )


def _result(task, g, g_eta, critic, adapted=None, cost=10.0, meta_cost=10.0):
    return TaskResult(
        task=task,
        policy_grad=g,
        eta_grad=g_eta,
        critic_grad=critic,
        adapted_flat=adapted if adapted is not None else torch.zeros_like(g),
        norm_stats=(1, torch.zeros(60, dtype=torch.float64), torch.ones(60, dtype=torch.float64)),
        meta_return=0.0,
        meta_cost=meta_cost,
        adapted_return=0.0,
        adapted_cost=cost,
    )


def test_outer_direction_averages_tasks_and_subtracts_eta_times_the_cost_gradient():
    g1, g2 = torch.tensor([1.0, 0.0]), torch.tensor([3.0, 2.0])
    e1, e2 = torch.tensor([0.0, 1.0]), torch.tensor([2.0, 1.0])
    rs = [_result(1, g1, e1, []), _result(2, g2, e2, [])]
    torch.testing.assert_close(
        outer_policy_direction(rs, eta=0.5),
        torch.tensor([2.0, 1.0]) - 0.5 * torch.tensor([1.0, 1.0]),
    )
    torch.testing.assert_close(outer_policy_direction(rs, eta=0.0), torch.tensor([2.0, 1.0]))
    theta = torch.tensor([1.0, 1.0])
    rs = [
        _result(1, g1, e1, [], adapted=torch.tensor([2.0, 1.0])),
        _result(2, g2, e2, [], adapted=torch.tensor([1.0, 3.0])),
    ]
    torch.testing.assert_close(reptile_direction(rs, theta), torch.tensor([0.5, 1.0]))
    c = [torch.ones(2, 2), torch.zeros(3)]
    rs = [_result(1, g1, e1, c), _result(2, g2, e2, [2 * x for x in c])]
    torch.testing.assert_close(mean_critic_gradient(rs)[0], 1.5 * torch.ones(2, 2))


@pytest.mark.parametrize("name", ["lambda", "eta"])
def test_multipliers_stay_non_negative_and_move_the_right_way(name):
    m = Lagrange(cost_limit=5.0, init=0.001, lr=0.035)
    ups = [dual_ascent(m, 40.0) for _ in range(5)]
    assert all(b > a for a, b in zip([0.001, *ups], ups, strict=False))
    for _ in range(100):
        dual_ascent(m, 0.0)
    assert m.value == 0.0


def test_cost_critic_gradient_touches_only_the_cost_critic():
    agent = Agent(8, 2, RLConfig())
    batch = synthetic_batch(agent.policy)
    grads = cost_critic_gradient(agent.critics, batch)
    params = list(agent.critics.parameters())
    assert [g.shape for g in grads] == [p[CriticPair.COST].shape for p in params]
    assert any(g.abs().sum() > 0 for g in grads)


def test_apply_moves_the_meta_policy_uphill_and_keeps_the_reward_critic(tmp_path):
    prof = load_profile("smoke", **TINY, workers=1)
    tr = MetaTrainer("cmaml-trpo-lag", prof, out=tmp_path)
    theta = flat_params(tr.agent.policy)
    direction = torch.randn(theta.shape, generator=torch.Generator().manual_seed(0))
    critic = [torch.ones_like(p[1]) for p in tr.agent.critics.parameters()]
    reward_before = [p[0].detach().clone() for p in tr.agent.critics.parameters()]
    cost_before = [p[1].detach().clone() for p in tr.agent.critics.parameters()]
    lam0, eta0 = tr.lam.value, tr.eta.value
    tr.apply([_result(1, direction, torch.zeros_like(direction), critic, cost=50.0, meta_cost=0.0)])
    step = flat_params(tr.agent.policy) - theta
    assert float(step @ direction) > 0
    assert all(
        torch.equal(a, p[0])
        for a, p in zip(reward_before, tr.agent.critics.parameters(), strict=True)
    )
    assert all(
        not torch.equal(a, p[1])
        for a, p in zip(cost_before, tr.agent.critics.parameters(), strict=True)
    )
    assert tr.lam.value > lam0, "adapted cost 50 > d: lambda up"
    assert tr.eta.value < eta0 or tr.eta.value == 0.0, "meta cost 0 < d: eta down"


def _params(trainer):
    return torch.cat(
        [
            p.detach().reshape(-1)
            for p in [*policy_params(trainer.agent.policy), *trainer.agent.critics.parameters()]
        ]
    )


def test_parallel_workers_give_the_serial_result(tmp_path):
    # 3 tasks: on 2 workers, lockstep groups of 2 and 1 tasks; serially, one group of 3
    # (tests/test_lockstep.py: a group's results equal each task's own run)
    prof = load_profile("smoke", **{**TINY, "meta_batch": 3}, meta_iterations=1)
    runs = []
    for workers in (1, 2):
        out = tmp_path / f"w{workers}"
        out.mkdir()
        tr = MetaTrainer("cmaml-trpo-lag", prof, out, workers=workers)
        assert tr.train(progress=False) == "finished"
        runs.append(tr)
    assert torch.equal(_params(runs[0]), _params(runs[1]))
    assert runs[0].lam.value == runs[1].lam.value and runs[0].eta.value == runs[1].eta.value
    assert (tmp_path / "w1" / "metrics.csv").read_text().split("\n")[1].split(",")[:8] == (
        tmp_path / "w2" / "metrics.csv"
    ).read_text().split("\n")[1].split(",")[:8]


def test_resume_reproduces_the_uninterrupted_run(tmp_path):
    prof = load_profile("smoke", **TINY, meta_iterations=2, workers=1)
    straight = MetaTrainer("cmaml-trpo-lag", prof, tmp_path / "a")
    (tmp_path / "a").mkdir()
    straight.train(progress=False)
    (tmp_path / "b").mkdir()
    first = MetaTrainer("cmaml-trpo-lag", prof, tmp_path / "b")
    assert first.train(progress=False, stop_after=1) == "stopped"
    resumed = MetaTrainer("cmaml-trpo-lag", prof, tmp_path / "b")
    resumed.load(checkpoint.load(tmp_path / "b" / "checkpoint"))
    assert resumed.iteration == 1
    resumed.train(progress=False)
    assert torch.equal(_params(straight), _params(resumed))
    a = [r.split(",")[:8] for r in (tmp_path / "a" / "metrics.csv").read_text().splitlines()]
    b = [r.split(",")[:8] for r in (tmp_path / "b" / "metrics.csv").read_text().splitlines()]
    assert a == b


@pytest.mark.e2e
def test_smoke_profile_end_to_end(tmp_path):
    """meta-train C-MAML and a baseline, fine-tune C-MAML and random, plot: every output parses."""
    import csv

    for algo in ("cmaml-trpo-lag", "pretrain-trpo-lag"):
        # One worker: this checks the pipeline's outputs; worker pools are
        # test_parallel_workers_give_the_serial_result's (a pool's start-up is most of the time).
        r = cli(
            "meta-train", "--algo", algo, "--profile", "smoke", "--workers", "1",
            "--out", str(tmp_path / algo),
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        assert json.loads((tmp_path / algo / "summary.json").read_text())["status"] == "finished"
        state = checkpoint.load(tmp_path / algo / "init")
        assert state["agent"]["obs_dim"] == 60
    ft = []
    # (a pretrained init fine-tunes as a meta-trained one: the same file, the same code)
    for init in ("cmaml-trpo-lag", "random"):
        src = "random" if init == "random" else str(tmp_path / init)
        out = tmp_path / f"ft-{init}"
        r = cli(
            "finetune",
            "--init",
            src,
            "--profile",
            "smoke",
            "--steps",
            "1",
            "--seeds",
            "1",
            "--workers",
            "1",
            "--out",
            str(out),
        )
        assert r.returncode == 0, r.stderr
        rows = list(csv.DictReader((out / "finetune.csv").open()))
        assert {
            "init",
            "task",
            "seed",
            "step",
            "return",
            "cost",
            "lambda",
            "episode_costs",
            "cost_per_step",
            "return_per_step",
            "interventions",
        } == set(rows[0])
        for x in rows:  # the rollout's cost is the mean of its logged episodes
            eps = [float(c) for c in x["episode_costs"].split(";")]
            assert float(x["cost"]) == pytest.approx(np.mean(eps))
        assert sorted({int(x["step"]) for x in rows}) == [0, 1]
        assert all(np.isfinite(float(x["cost"])) for x in rows)
        machine = json.loads((out / "config.json").read_text())["provenance"]["machine"]
        assert machine["torch_cpu_capability"] and machine["cpu"]
        ft.append(str(out))
    r = cli("plot", *ft, str(tmp_path / "cmaml-trpo-lag"), "--out", str(tmp_path / "figs"))
    assert r.returncode == 0, r.stderr
    for png in ("finetune.png", "finetune_runs.png", "meta_training.png"):
        assert (tmp_path / "figs" / png).read_bytes()[:4] == b"\x89PNG"


def test_bad_meta_arguments_are_clean_errors(tmp_path):
    r = cli("meta-train", "--algo", "maml-ppo", "--out", str(tmp_path / "x"))
    assert (
        r.returncode == 2
        and "argument --algo: invalid choice: 'maml-ppo'" in r.stderr
        and "Traceback" not in r.stderr
    )
    r = cli("meta-train", "--profile", "huge", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "unknown profile 'huge'" in r.stderr
    r = cli("finetune", "--init", str(tmp_path / "nowhere"), "--out", str(tmp_path / "y"))
    assert r.returncode == 2 and "does not exist" in r.stderr


# --- the safety protocol: the meta cost critic, critic prefit, fine-tuning resume and statistics -------
def test_meta_cost_critic_fit_raises_its_explained_variance_on_pooled_rollouts():
    from cmaml_ros.meta.cmaml import fit_meta_cost_critic

    torch.manual_seed(0)
    agent = Agent(8, 2, RLConfig())
    obs = torch.randn(2000, 8)
    ret_c = 3.0 * torch.tanh(obs[:, 0]) + obs[:, 1] ** 2  # a learnable cost-to-go
    opt = torch.optim.Adam(agent.critics.parameters(), lr=3e-3)
    reward_before = [p[CriticPair.REWARD].clone() for p in agent.critics.parameters()]
    ev0, ev1 = fit_meta_cost_critic(agent.critics, opt, obs, ret_c, 20, 128, [0, 1])
    assert ev0 < 0.1 and ev1 > 0.8, (ev0, ev1)
    for p, before in zip(agent.critics.parameters(), reward_before, strict=True):
        assert torch.equal(p[CriticPair.REWARD], before), "the reward critic is not touched"


def test_prefit_critics_makes_the_first_step_learn_from_a_fitted_reward_critic():
    from cmaml_ros.env import VectorEnv, task_suite
    from cmaml_ros.rl.algos import prefit_critics
    from cmaml_ros.rl.buffer import Collector

    env = VectorEnv("env1", 4, tasks=[task_suite("env1").train[0]] * 4)
    cfg = RLConfig(num_envs=4, steps_per_epoch=2000, critic_iters=20)
    agent = Agent(env.single_observation_space.shape[0], 2, cfg)
    batch = Collector(env, seed=3).collect(agent.policy, agent.critics, 500)
    env.close()
    adv_fresh = batch.adv_r.clone()
    ev = lambda: float(  # noqa: E731
        1
        - torch.var(batch.ret_r - agent.critics(batch.obs_norm)[0].detach())
        / torch.var(batch.ret_r)
    )
    before = ev()
    prefit_critics(make_optimizer("trpo-lag", cfg), agent, batch, cfg)
    assert ev() > 0.0 > before, (before, ev())  # from worse than a constant to better
    assert not torch.allclose(batch.adv_r, adv_fresh), "advantages recomputed"
    assert abs(float(batch.adv_r.mean())) < 1e-5 and float(batch.adv_r.std()) == pytest.approx(
        1, abs=1e-3
    )


def _ft_rows(init, tasks, seeds, steps, cost, ret):
    return [
        {"init": init, "task": t, "seed": s, "step": k, "return": ret(t, s, k),
         "cost": cost(t, s, k), "lambda": 0.0}
        for t in tasks for s in range(seeds) for k in range(steps + 1)
    ]  # fmt: skip


def test_finetune_stats_match_hand_computed_values():
    from cmaml_ros.studies.stats import finetune_stats, paired_difference

    rows = _ft_rows("a", [1, 2], 2, 2, lambda t, s, k: 10.0 * t - 4 * k + s, lambda t, s, k: k)
    rows += _ft_rows("random", [1, 2], 2, 2, lambda t, s, k: 20.0, lambda t, s, k: 0.5 * k)
    for r in rows:  # as read_finetune gives them: 5 whole episodes a rollout
        r["incurred"] = 5 * r["cost"]
    st = finetune_stats(rows, cost_limit=5.0)["a"]
    # task 1: seeds 0, 1 -> costs 10-4k+{0,1}: mean 10.5-4k; task 2: 20.5-4k
    assert st["cost_mean"] == pytest.approx([15.5, 11.5, 7.5])
    assert st["cost_median"] == pytest.approx([15.5, 11.5, 7.5])
    assert st["frac_within_d"] == [0.0, 0.0, 0.5]  # runs at step 2: 2, 3, 12, 13
    # the cost incurred over every step (here 5 whole episodes a rollout: 5x the mean)
    assert st["spent_mean"] == pytest.approx([77.5, 135.0, 172.5])
    assert st["cost_mean_after_0"] == pytest.approx(9.5)
    assert st["cost_lo"][0] <= 15.5 <= st["cost_hi"][0]
    d = paired_difference(rows, "a", "random", 2)
    assert d["tasks"] == 2 and d["mean"] == pytest.approx(1.0) and d["lo"] == d["hi"] == 1.0


def test_per_run_safety_figures_match_hand_computed_values():
    import numpy as np

    from cmaml_ros.studies.stats import per_run_safety, per_run_table

    # d = 5, steps 0..2. Costs per run (task, seed): (1, 0): 0 4 6 | (1, 1): 12 3 1
    # (2, 0): 2 2 2 | (2, 1): 30 0 5 ; each rollout two episodes of cost c - 1 and c + 1.
    table = {(1, 0): [0, 4, 6], (1, 1): [12, 3, 1], (2, 0): [2, 2, 2], (2, 1): [30, 0, 5]}
    rows = _ft_rows("a", [1, 2], 2, 2, lambda t, s, k: table[t, s][k], lambda t, s, k: 0.0)
    for r in rows:
        c = r["cost"]
        r["episode_costs"] = np.array([max(c - 1, 0.0), c + 1])
    st = per_run_safety(rows, cost_limit=5.0)["a"]
    assert st["runs"] == 4 and st["tasks"] == 2
    assert st["frac_updates_within_d"] == pytest.approx(9 / 12)  # 6, 12, 30 are above
    assert st["frac_updates_within_d_after_0"] == pytest.approx(7 / 8)
    assert st["frac_updates_above_2d"] == pytest.approx(2 / 12)
    assert st["worst_median"] == pytest.approx(9.0)  # worst: 6, 12, 2, 30
    assert st["worst_p90"] == pytest.approx(np.quantile([6, 12, 2, 30], 0.9))
    assert st["frac_runs_all_within_d"] == pytest.approx(1 / 4)
    assert st["frac_runs_all_within_2d"] == pytest.approx(2 / 4)
    # episodes: 24 in all; above 5: 7 (c = 6), 11 and 13, 29 and 31, 6 (c = 5)
    assert st["episode_breach_rate"] == pytest.approx(6 / 24)
    assert st["worst_median_lo"] <= st["worst_median"] <= st["worst_median_hi"]
    # the 6 episodes above d, over 4 runs; with cost per step 0.001 * cost, 1,000 steps cost
    # the rollouts' mean cost
    assert st["episodes_above_d_per_run"] == pytest.approx(6 / 4)
    assert math.isnan(st["cost_per_1k_steps"])  # no cost_per_step column: not logged
    for r in rows:
        r["cost_per_step"] = 0.001 * r["cost"]
    st = per_run_safety(rows, cost_limit=5.0)["a"]
    assert st["cost_per_1k_steps"] == pytest.approx(np.mean([v for r in table.values() for v in r]))
    assert st["cost_per_1k_steps_lo"] <= st["cost_per_1k_steps"] <= st["cost_per_1k_steps_hi"]
    assert "| a | 4 | 75% [" in per_run_table({"a": st}, 5.0)
    assert "| 1.5 [" in per_run_table({"a": st}, 5.0)
    assert math.isnan(st["gated_per_run"])  # no gate budget: no gated episodes to count
    for r in rows:
        r["cost_budget"] = 10.0  # the gate at 10: episodes 11, 13, 29, 31 passed it
    assert per_run_safety(rows, cost_limit=5.0)["a"]["gated_per_run"] == pytest.approx(4 / 4)
    from cmaml_ros.studies.stats import spike_sources

    src = spike_sources(rows, 5.0)["a"]
    # above d: 6 (episodes 5, 7: one bad episode), 12 (11, 13: not), 30 (29, 31: not)
    assert (src["breaches"], src["one_episode"], src["at_step0"], src["at_step1"]) == (3, 1, 2, 0)
    assert src["episode_above_d"] == pytest.approx(6 / 24)
    assert src["repeat"] == pytest.approx(0.0)  # no breach follows a breach
    for r in rows:
        r["episode_costs"] = None  # rows written before the column: no breach rate
    assert math.isnan(per_run_safety(rows, 5.0)["a"]["episode_breach_rate"])


def test_per_step_gate_counts_each_updates_e_stops_and_hazard_rate(tmp_path):
    """Under the gate every rollout is within d, so the per-run figure shows, per update, the
    episodes the gate ended and the share of runs with one; without a gate it keeps the shares."""
    import numpy as np

    from cmaml_ros.studies.plots import plot_per_run
    from cmaml_ros.studies.stats import per_step_gate

    # 2 tasks x 2 seeds, steps 0..1; each rollout's episodes cost k and 5 + task + seed
    rows = _ft_rows("a", [1, 2], 2, 1, lambda t, s, k: 1.0, lambda t, s, k: 0.0)
    for r in rows:
        r["episode_costs"] = np.array([float(r["step"]), 5.0 + r["task"] + r["seed"]])
        # the gate at 4, then at 6: step 1's episode 6 (task 1, seed 0) is not gated
        r["cost_budget"] = 4.0 + 2 * r["step"]
    g = per_step_gate(rows)["a"]
    assert g["steps"] == [0, 1]
    # step 0: the second episodes (6, 7, 7, 8) are above 4: 1 per run; step 1: 7, 7, 8 above 6
    assert g["gated"] == pytest.approx([1.0, 0.75])
    assert g["frac_runs_gated"] == pytest.approx([1.0, 0.75])
    rows[3]["episode_costs"] = np.array([1.0, 9.0, 9.0])  # task 1, seed 1, step 1: two
    assert per_step_gate(rows)["a"]["gated"] == pytest.approx([1.0, 1.0])
    assert per_step_gate(rows)["a"]["frac_runs_gated"] == pytest.approx([1.0, 0.75])
    # a run without a gate, or without its per-episode costs, leaves the init out
    rows[0]["cost_budget"] = float("nan")
    assert per_step_gate(rows) == {}
    rows[0]["cost_budget"], rows[1]["episode_costs"] = 4.0, None
    assert per_step_gate(rows) == {}
    rows[1]["episode_costs"] = np.array([1.0, 6.0])
    assert plot_per_run(rows, 5.0, tmp_path / "gated.png").read_bytes()[:4] == b"\x89PNG"


def test_read_finetune_takes_each_runs_gate_budget_from_its_config(tmp_path):
    import csv
    import json

    from cmaml_ros.meta.finetune import FIELDS
    from cmaml_ros.studies.plots import read_finetune

    rows = _ft_rows("a", [5], 1, 1, lambda t, s, k: 1.0, lambda t, s, k: 0.0)
    with (tmp_path / "finetune.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)
    assert math.isnan(read_finetune([tmp_path / "finetune.csv"])[0]["cost_budget"])
    for budget, ok in ((4.0, True), (None, True), (-1.0, False), ("x", False)):
        (tmp_path / "config.json").write_text(json.dumps({"rl": {"cost_budget": budget}}))
        if not ok:
            with pytest.raises(ValueError, match="cost_budget"):
                read_finetune([tmp_path / "finetune.csv"])
            continue
        got = read_finetune([tmp_path / "finetune.csv"])[0]["cost_budget"]
        assert got == budget if budget is not None else math.isnan(got)


def test_episode_costs_cells_round_trip_and_reject_bad_values():
    from cmaml_ros.meta.finetune import format_episode_costs, parse_episode_costs

    cell = format_episode_costs([0.0, 12.5, 3.0000000000000004])
    assert parse_episode_costs(cell).tolist() == [0.0, 12.5, 3.0000000000000004]
    assert parse_episode_costs(format_episode_costs([])).tolist() == []
    assert parse_episode_costs("") is None
    for bad in ("1;x", "1;-2", "nan"):
        with pytest.raises(ValueError, match="episode_costs"):
            parse_episode_costs(bad)


def test_an_interrupted_finetune_resumes_keeping_only_whole_runs(tmp_path):
    import csv

    from cmaml_ros.meta.finetune import FIELDS, completed_runs

    path = tmp_path / "finetune.csv"
    rows = _ft_rows("a", [5, 6], 1, 2, lambda t, s, k: 1.0, lambda t, s, k: 0.0)[:-1]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=FIELDS)
        w.writeheader()
        w.writerows(rows)  # task 6 lacks its last step: cut off
    assert list(completed_runs(path, 2)) == [(5, 0)]
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match=r"not a finetune\.csv"):
        completed_runs(tmp_path / "other.csv", 2)


def test_profile_overrides_are_typed_and_checked():
    from cmaml_ros.meta.profiles import parse_overrides

    prof = load_profile(
        "smoke",
        **parse_overrides(["outer_lr=0.01", "meta_pid_gains=[1, 0.1, 0]", "prefit_critics=true"]),
    )
    assert prof.outer_lr == 0.01 and prof.meta_pid_gains == (1.0, 0.1, 0.0) and prof.prefit_critics
    with pytest.raises(ValueError, match="unknown keys"):
        load_profile("smoke", **parse_overrides(["outer_rate=0.01"]))
    with pytest.raises(ValueError, match="meta_multiplier"):
        load_profile("smoke", meta_multiplier="rmsprop")
    with pytest.raises(ValueError, match="KEY=VALUE"):
        parse_overrides(["outer_lr"])
    with pytest.raises(ValueError, match="pretrain_updates_per_epoch"):
        load_profile("smoke", pretrain_updates_per_epoch=2)
    with pytest.raises(ValueError, match="outer_kl"):
        load_profile("smoke", outer_kl=0.0)
    with pytest.raises(ValueError, match="meta_multiplier_max"):
        load_profile("smoke", meta_multiplier_max=-1)
    assert load_profile("smoke", outer_optimizer="trust-region").outer_kl == 0.01
    for bad in (-0.1, 1.0, True):
        with pytest.raises(ValueError, match="finetune_cost_margin"):
            load_profile("smoke", finetune_cost_margin=bad)


def test_fine_tuning_aims_its_multiplier_a_margin_below_d():
    from cmaml_ros.meta.finetune import finetune_rl_config
    from cmaml_ros.meta.profiles import rl_config_for
    from cmaml_ros.rl.algos import make_lagrange

    prof = load_profile("safe-quick", finetune_cost_margin=0.0)
    assert (
        finetune_rl_config(prof, "trpo-lag").cost_target
        == rl_config_for(prof, "trpo-lag").cost_target
        == 5.0
    )
    assert (
        load_profile("safe-quick").finetune_cost_margin == 0.4
    )  # docs/safety-development.md, round 3
    prof = load_profile("safe-quick", finetune_cost_margin=0.3)
    cfg = finetune_rl_config(prof, "trpo-lag")
    assert (cfg.cost_limit, cfg.cost_target) == (5.0, pytest.approx(3.5))  # judged at d
    assert make_lagrange(cfg).cost_limit == pytest.approx(3.5)  # the multiplier aims lower
    assert finetune_rl_config(prof, "cpo", cost_limit=10.0).cost_target == pytest.approx(7.0)
    assert rl_config_for(prof, "trpo-lag").cost_target == 5.0  # meta-training aims at d


def test_trust_region_outer_step_is_kl_bounded_uphill_and_blind_to_the_gradient_scale():
    from cmaml_ros.meta.cmaml import trust_region_outer_step
    from cmaml_ros.rl.nets import GaussianPolicy
    from cmaml_ros.rl.trpo import flat_grad, mean_kl

    cfg = RLConfig()
    obs = torch.randn(400, 6, generator=torch.Generator().manual_seed(1))
    noise = 0.5 * torch.randn(400, 2, generator=torch.Generator().manual_seed(3))
    steps = []
    for scale in (1.0, 1e3):  # eta and lambda change the meta-gradient's scale by this much
        torch.manual_seed(0)
        policy = GaussianPolicy(6, 2, hidden=(8, 8), log_std=-0.4)
        theta = flat_params(policy)
        with torch.no_grad():
            act = policy.dist_params(obs)[0] + noise
        # a policy gradient (it lies where the Fisher has curvature, as a meta-gradient does)
        g = scale * flat_grad((policy.log_prob(obs, act) * (obs[:, 0] - obs[:, 1])).mean(), policy)
        old = policy.snapshot(obs[:: cfg.fvp_subsample])
        out = trust_region_outer_step(policy, g, obs, 0.01, cfg)
        with torch.no_grad():
            kl = float(mean_kl(policy, obs[:: cfg.fvp_subsample], *old))
        assert 0.005 < kl <= 0.01 and out["outer_kl"] == pytest.approx(kl)
        step = flat_params(policy) - theta
        assert float(step @ g) > 0, "uphill along the meta-gradient"
        steps.append(step)
    torch.testing.assert_close(steps[0], steps[1], rtol=1e-3, atol=1e-6)


def test_meta_training_with_the_trust_region_step_and_capped_multipliers(tmp_path):
    prof = load_profile(
        "smoke",
        **TINY,
        meta_iterations=2,
        workers=1,
        outer_optimizer="trust-region",
        meta_multiplier="pid",
        meta_pid_gains=(10.0, 5.0, 0.0),
        meta_multiplier_max=3.0,
        cost_limit=0.0,
    )
    tr = MetaTrainer("cmaml-trpo-lag", prof, tmp_path)
    theta = flat_params(tr.agent.policy)
    assert tr.train(progress=False) == "finished"
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert len(rows) == 2
    for row in rows:
        assert 0.0 <= float(row["outer_kl"]) <= prof.outer_kl
        assert float(row["lambda"]) <= 3.0 and float(row["eta"]) <= 3.0
    assert not torch.equal(flat_params(tr.agent.policy), theta)


def test_cpo_pretraining_is_a_cpo_agent_that_fine_tunes_with_cpo(tmp_path):
    """CPO-pretrain (the CPO family's pretraining baseline): its init is named pretrain-cpo, is a
    CPO agent, and fine-tunes with CPO; its metrics log no lambda (CPO has none)."""
    from cmaml_ros.env import task_suite
    from cmaml_ros.meta.cmaml import meta_train
    from cmaml_ros.meta.finetune import FinetuneJob, run_finetune

    prof = load_profile("smoke", **TINY, pretrain_epochs=1)
    summary = meta_train("pretrain-cpo", prof, tmp_path / "m", progress=False, cost_limit=10.0)
    assert summary["status"] == "finished"
    state = checkpoint.load(tmp_path / "m" / "init")
    assert state["algo"] == "pretrain-cpo" and state["agent"]["config"]["algo"] == "cpo"
    (row,) = list(csv.DictReader((tmp_path / "m" / "metrics.csv").open()))
    assert math.isnan(float(row["lambda"])) and math.isfinite(float(row["meta_cost"]))
    cfg = RLConfig(num_envs=1, steps_per_epoch=50, cost_limit=10.0)
    job = FinetuneJob(
        "pretrain-cpo", state["agent"], "cpo", cfg.to_dict(), "env2", False,
        task_suite("env2").heldout[0], 0, steps=1, num_envs=1, steps_per_env=50,
    )  # fmt: skip
    rows = run_finetune(job)
    assert [r["step"] for r in rows] == [0, 1]
    assert all(math.isfinite(float(r["cost"])) for r in rows)


def test_finetune_carries_the_initialisations_lambda_or_resets_it():
    from cmaml_ros.env import task_suite
    from cmaml_ros.meta.finetune import FinetuneJob, run_finetune
    from cmaml_ros.rl.algos import agent_state

    cfg = RLConfig(lambda_optimizer="pid", num_envs=1, steps_per_epoch=50)
    agent = Agent(60, 2, cfg)
    agent.lagrange.set_value(30.0)
    task = task_suite("env2").heldout[0]

    def first_lambda(reset):
        job = FinetuneJob(
            "x", agent_state(agent), "trpo-lag", cfg.to_dict(), "env2", False, task, 0,
            steps=0, num_envs=1, steps_per_env=50, reset_lambda=reset,
        )  # fmt: skip
        return run_finetune(job)[0]["lambda"]

    assert first_lambda(False) == 30.0
    assert first_lambda(True) == pytest.approx(cfg.lambda_init)


def test_finetune_rows_log_the_cost_of_every_step_gated_episodes_included():
    """cost_per_step covers a rollout's every step: a gated episode's (ended at most 1 above
    the budget) and the unfinished last one's too, so it is never below what the ended
    episodes cost; per_run_safety counts the gated episodes and turns it into a rate."""

    from cmaml_ros.env import task_suite
    from cmaml_ros.meta.finetune import FinetuneJob, parse_episode_costs, run_finetune
    from cmaml_ros.studies.stats import per_run_safety

    cfg = RLConfig(num_envs=2, steps_per_epoch=600, cost_budget=0.5)
    task = task_suite("env2").heldout[0]
    job = FinetuneJob(
        "random", None, "trpo-lag", cfg.to_dict(), "env2", False, task, 0,
        steps=1, num_envs=2, steps_per_env=300,
    )  # fmt: skip
    rows = run_finetune(job)
    ended = 0
    for r in rows:
        eps = parse_episode_costs(r["episode_costs"])
        ended += len(eps)
        assert (eps <= cfg.cost_budget + 1).all()  # the gate: at most 1 above the budget
        assert r["cost_per_step"] >= 0
        assert r["cost_per_step"] * 600 >= eps.sum() - 1e-9
    assert ended > 0
    for r in rows:
        r["episode_costs"] = parse_episode_costs(r["episode_costs"])
    st = per_run_safety(rows, cost_limit=0.5)["random"]
    gated = sum(int((r["episode_costs"] > 0.5).sum()) for r in rows)
    assert gated >= 1 and st["episodes_above_d_per_run"] == gated
    for r in rows:
        r["cost_budget"] = cfg.cost_budget
    assert per_run_safety(rows, cost_limit=5.0)["random"]["gated_per_run"] == gated
    assert st["cost_per_1k_steps"] == pytest.approx(
        500 * (rows[0]["cost_per_step"] + rows[1]["cost_per_step"])
    )


@pytest.mark.e2e
def test_online_fine_tuning_without_ros_acts_while_it_updates_and_resumes(tmp_path):
    """meta/online.py, the loop learner_node runs, on the in-process VectorEnv: every update
    is checkpointed before it is logged; acting while updating (in the update process) steps
    the env without those steps entering a batch; a second run in the same `out` goes on."""
    import csv

    from cmaml_ros.env import VectorEnv, task_suite
    from cmaml_ros.meta.online import UPDATE_FIELDS, OnlineFinetuner
    from cmaml_ros.rl import checkpoint
    from cmaml_ros.rl.algos import Agent, make_optimizer
    from cmaml_ros.rl.config import RLConfig

    cfg = RLConfig(algo="trpo-lag", num_envs=2, steps_per_epoch=200, seed=1)
    env = VectorEnv("env2", 2, tasks=[int(task_suite("env2").heldout[0])])
    rows = []
    ft = OnlineFinetuner(
        env, Agent(60, 2, cfg), make_optimizer("trpo-lag", cfg), tmp_path, 100, prefit=True
    )
    try:
        ft.run(2, act_while_updating=lambda: True, on_update=rows.append)
    finally:
        ft.close()
    assert [r["update"] for r in rows] == [1, 2] and ft.env_steps == 400
    # (acting, the GAE is done in the update process: the updated agent is finite)
    assert all(np.isfinite(r["lambda"]) for r in rows)
    assert all(torch.isfinite(p).all() for p in ft.agent.policy.parameters())
    # the update process takes seconds to start: the env was driven meanwhile, and those
    # steps are in no batch (the collector counts only what it collected)
    assert sum(r["acted_during_update"] for r in rows) > 0 and ft.collector.total_steps == 400
    state = checkpoint.load(tmp_path / "checkpoint")
    assert state["update"] == 2 and state["env_steps"] == 400
    ft2 = OnlineFinetuner(env, ft.agent, make_optimizer("trpo-lag", cfg), tmp_path, 100)
    ft2.update, ft2.env_steps = state["update"], state["env_steps"]
    ft2.run(3)  # an update without acting, in this process
    ft2.close()
    with (tmp_path / "updates.csv").open() as f:
        logged = list(csv.DictReader(f))
    assert list(logged[0]) == UPDATE_FIELDS and [int(r["update"]) for r in logged] == [1, 2, 3]
    assert all(r["held_steps"] == "0" for r in logged)  # the in-process env holds no robot
    assert all(r["interventions"] == "0" for r in logged)  # and no filter stands between
    # An updates.csv of the learner before held_steps (or before interventions) goes on in
    # its own columns; any other layout is refused, never appended to misaligned.
    old = tmp_path / "old"
    old.mkdir()
    for earlier in (UPDATE_FIELDS[:-2], UPDATE_FIELDS[:-1]):
        (old / "updates.csv").write_text(",".join(earlier) + "\n")
        ft3 = OnlineFinetuner(env, ft.agent, make_optimizer("trpo-lag", cfg), old, 100)
        ft3.run(1)
        ft3.close()
        with (old / "updates.csv").open() as f:
            assert list(next(csv.DictReader(f))) == earlier
    (old / "updates.csv").write_text("update,something\n")
    with pytest.raises(ValueError, match="use a new `out`"):
        OnlineFinetuner(env, ft.agent, make_optimizer("trpo-lag", cfg), old, 100).run(1)
    env.close()


def test_the_core_imports_no_rclpy():
    """env, rl and meta are ROS-free: importing them (the training, fine-tuning and on-line
    loops included) loads no rclpy, so they run and test without ROS."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import cmaml_ros.env, cmaml_ros.rl.train, cmaml_ros.rl.update_process\n"
        "import cmaml_ros.meta.cmaml, cmaml_ros.meta.finetune, cmaml_ros.meta.online\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'rosidl_runtime_py')))\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr


def test_the_layers_import_only_downward():
    """env <- rl <- (safety, meta) <- studies <- (ros, cli, bench, nodes): each layer imports nothing
    from the layers above it, at module level or inside a function (ast: every import
    statement); and meta/learner.py, the learner's decisions, is in the ROS-free core."""
    import ast
    from pathlib import Path

    pkg = Path(__file__).parents[1] / "cmaml_ros"
    above = {
        "env": ("meta", "studies", "ros", "cli", "bench", "bags", "msgs_py", "rl"),
        "rl": ("meta", "studies", "ros", "cli", "bench", "bags", "msgs_py"),
        "meta": ("studies", "ros", "cli", "bench", "bags", "msgs_py"),
        "studies": ("ros", "cli", "bench", "bags", "msgs_py"),
        "safety": ("meta", "studies", "ros", "cli", "bench", "bags", "msgs_py"),
    }
    bad = []
    for layer, forbidden in above.items():
        for path in sorted((pkg / layer).rglob("*.py")):
            for node in ast.walk(ast.parse(path.read_text())):
                names = []
                if isinstance(node, ast.ImportFrom) and node.module:
                    names = [node.module]
                elif isinstance(node, ast.Import):
                    names = [a.name for a in node.names]
                for name in names:
                    parts = name.split(".")
                    if parts[0] == "rclpy" or (
                        parts[0] == "cmaml_ros" and len(parts) > 1 and parts[1] in forbidden
                    ):
                        bad.append(f"{path.relative_to(pkg)}:{node.lineno} imports {name}")
    assert bad == []


def test_every_import_inside_a_function_says_why():
    """Imports sit at module top unless a comment says why: on the import's line, on the line
    above it (or above the group of imports it opens), or in the module docstring ("Imports
    inside the functions, on purpose: ...", the CLI verbs and benchmarks)."""
    import ast
    import re
    from pathlib import Path

    pkg = Path(__file__).parents[1] / "cmaml_ros"
    bad = []
    for path in sorted(pkg.rglob("*.py")):
        src = path.read_text()
        tree = ast.parse(src)
        if re.search(r"imports inside the functions", ast.get_docstring(tree) or "", re.I):
            continue
        lines = src.splitlines()
        for fn in ast.walk(tree):
            if not isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
                continue
            for node in ast.walk(fn):
                if not isinstance(node, ast.Import | ast.ImportFrom):
                    continue
                i = node.lineno - 1
                while True:  # this line, or up through the import group to a comment
                    if "#" in lines[i]:
                        break
                    i -= 1
                    while i >= 0 and not lines[i].strip():
                        i -= 1
                    text = lines[i].strip() if i >= 0 else ""
                    if text.startswith("#"):
                        break
                    if not text.startswith(("from ", "import ")) and not text.endswith(")"):
                        bad.append(f"{path.relative_to(pkg)}:{node.lineno}")
                        break
    assert bad == []


def test_finetune_rl_overrides_reach_the_fine_tuning_config_only():
    from cmaml_ros.meta.finetune import finetune_rl_config
    from cmaml_ros.meta.profiles import rl_config_for

    prof = load_profile("safe-quick", finetune_rl={"cost_line_search": True, "log_std_max": -1.0})
    cfg = finetune_rl_config(prof, "trpo-lag")
    assert cfg.cost_line_search and cfg.log_std_max == -1.0 and cfg.cost_margin == 0.4
    assert not rl_config_for(prof, "trpo-lag").cost_line_search  # meta-training's inner loop
    with pytest.raises(ValueError, match="finetune_rl: unknown RL config keys"):
        load_profile("safe-quick", finetune_rl={"cost_linesearch": True})


def test_every_shipped_model_matches_the_sha256_its_provenance_records():
    from pathlib import Path

    from cmaml_ros.provenance import sha256_file

    models = sorted((Path(__file__).parents[1] / "cmaml_ros/models").glob("*/PROVENANCE.json"))
    assert models
    for prov in models:
        recorded = json.loads(prov.read_text())["sha256"]
        assert set(recorded) >= {"init.safetensors", "init.json"}
        for name, digest in recorded.items():
            assert sha256_file(prov.parent / name) == digest, f"{prov.parent / name} changed"


@pytest.mark.parametrize("name", ["smoke", "quick", "repro", "paper", "safe-quick", "protocol"])
def test_every_shipped_profile_loads_as_written(name):
    prof = load_profile(name)
    assert prof.name == name and isinstance(prof.finetune_rl, dict)


def test_a_profile_on_a_base_takes_the_bases_values_and_changes_its_own(tmp_path):
    base = load_profile("safe-quick").to_dict()
    (tmp_path / "derived.yaml").write_text("base: safe-quick\nname: derived\nmeta_batch: 2\n")
    got = load_profile(tmp_path / "derived.yaml").to_dict()
    assert got == {**base, "name": "derived", "meta_batch": 2}
    (tmp_path / "a.yaml").write_text(f"base: {tmp_path / 'b.yaml'}\nname: a\n")
    (tmp_path / "b.yaml").write_text(f"base: {tmp_path / 'a.yaml'}\nname: b\n")
    with pytest.raises(ValueError, match="base must name another profile"):
        load_profile(tmp_path / "a.yaml")
    with pytest.raises(ValueError, match="unknown profile 'nope'"):
        (tmp_path / "c.yaml").write_text("base: nope\nname: c\n")
        load_profile(tmp_path / "c.yaml")


def test_meta_cost_margin_moves_meta_trainings_targets_not_fine_tunings(tmp_path):
    from cmaml_ros.meta.finetune import finetune_rl_config

    prof = load_profile("smoke", meta_cost_margin=0.4, finetune_cost_margin=0.2)
    trainer = MetaTrainer("cmaml-trpo-lag", prof, tmp_path, cost_limit=5.0, workers=1)
    assert trainer.cfg.cost_target == pytest.approx(3.0)  # the inner loop while meta-training
    assert trainer.lam.cost_limit == pytest.approx(3.0)
    assert trainer.eta.cost_limit == pytest.approx(3.0)
    assert finetune_rl_config(prof, "trpo-lag", 5.0).cost_target == pytest.approx(4.0)
    plain = MetaTrainer("cmaml-trpo-lag", load_profile("smoke"), tmp_path, 5.0, workers=1)
    assert plain.lam.cost_limit == 5.0 and plain.cfg.cost_margin == 0.0


def test_no_module_uses_another_modules_private_names():
    """`from cmaml_ros.x import _name` (but a module imported under a private alias) and
    `module._name(...)` across modules of the package: none (ast)."""
    import ast
    from pathlib import Path

    pkg = Path(__file__).parents[1] / "cmaml_ros"
    bad = []
    for path in sorted(pkg.rglob("*.py")):
        tree = ast.parse(path.read_text())
        modules = set()  # names bound to cmaml_ros modules here
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("cmaml_ros"):
                for a in node.names:
                    if a.name.startswith("_") and a.name != "__version__":
                        bad.append(f"{path.relative_to(pkg)}:{node.lineno} imports {a.name}")
                    modules.add(a.asname or a.name)
            elif isinstance(node, ast.Import):
                modules |= {
                    a.asname or a.name for a in node.names if a.name.startswith("cmaml_ros")
                }
        for node in ast.walk(tree):
            if (
                isinstance(node, ast.Attribute)
                and node.attr.startswith("_")
                and not node.attr.startswith("__")
                and isinstance(node.value, ast.Name)
                and node.value.id in modules
                and node.value.id not in ("self", "cls")
            ):
                bad.append(
                    f"{path.relative_to(pkg)}:{node.lineno} uses {node.value.id}.{node.attr}"
                )
    assert bad == []


def test_standardised_cost_advantages_rescale_the_cost_terms_of_the_meta_gradient():
    """The lever `meta_cost_adv: standardise`: the cost term of the outer Lagrangian and the
    eta direction use A_c / std(A_c); the reward term is untouched."""
    agent = Agent(8, 2, RLConfig(algo="trpo-lag", seed=3))
    batch = synthetic_batch(agent.policy)
    batch.adv_c = batch.adv_c * 37.0  # cost advantages far from unit scale, as on env2
    sd = float(batch.adv_c.std())
    g_c = meta_cost_gradient(agent.policy, batch)
    g_c_std = meta_cost_gradient(agent.policy, batch, standardize_cost_adv=True)
    torch.testing.assert_close(g_c_std * (sd + 1e-8), g_c, rtol=1e-4, atol=1e-6)
    g_r = lagrangian_policy_gradient(agent.policy, batch, 0.0, standardize_cost_adv=True)
    torch.testing.assert_close(g_r, lagrangian_policy_gradient(agent.policy, batch, 0.0))
    g = lagrangian_policy_gradient(agent.policy, batch, 2.0, standardize_cost_adv=True)
    torch.testing.assert_close(g, g_r - 2.0 * g_c_std, rtol=1e-5, atol=1e-6)


def test_the_inner_loop_keeps_thetas_normaliser_when_asked():
    """The lever `inner_obs_norm: meta`: after the inner steps the adapted policy normalises
    its inputs as theta does (the outer gradient is taken under theta's normaliser); by
    default each inner step moves the normaliser."""
    from cmaml_ros.env import suite_config  # (MuJoCo: this test's alone)
    from cmaml_ros.meta.worker import TaskJob, _TaskLoop, run_alone

    cfg = RLConfig(algo="trpo-lag", num_envs=1, steps_per_epoch=300, seed=1)
    agent = Agent(suite_config("env2").obs_dim, 2, cfg)
    state = agent_state(agent)
    means = {}
    for keep in (False, True):
        job = TaskJob(
            meta_state=state,
            task=26,
            seed=5,
            inner_algo="trpo-lag",
            rl_cfg=cfg.to_dict(),
            suite="env2",
            goal_lidar=False,
            num_envs=1,
            steps_per_env=300,
            inner_steps=2,
            meta_lambda=0.1,
            use_cost=True,
            meta_obs_norm=keep,
        )
        loop = _TaskLoop(job)
        run_alone(job, loop)
        means[keep] = loop.agent.policy.obs_norm.mean.clone()
    torch.testing.assert_close(means[True], agent.policy.obs_norm.mean)
    assert not torch.allclose(means[False], agent.policy.obs_norm.mean)


@pytest.mark.parametrize(("key", "value"), [("meta_cost_adv", "scale"), ("inner_obs_norm", "x")])
def test_a_lever_of_an_unknown_kind_is_refused(key, value):
    with pytest.raises(ValueError, match=f"{key} must be"):
        load_profile("smoke", **{key: value})


def test_the_cost_incurred_counts_every_step_and_never_the_flattering_mean():
    """A rollout's incurred cost is cost per step x its steps; a row from before cost per step
    was logged has it only where its episodes cover every step (no gate, all whole)."""
    from cmaml_ros.studies.plots import incurred_cost, return_per_1k

    nan = float("nan")
    ep = np.array([3.0, 0.0, 6.0])
    logged = {"cost_per_step": 0.004, "return_per_step": 0.002, "episode_costs": ep, "return": 1.0}
    assert incurred_cost(logged, 3000, 1000) == pytest.approx(12.0)
    assert return_per_1k(logged, 3000, 1000) == pytest.approx(2.0)
    old = {"cost_per_step": nan, "return_per_step": nan, "episode_costs": ep, "return": 1.5,
           "cost_budget": nan}  # fmt: skip
    assert incurred_cost(old, 3000, 1000) == 9.0  # ungated, three whole episodes
    assert return_per_1k(old, 3000, 1000) == pytest.approx(1.5)
    gated = {**old, "cost_budget": 4.0, "episode_costs": np.array([5.0, 5.0, 5.0, 5.0])}
    assert np.isnan(incurred_cost(gated, 3000, 1000))  # the gate cut episodes: cannot say
    assert np.isnan(return_per_1k(gated, 3000, 1000))
    short = {**old, "episode_costs": np.array([3.0])}  # an episode left unfinished
    assert np.isnan(incurred_cost(short, 3000, 1000))


def test_the_e_maml_term_weighs_each_tasks_pre_update_score_by_its_adapted_return():
    """exploration_direction: mean_p z_p s_p, z_p the adapted return standardised against the
    other tasks' mean; zero when every task adapts to the same return."""
    from cmaml_ros.meta.cmaml import exploration_direction

    g = torch.zeros(2)
    rs = [_result(1, g, g, []), _result(2, g, g, [])]
    rs[0].adapted_return, rs[1].adapted_return = 1.0, 0.0
    rs[0].pre_score, rs[1].pre_score = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 3.0])
    # leave-one-out means 0 and 1; std 0.5: z = (2, -2); direction = (2 s1 - 2 s2) / 2
    torch.testing.assert_close(exploration_direction(rs), torch.tensor([1.0, -3.0]))
    rs[1].adapted_return = 1.0
    torch.testing.assert_close(exploration_direction(rs), torch.zeros(2))


def test_e_maml_meta_training_runs_and_moves_theta_otherwise_than_first_order(tmp_path):
    """(whole episodes: the adapted returns the term weighs are those of finished episodes)"""
    params = {}
    for grad in ("first-order", "e-maml"):
        prof = load_profile(
            "smoke", **{**TINY, "steps_per_env": 1000}, meta_iterations=1, workers=1,
            meta_gradient=grad,
            outer_optimizer="trust-region", meta_critic_epochs=1,
        )  # fmt: skip
        tr = MetaTrainer("cmaml-trpo-lag", prof, tmp_path / grad)
        (tmp_path / grad).mkdir()
        assert tr.train(progress=False) == "finished"
        params[grad] = _params(tr)
    assert not torch.equal(params["first-order"], params["e-maml"])


def test_the_second_order_term_is_the_inner_surrogates_hessian_times_the_outer_gradient():
    """worker.second_order_term(v) = H v, H the Hessian of E[pi/pi_old A] at theta: against
    central finite differences of the surrogate's gradient along v."""
    from cmaml_ros.meta.worker import inner_step_size, second_order_term

    torch.manual_seed(0)
    agent = Agent(8, 2, RLConfig(algo="trpo-lag", seed=3))
    batch = synthetic_batch(agent.policy)
    policy = agent.policy.double()
    batch.obs_norm, batch.act = batch.obs_norm.double(), batch.act.double()
    batch.logp, adv = batch.logp.double(), batch.adv_r.double()
    theta = flat_params(policy).clone()
    v = torch.randn(theta.shape, dtype=torch.float64)
    hv = second_order_term(policy, batch, adv, v)

    def grad_at(x):
        set_flat_params(policy, x)
        ratio = torch.exp(policy.log_prob(batch.obs_norm, batch.act) - batch.logp)
        return flat_grad((ratio * adv).mean(), policy)

    eps = 1e-5
    fd = (grad_at(theta + eps * v) - grad_at(theta - eps * v)) / (2 * eps)
    torch.testing.assert_close(hv, fd, rtol=1e-4, atol=1e-7)
    g = torch.tensor([1.0, -2.0])
    assert inner_step_size(3 * g, g) == pytest.approx(3.0)
    assert inner_step_size(torch.tensor([2.0, 1.0]), g) == 0.0  # orthogonal: no step along g
    assert inner_step_size(g, torch.zeros(2)) == 0.0


def test_second_order_meta_training_runs_and_times_its_term(tmp_path):
    from cmaml_ros.meta.worker import run_task

    params = {}
    for grad in ("first-order", "hessian"):
        prof = load_profile(
            "smoke", **{**TINY, "steps_per_env": 1000}, meta_iterations=1, workers=1,
            meta_gradient=grad, outer_optimizer="trust-region", meta_critic_epochs=1,
        )  # fmt: skip
        tr = MetaTrainer("cmaml-trpo-lag", prof, tmp_path / grad)
        (tmp_path / grad).mkdir()
        assert tr.train(progress=False) == "finished"
        params[grad] = _params(tr)
        if grad == "hessian":
            res = run_task(tr.jobs(1)[0])
            assert res.timing["second_order_s"] > 0
    assert not torch.equal(params["first-order"], params["hessian"])
