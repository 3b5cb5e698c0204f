"""The safe RL building blocks against independent references."""

import itertools
import json
import math

import numpy as np
import pytest
import torch
from batches import synthetic_batch

from cmaml_ros.rl.algos import Agent, agent_from_state, agent_state, make_optimizer
from cmaml_ros.rl.buffer import gae
from cmaml_ros.rl.config import RLConfig
from cmaml_ros.rl.lagrange import Lagrange, PIDLagrange
from cmaml_ros.rl.nets import CriticPair, GaussianPolicy, RunningNorm, diag_gaussian_kl
from cmaml_ros.rl.trpo import (
    FisherVectorProduct,
    conjugate_gradient,
    cpo_step,
    mean_kl,
    policy_params,
)


def test_conjugate_gradient_solves_an_spd_system():
    g = torch.Generator().manual_seed(0)
    m = torch.randn(30, 30, generator=g, dtype=torch.float64)
    a = m @ m.T + 30 * torch.eye(30, dtype=torch.float64)
    b = torch.randn(30, generator=g, dtype=torch.float64)
    x = conjugate_gradient(lambda v: a @ v, b, iters=60, tol=1e-20)
    torch.testing.assert_close(x, torch.linalg.solve(a, b), rtol=1e-9, atol=1e-9)


def test_fisher_vector_product_equals_autograd_hessian_of_kl():
    torch.manual_seed(0)
    policy = GaussianPolicy(6, 2, hidden=(8, 8), log_std=-0.4)
    obs = torch.randn(64, 6)
    m0, l0 = policy.snapshot(obs)
    params = policy_params(policy)
    m, lg = policy.dist_params(obs)
    kl = diag_gaussian_kl(m0, l0, m, lg).mean()
    grad = torch.cat([g.reshape(-1) for g in torch.autograd.grad(kl, params, create_graph=True)])
    fvp = FisherVectorProduct(policy, obs, damping=0.0)
    for seed in range(3):
        v = torch.randn(grad.shape, generator=torch.Generator().manual_seed(seed))
        hv = torch.cat(
            [h.reshape(-1) for h in torch.autograd.grad(grad @ v, params, retain_graph=True)]
        )
        torch.testing.assert_close(fvp(v), hv, rtol=1e-4, atol=1e-6)
    damped = FisherVectorProduct(policy, obs, damping=0.1)
    torch.testing.assert_close(damped(v), fvp(v) + 0.1 * v)


@pytest.mark.parametrize("algo", ["trpo", "trpo-lag", "cpo"])
def test_accepted_trust_region_step_keeps_kl_within_target(algo):
    cfg = RLConfig(algo=algo, target_kl=0.01, seed=1)
    agent = Agent(8, 2, cfg)
    batch = synthetic_batch(agent.policy)
    m0, l0 = agent.policy.snapshot(batch.obs_norm)
    before = [p.detach().clone() for p in policy_params(agent.policy)]
    stats = make_optimizer(algo, cfg).policy_step(agent, batch)
    assert stats["line_search_step"] >= 1, "a step was accepted"
    moved = any(
        not torch.equal(a, b) for a, b in zip(before, policy_params(agent.policy), strict=True)
    )
    assert moved
    kl = float(mean_kl(agent.policy, batch.obs_norm, m0, l0).detach())
    limit = 1.5 * cfg.target_kl if algo == "cpo" else cfg.target_kl
    assert 0 < kl <= limit + 1e-7
    assert kl == pytest.approx(stats["kl"], rel=1e-5)


def test_trpo_step_improves_the_surrogate():
    cfg = RLConfig(algo="trpo", seed=2)
    agent = Agent(8, 2, cfg)
    batch = synthetic_batch(agent.policy, seed=3)

    def surrogate():
        with torch.no_grad():
            ratio = torch.exp(agent.policy.log_prob(batch.obs_norm, batch.act) - batch.logp)
            return float((ratio * batch.adv_r).mean())

    s0 = surrogate()
    make_optimizer("trpo", cfg).policy_step(agent, batch)
    assert surrogate() > s0


# --- CPO on a problem with a known answer ------------------------------------------------------
H = torch.tensor([[2.0, 0.3], [0.3, 1.0]], dtype=torch.float64)


def _cpo(g, b, c, delta):
    g, b = torch.tensor(g, dtype=torch.float64), torch.tensor(b, dtype=torch.float64)
    x, p = torch.linalg.solve(H, g), torch.linalg.solve(H, b)
    return cpo_step(g, b, c, x, p, float(g @ x), delta)


def _grid_optimum(g, b, c, delta, n=1501):
    """max g.d s.t. c + b.d <= 0, d.H.d / 2 <= delta, by brute force on a fine grid."""
    r = math.sqrt(2 * delta / 0.5) * 1.05  # H's smallest eigenvalue is > 0.5
    xs = np.linspace(-r, r, n)
    dx, dy = np.meshgrid(xs, xs)
    d = np.stack([dx.ravel(), dy.ravel()], axis=1)
    h = H.numpy()
    quad = 0.5 * np.einsum("ni,ij,nj->n", d, h, d)
    ok = (quad <= delta) & (c + d @ np.array(b) <= 0)
    assert ok.any()
    obj = np.where(ok, d @ np.array(g), -np.inf)
    return d[np.argmax(obj)]


@pytest.mark.parametrize(
    "g, b, c, case",
    [
        ([1.0, 0.2], [0.1, 1.0], -5.0, 3),  # constraint far away: whole trust region feasible
        ([1.0, 0.5], [1.0, 0.2], -0.05, 2),  # feasible now; the boundary cuts the trust region
        ([1.0, 0.5], [0.3, 1.0], 0.05, 1),  # violated now; part of the trust region is feasible
    ],
)
def test_cpo_returns_the_constrained_optimum(g, b, c, case):
    delta = 0.05
    st = _cpo(g, b, c, delta)
    assert st.case == case
    expected = _grid_optimum(g, b, c, delta)
    np.testing.assert_allclose(st.direction.numpy(), expected, atol=0.01)
    d = st.direction
    assert float(0.5 * d @ H @ d) <= delta * 1.001
    assert c + float(torch.tensor(b, dtype=torch.float64) @ d) <= 1e-6


def test_cpo_infeasible_recovery_steps_purely_down_the_cost_gradient():
    delta, c = 0.05, 2.0  # far outside: no point of the trust region satisfies the constraint
    g, b = [1.0, 0.5], [0.3, 1.0]
    st = _cpo(g, b, c, delta)
    assert st.case == 0
    bt = torch.tensor(b, dtype=torch.float64)
    hinv_b = torch.linalg.solve(H, bt)
    expected = -math.sqrt(2 * delta / float(bt @ hinv_b)) * hinv_b
    torch.testing.assert_close(st.direction, expected)
    assert float(0.5 * st.direction @ H @ st.direction) == pytest.approx(delta)


# --- Lagrange multiplier ----------------------------------------------------------------------
@pytest.mark.parametrize("optimizer", ["adam", "sgd"])
def test_lambda_rises_above_the_limit_and_falls_to_zero_below(optimizer):
    lag = Lagrange(cost_limit=5.0, init=0.0, lr=0.05, optimizer=optimizer)
    values = [lag.update(25.0) for _ in range(20)]
    assert all(b > a for a, b in itertools.pairwise(values))
    for _ in range(400):
        lag.update(0.0)
    assert lag.value == 0.0
    lag.update(0.0)
    assert lag.value == 0.0, "projected: never negative"


def test_pid_integral_only_is_a_ramp_of_slope_ki_times_the_error():
    # Ki alone, constant J_c = d + e: lambda_n = init + n * Ki * e (the analytic ramp).
    pid = PIDLagrange(5.0, init=0.5, kp=0.0, ki=0.02, kd=0.0)
    for n in range(1, 31):
        assert pid.update(5.0 + 10.0) == pytest.approx(0.5 + n * 0.02 * 10.0, rel=1e-12)
    # Below the limit it ramps down at the same rate and stops at 0 (the integral is clamped).
    top = pid.value
    for n in range(1, 8):
        assert pid.update(5.0 - 10.0) == pytest.approx(max(0.0, top - n * 0.2), abs=1e-12)
    for _ in range(100):
        pid.update(0.0)
    assert pid.value == 0.0 and pid.integral == 0.0


def test_pid_integral_is_clamped_at_the_cap_so_lambda_falls_as_soon_as_the_cost_does():
    # Anti-windup: a long excess holds lambda at lambda_max without the integral growing past
    # it; the first update below d then lowers lambda by exactly Ki * |e|.
    pid = PIDLagrange(5.0, init=0.0, kp=0.0, ki=1.0, kd=0.0, upper_bound=10.0)
    for _ in range(50):
        pid.update(5.0 + 20.0)
    assert pid.value == 10.0 and pid.integral == 10.0
    assert pid.update(5.0 - 2.0) == pytest.approx(8.0, abs=1e-12)


def test_pid_proportional_term_is_a_first_order_lag_of_the_error():
    # Kp alone with error EMA a: after n updates at error e, lambda = Kp * e * (1 - a^n).
    kp, a, e = 0.3, 0.8, 12.0
    pid = PIDLagrange(5.0, init=0.0, kp=kp, ki=0.0, kd=0.0, ema_p=a)
    for n in range(1, 25):
        assert pid.update(5.0 + e) == pytest.approx(kp * e * (1 - a**n), rel=1e-12)
    unfiltered = PIDLagrange(5.0, init=0.0, kp=kp, ki=0.0, kd=0.0, ema_p=0.0)
    assert unfiltered.update(5.0 + e) == pytest.approx(kp * e), "reacts within one update"
    assert unfiltered.update(5.0 - e) == 0.0, "projected: never negative"


def test_pid_derivative_term_reacts_only_to_cost_increases_over_its_delay():
    # Kd alone, no filter, delay k: lambda_n = Kd * max(0, J_n - J_{n-k}), J before start = 0.
    kd, k = 0.5, 3
    pid = PIDLagrange(0.0, init=0.0, kp=0.0, ki=0.0, kd=kd, d_delay=k, ema_d=0.0)
    costs = [0, 0, 0, 4, 4, 4, 4, 2, 2, 2, 2, 9]
    hist = [0.0] * k
    for c in costs:
        expected = kd * max(0.0, c - hist[-k])
        hist.append(c)
        assert pid.update(float(c)) == pytest.approx(expected, abs=1e-12)


def test_multiplier_windows_average_the_last_episodes_and_states_round_trip():
    pid = PIDLagrange(5.0, init=0.0, kp=0.0, ki=1.0, kd=0.0, window=3)
    pid.update_from_episodes([10.0, 20.0], fallback=99.0)  # J_c = 15
    assert pid.last_jc == 15.0 and pid.value == pytest.approx(10.0)
    pid.update_from_episodes([30.0, 40.0], fallback=99.0)  # window: 20, 30, 40
    assert pid.last_jc == pytest.approx(30.0)
    off = PIDLagrange(5.0, init=0.0, kp=0.0, ki=1.0, kd=0.0, window=0)
    off.update_from_episodes([10.0], fallback=7.0)
    assert off.last_jc == 7.0, "window 0: the batch's J_c"
    copy = PIDLagrange(5.0, kp=0.0, ki=1.0, kd=0.0, window=3)
    copy.load_state_dict(json.loads(json.dumps(pid.state_dict())))
    assert copy.update(6.0) == pid.update(6.0) and copy.recent == pid.recent
    asc = Lagrange(5.0, init=0.2, lr=0.05, window=2)
    back = Lagrange(5.0, init=0.0, lr=0.05, window=2)
    asc.update_from_episodes([9.0, 9.0, 1.0], fallback=0.0)
    back.load_state_dict(asc.state_dict())
    assert back.update(8.0) == asc.update(8.0)


def test_observing_episodes_fills_the_window_and_leaves_the_multiplier():
    """CPO's J_c comes from the window (observe_episodes) and never moves its multiplier."""
    pid = PIDLagrange(5.0, init=0.3, kp=1.0, ki=1.0, kd=0.0, window=3)
    assert pid.observe_episodes([10.0, 20.0], fallback=99.0) == 15.0
    assert pid.observe_episodes([30.0, 40.0], fallback=99.0) == pytest.approx(30.0)
    assert pid.value == 0.3 and pid.integral == 0.3, "the multiplier has not moved"
    off = Lagrange(5.0, init=0.2, lr=0.05, window=0)
    before = off.value
    assert off.observe_episodes([10.0], fallback=7.0) == 7.0 and off.value == before


def test_fine_tuning_carries_the_pid_state_of_its_initialisation(tmp_path):
    from cmaml_ros.rl import checkpoint

    cfg = RLConfig(lambda_optimizer="pid", pid_ki=0.05, cost_window=10)
    agent = Agent(8, 2, cfg)
    for c in (30.0, 25.0, 20.0):
        agent.lagrange.update_from_episodes([c], fallback=c)
    checkpoint.save(tmp_path / "init", agent_state(agent))
    state = checkpoint.load(tmp_path / "init")
    ft_cfg = RLConfig(lambda_optimizer="pid", pid_ki=0.05, cost_window=10, cost_limit=5.0)
    back = agent_from_state(state, cfg=ft_cfg)
    assert back.lagrange.value == agent.lagrange.value
    assert back.lagrange.integral == agent.lagrange.integral
    assert list(back.lagrange.recent) == [], "the J_c window restarts on the new task"
    assert back.lagrange.update(40.0) == agent.lagrange.copy().update(40.0)
    # Across kinds only lambda is carried (an ascent init into a PID fine-tuning, and back).
    asc = agent_from_state(state, cfg=RLConfig(lambda_optimizer="adam"))
    assert asc.lagrange.kind == "ascent" and asc.lagrange.value == pytest.approx(
        agent.lagrange.value
    )
    with pytest.raises(ValueError, match="lambda_optimizer"):
        RLConfig(lambda_optimizer="rmsprop").validate()
    with pytest.raises(ValueError, match="pid_ki must be >= 0"):
        RLConfig(lambda_optimizer="pid", pid_ki=-1.0).validate()


def test_negative_cost_limit_is_refused():
    with pytest.raises(ValueError, match="cost limit"):
        Lagrange(cost_limit=-1.0)
    with pytest.raises(ValueError, match=r"cost_limit must be >= 0, got -1\.0"):
        RLConfig(cost_limit=-1.0).validate()
    with pytest.raises(ValueError, match=r"algo must be trpo, .* or ppo-lag, got 'sac'"):
        RLConfig(algo="sac").validate()


# --- GAE, normaliser, critics --------------------------------------------------------------
def _naive_gae(r, v, v_next, done, gamma, lam):
    adv = np.zeros_like(r)
    for i in range(r.shape[1]):
        running = 0.0
        for t in reversed(range(r.shape[0])):
            delta = r[t, i] + gamma * v_next[t, i] - v[t, i]
            running = delta + gamma * lam * (1 - done[t, i]) * running
            adv[t, i] = running
    return adv


def test_gae_matches_the_textbook_recursion_and_cuts_at_episode_ends():
    rng = np.random.default_rng(0)
    r, v, vn = rng.normal(size=(3, 50, 4))
    done = (rng.random((50, 4)) < 0.1).astype(float)
    adv, ret = gae(r, v, vn, done, 0.99, 0.95)
    np.testing.assert_allclose(adv, _naive_gae(r, v, vn, done, 0.99, 0.95), rtol=1e-12)
    np.testing.assert_allclose(ret, adv + v)
    # A one-step episode end: the advantage is r + gamma V(next) - V, nothing more.
    t, i = np.argwhere(done)[0]
    assert adv[t, i] == pytest.approx(r[t, i] + 0.99 * vn[t, i] - v[t, i])


def test_running_norm_merges_batches_like_one_big_batch():
    rng = np.random.default_rng(1)
    chunks = [rng.normal(3.0, 2.0, size=(n, 5)) for n in (10, 300, 7)]
    norm = RunningNorm(5)
    for c in chunks:
        norm.update(torch.as_tensor(c))
    allx = np.concatenate(chunks)
    np.testing.assert_allclose(norm.mean.numpy(), allx.mean(0), rtol=1e-6)
    np.testing.assert_allclose(norm.var.numpy(), allx.var(0), rtol=1e-5)
    z = norm(torch.as_tensor(allx, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-4)


def test_critic_pair_holds_two_independent_critics():
    pair = CriticPair(6, (16, 16))
    obs = torch.randn(10, 6)
    v = pair(obs)
    assert v.shape == (2, 10)
    before = pair(obs)[1].detach().clone()
    pair.reset(0)
    torch.testing.assert_close(pair(obs)[1], before)  # resetting critic 0 leaves critic 1


def _autograd_critic_fit(critics, opt, obs, targets, epochs, batch_size, max_norm, gen):
    """The reference: the autograd loop `rl.critic_fit` replaces, as it was written."""
    per_critic = torch.zeros(2)
    for _ in range(epochs):
        perm = torch.randperm(obs.shape[0], generator=gen)
        for i in range(0, obs.shape[0], batch_size):
            idx = perm[i : i + batch_size]
            per_critic = (critics(obs[idx]) - targets[:, idx]).square().mean(1)
            opt.zero_grad()
            per_critic.sum().backward()
            critics.clip_grad_norm_(max_norm)
            opt.step()
    return per_critic.detach()


@pytest.mark.parametrize(
    ("n", "batch_size", "scale", "hidden"),
    [(1000, 128, 1.0, (64, 64)), (777, 100, 300.0, (64, 64)), (300, 64, 5.0, (16, 8, 4))],
)
def test_hand_written_critic_fit_equals_the_autograd_loop_bit_for_bit(n, batch_size, scale, hidden):
    """Parameters, Adam state and losses, over two calls (the second continues the state);
    scale 300 makes the gradients large enough that clipping acts."""
    from cmaml_ros.rl.algos import critic_optimizer
    from cmaml_ros.rl.critic_fit import fit_critics

    cfg = RLConfig(hidden=hidden)
    g = torch.Generator().manual_seed(n)
    obs = torch.randn(n, 12, generator=g)
    targets = scale * torch.randn(2, n, generator=g)
    fits = []
    for fit in (_autograd_critic_fit, fit_critics):
        torch.manual_seed(3)
        critics = CriticPair(12, hidden)
        opt = critic_optimizer(critics, cfg)
        gen = torch.Generator().manual_seed(11)
        losses = [fit(critics, opt, obs, targets, 3, batch_size, 40.0, gen) for _ in range(2)]
        fits.append((critics, opt, losses))
    (ref, ref_opt, ref_losses), (fast, fast_opt, fast_losses) = fits
    for a, b in zip(ref.parameters(), fast.parameters(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(ref_losses, fast_losses, strict=True):
        assert torch.equal(a, b)
    ref_state, fast_state = ref_opt.state_dict(), fast_opt.state_dict()
    assert ref_state["param_groups"] == fast_state["param_groups"]
    for k, st in ref_state["state"].items():
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(st[key], fast_state["state"][k][key]), (k, key)


def test_critic_fit_takes_any_other_optimiser_through_its_step():
    from cmaml_ros.rl.critic_fit import fit_critics

    obs, targets = torch.randn(200, 6), torch.randn(2, 200)
    results = []
    for fit in (_autograd_critic_fit, fit_critics):
        torch.manual_seed(0)
        critics = CriticPair(6, (8, 8))
        opt = torch.optim.SGD(critics.parameters(), lr=0.01, momentum=0.9)
        fit(critics, opt, obs, targets, 2, 32, 40.0, torch.Generator().manual_seed(1))
        results.append(critics(obs).detach())
    torch.testing.assert_close(results[0], results[1], rtol=0, atol=1e-6)


def test_agent_copy_is_independent_and_checkpoint_round_trips(tmp_path):
    from cmaml_ros.rl import checkpoint

    agent = Agent(8, 2, RLConfig(algo="trpo-lag", seed=4))
    batch = synthetic_batch(agent.policy)
    make_optimizer("trpo-lag", agent.cfg).update(agent, batch)
    clone = agent.copy()
    make_optimizer("trpo-lag", clone.cfg).update(clone, synthetic_batch(clone.policy, seed=9))
    assert not torch.equal(clone.policy.log_std, agent.policy.log_std)
    checkpoint.save(tmp_path / "ck", {"agent": agent_state(agent), "epoch": 1})
    back = agent_from_state(checkpoint.load(tmp_path / "ck")["agent"], obs_dim=8)
    obs = torch.randn(5, 8)
    torch.testing.assert_close(
        back.policy.dist_params(back.policy.obs_norm(obs))[0],
        agent.policy.dist_params(agent.policy.obs_norm(obs))[0],
    )
    torch.testing.assert_close(back.critics(obs), agent.critics(obs))
    assert back.lagrange.value == agent.lagrange.value
    assert (
        back.critic_opt.state_dict()["state"][0]["exp_avg"].shape == agent.critics.weights[0].shape
    )


def _conflicted_batch(policy, episode_cost: float):
    """Reward and cost both grow with turning left: the Lagrangian step at a small lambda
    raises the cost."""
    batch = synthetic_batch(policy)
    a1 = batch.act[:, 1]
    batch.adv_r = (a1 - a1.mean()) / a1.std()
    batch.adv_c = 3.0 * (a1 - a1.mean())
    batch.episode_costs = np.array([episode_cost])
    return batch


def _cost_change(policy, batch, before):
    from cmaml_ros.rl.trpo import set_flat_params

    ratio = torch.exp(policy.log_prob(batch.obs_norm, batch.act) - batch.logp)
    after = float((ratio * batch.adv_c).mean())
    set_flat_params(policy, before)
    return 1000.0 * (after - float(batch.adv_c.mean()))


@pytest.mark.parametrize(("episode_cost", "slack"), [(20.0, 0.0), (1.0, 2.0)])
def test_the_cost_line_search_keeps_the_predicted_cost_within_the_slack(episode_cost, slack):
    """d = 5, target 3: above it no step may raise the predicted cost; below it the step
    may spend at most the slack (target - J_c = 2)."""
    from cmaml_ros.rl.trpo import flat_params

    changes = {}
    for guarded in (False, True):
        cfg = RLConfig(algo="trpo-lag", cost_margin=0.4, cost_line_search=guarded, seed=1)
        agent = Agent(8, 2, cfg)
        before = flat_params(agent.policy)
        batch = _conflicted_batch(agent.policy, episode_cost)
        stats = make_optimizer("trpo-lag", cfg).policy_step(agent, batch)
        changes[guarded] = _cost_change(agent.policy, batch, before)
        if guarded:
            assert stats["predicted_cost_change"] == pytest.approx(changes[True], abs=1e-3)
    assert changes[False] > slack + 1.0  # unguarded, the step spends more than the slack
    assert changes[True] <= slack + 1e-6


def test_recovery_above_the_limit_steps_down_the_cost_only_then():
    from cmaml_ros.rl.trpo import flat_params

    for cost, falls in ((20.0, True), (4.0, False)):
        cfg = RLConfig(algo="trpo-lag", recovery_above_limit=True, seed=1)
        agent = Agent(8, 2, cfg)
        before = flat_params(agent.policy)
        batch = _conflicted_batch(agent.policy, cost)
        make_optimizer("trpo-lag", cfg).policy_step(agent, batch)
        assert (_cost_change(agent.policy, batch, before) < 0) == falls


def test_log_std_max_bounds_the_exploration_noise_from_the_start_and_after_updates():
    cfg = RLConfig(algo="trpo-lag", log_std_init=-0.5, log_std_max=-0.6, seed=2)
    agent = Agent(8, 2, cfg)
    assert float(agent.policy.log_std.max()) == pytest.approx(-0.6)
    with torch.no_grad():
        agent.policy.log_std.fill_(0.3)  # e.g. a meta-policy with std 1.35
    loaded = agent_from_state(agent_state(agent), cfg=cfg)  # a fine-tuning run's start
    assert float(loaded.policy.log_std.max()) == pytest.approx(-0.6)
    make_optimizer("trpo-lag", cfg).update(loaded, synthetic_batch(loaded.policy))
    assert float(loaded.policy.log_std.max()) <= -0.6
    free = agent_from_state(agent_state(agent), cfg=RLConfig(algo="trpo-lag"))
    assert float(free.policy.log_std.max()) == pytest.approx(0.3)
