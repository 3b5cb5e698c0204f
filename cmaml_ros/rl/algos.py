"""Safe RL optimisers behind one interface: `optimizer.update(agent, batch)` updates in place.

An `Agent` bundles what an update changes: the policy (with its observation normaliser),
the reward and cost critics with their Adam states, and the Lagrange multiplier. `meta/`
adapts copies of a meta-agent (`agent.copy()`) with any optimiser; swapping TRPO-Lag for CPO
is `make_optimizer("cpo", cfg)`.

Variants are small overrides of `TRPO` (OmniSafe's structure): TRPO-Lag changes the
surrogate advantage, CPO changes the policy step; PPO(-Lag) replaces the step by clipped
first-order epochs.
"""

from __future__ import annotations

import copy
import math
import time

import torch

from cmaml_ros.rl.buffer import Batch
from cmaml_ros.rl.checkpoint import CheckpointError
from cmaml_ros.rl.config import RLConfig
from cmaml_ros.rl.critic_fit import fit_critics
from cmaml_ros.rl.lagrange import Multiplier, make_lagrange
from cmaml_ros.rl.nets import CriticPair, GaussianPolicy
from cmaml_ros.rl.trpo import (
    FisherVectorProduct,
    backtracking_line_search,
    conjugate_gradient,
    cpo_step,
    flat_grad,
    mean_kl,
)


class Agent:
    """Policy (+ normaliser), reward critic, cost critic, multiplier, and their optimiser states."""

    def __init__(self, obs_dim: int, act_dim: int, cfg: RLConfig):
        torch.manual_seed(cfg.seed)
        self.cfg = cfg
        self.policy = GaussianPolicy(obs_dim, act_dim, cfg.hidden, cfg.log_std_init)
        self.critics = CriticPair(obs_dim, cfg.hidden)  # reward critic 0, cost critic 1
        self.lagrange: Multiplier = make_lagrange(cfg)
        bound_log_std(self.policy, cfg)
        self.reset_optimizers()

    def reset_optimizers(self) -> None:
        self.critic_opt = critic_optimizer(self.critics, self.cfg)
        self.actor_opt = torch.optim.Adam(self.policy.parameters(), lr=self.cfg.ppo_lr, fused=True)

    @property
    def obs_dim(self) -> int:
        return self.policy.obs_dim

    def copy(self) -> Agent:
        """An independent copy with fresh optimiser states (for per-task adaptation)."""
        new = copy.copy(self)
        new.policy = copy.deepcopy(self.policy)
        new.critics = copy.deepcopy(self.critics)
        new.lagrange = carry_lagrange(self.lagrange.state_dict(), self.cfg)
        new.reset_optimizers()
        return new


@torch.no_grad()
def bound_log_std(policy: GaussianPolicy, cfg: RLConfig) -> None:
    """cfg.log_std_max, where set, bounds the policy's exploration noise from its first
    rollout on (a loaded initialisation's too) and after every update."""
    if cfg.log_std_max is not None:
        policy.log_std.clamp_(max=cfg.log_std_max)


def carry_lagrange(state: dict, cfg: RLConfig) -> Multiplier:
    """The one carry-over rule, for every initialisation handed to another run (adaptation,
    fine-tuning): a multiplier of `cfg`'s kind, cost limit and gains that starts at the
    saved lambda; a PID controller also takes the saved integral and filters (when the saved
    state is a PID's). The J_c window starts empty: its episodes belong to the new run."""
    lag = make_lagrange(cfg, init=float(state["multiplier"]))
    if lag.kind == "pid" and state.get("kind") == "pid":
        carried = {
            k: state[k] for k in ("multiplier", "integral", "p_ema", "cost_ema", "cost_history")
        }
        lag.load_state_dict({**carried, "cost_limit": cfg.cost_target, "window": cfg.cost_window})
    return lag


def optim_state_from_json(state: dict) -> dict:
    """An optimiser state dict as read back from JSON (its per-parameter keys are ints)."""
    return {
        "state": {int(k): v for k, v in state["state"].items()},
        "param_groups": state["param_groups"],
    }


def critic_optimizer(critic: CriticPair, cfg: RLConfig) -> torch.optim.Adam:
    """Adam with OmniSafe's critic L2 term: critic_l2 * ||W||^2 added to the loss has the
    gradient 2 * critic_l2 * W, which is Adam's weight_decay (weights only, not biases)."""
    weights = list(critic.weights)
    biases = list(critic.biases)
    groups = [{"params": weights, "weight_decay": 2.0 * cfg.critic_l2}, {"params": biases}]
    return torch.optim.Adam(groups, lr=cfg.critic_lr, fused=True)


def agent_state(agent: Agent) -> dict:
    """Everything needed to rebuild the agent exactly, for `checkpoint.save`."""
    return {
        "obs_dim": agent.policy.obs_dim,
        "act_dim": agent.policy.act_dim,
        "config": agent.cfg.to_dict(),
        "policy": dict(agent.policy.state_dict()),
        "critics": dict(agent.critics.state_dict()),
        "critic_opt": agent.critic_opt.state_dict(),
        "actor_opt": agent.actor_opt.state_dict(),
        "lagrange": agent.lagrange.state_dict(),
    }


def agent_from_state(state: dict, obs_dim: int | None = None, cfg: RLConfig | None = None) -> Agent:
    """Rebuild an agent from `agent_state` output; refuses a checkpoint for another obs size.

    With `cfg`, the stored networks are loaded into an agent of that (compatible) config,
    with fresh optimisers (e.g. fine-tuning with another algorithm or cost limit).
    """
    try:
        saved_obs, act_dim = int(state["obs_dim"]), int(state["act_dim"])
        saved_cfg = RLConfig.from_dict(state["config"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint does not describe an agent: {e}") from None
    if obs_dim is not None and saved_obs != obs_dim:
        raise CheckpointError(
            f"checkpoint was made for observations of size {saved_obs}; this environment has {obs_dim}"
        )
    use_cfg = cfg or saved_cfg
    if tuple(use_cfg.hidden) != tuple(saved_cfg.hidden):
        raise CheckpointError(
            f"checkpoint networks are {saved_cfg.hidden}, the config asks for {use_cfg.hidden}"
        )
    agent = Agent(saved_obs, act_dim, use_cfg)
    try:
        agent.policy.load_state_dict(state["policy"])
        agent.critics.load_state_dict(state["critics"])
        if cfg is None:
            agent.critic_opt.load_state_dict(optim_state_from_json(state["critic_opt"]))
            agent.actor_opt.load_state_dict(optim_state_from_json(state["actor_opt"]))
            lag = dict(state["lagrange"])
            if "optimizer" in lag:
                lag["optimizer"] = optim_state_from_json(lag["optimizer"])
            agent.lagrange.load_state_dict(lag)
        else:
            agent.lagrange = carry_lagrange(state["lagrange"], use_cfg)
            bound_log_std(agent.policy, use_cfg)
    except (KeyError, RuntimeError, ValueError, TypeError) as e:
        raise CheckpointError(f"checkpoint tensors do not fit the agent: {e}") from None
    return agent


def explained_variance(pred: torch.Tensor, target: torch.Tensor) -> float:
    var = torch.var(target)
    return float("nan") if var < 1e-12 else float(1.0 - torch.var(target - pred) / var)


class TRPO:
    """Unconstrained TRPO (the MAML-TRPO baseline's inner loop); the base of the others."""

    name = "trpo"
    uses_lagrange = False

    def __init__(self, cfg: RLConfig):
        self.cfg = cfg

    # --- what variants override -------------------------------------------------------------
    def surrogate_advantage(self, agent: Agent, batch: Batch) -> torch.Tensor:
        return batch.adv_r

    def policy_step(self, agent: Agent, batch: Batch) -> dict:
        guard = self._cost_guard(agent.policy, batch) if self.cfg.cost_line_search else None
        stats = self._trpo_step(agent.policy, batch, self.surrogate_advantage(agent, batch), guard)
        bound_log_std(agent.policy, self.cfg)
        return stats

    def _cost_guard(self, policy: GaussianPolicy, batch: Batch):
        """accept() -> (ok, predicted J_c change) at the policy's current parameters: the
        change is episode length x the cost surrogate's change (the linear model CPO's
        "per-step" units use); ok while J_c + change stays at the target, or, above it,
        while the change is not an increase."""
        obs, act, logp_old, adv_c = batch.obs_norm, batch.act, batch.logp, batch.adv_c
        horizon = batch.mean_episode_length
        slack = self.cfg.cost_target - batch.cost_signal(self.cfg.cost_measure)[1]
        with torch.no_grad():
            base = float(self._surrogate_loss(policy, obs, act, logp_old, adv_c))

        def guard() -> tuple[bool, float]:
            with torch.no_grad():
                now = float(self._surrogate_loss(policy, obs, act, logp_old, adv_c))
            change = horizon * (base - now)  # the loss is minus the surrogate
            return change <= max(slack, 0.0), change

        return guard

    # --- the update -------------------------------------------------------------------------
    def update(self, agent: Agent, batch: Batch) -> dict:
        t0 = time.perf_counter()
        stats: dict = {}
        with torch.no_grad():
            v_r, v_c = agent.critics(batch.obs_norm)
        ev_r, ev_c = explained_variance(v_r, batch.ret_r), explained_variance(v_c, batch.ret_c)
        if self.uses_lagrange:
            agent.lagrange.update_from_episodes(*batch.cost_signal(self.cfg.cost_measure))
        stats.update(self.policy_step(agent, batch))
        t1 = time.perf_counter()
        stats["loss_v_r"], stats["loss_v_c"] = self.fit_critics(agent, batch)
        t2 = time.perf_counter()
        # The normaliser moves once per epoch, after the update (see nets.py).
        agent.policy.obs_norm.update(batch.raw_obs)
        stats.update(
            lambda_=agent.lagrange.value,
            explained_variance_r=ev_r,
            explained_variance_c=ev_c,
            entropy=float(agent.policy.entropy().detach()),
            policy_update_s=t1 - t0,
            critic_update_s=t2 - t1,
        )
        return stats

    def _trpo_step(
        self, policy: GaussianPolicy, batch: Batch, adv: torch.Tensor, cost_guard=None
    ) -> dict:
        cfg = self.cfg
        obs, act, logp_old = batch.obs_norm, batch.act, batch.logp
        old_mean, old_log_std = policy.snapshot(obs)
        loss_before = self._surrogate_loss(policy, obs, act, logp_old, adv)
        g = -flat_grad(loss_before, policy)  # ascent direction of the surrogate
        fvp = FisherVectorProduct(policy, obs[:: cfg.fvp_subsample], cfg.cg_damping)
        x = conjugate_gradient(fvp, g, cfg.cg_iters)
        xhx = float(torch.dot(x, fvp(x)))
        step = math.sqrt(2 * cfg.target_kl / (xhx + 1e-8)) * x
        loss0 = float(loss_before.detach())

        def accept():
            with torch.no_grad():
                loss = float(self._surrogate_loss(policy, obs, act, logp_old, adv))
                kl = float(mean_kl(policy, obs, old_mean, old_log_std))
            improve = loss0 - loss
            ok = math.isfinite(loss) and improve > 0 and kl <= cfg.target_kl
            out = {"kl": kl, "surrogate_improvement": improve}
            if ok and cost_guard is not None:
                ok, out["predicted_cost_change"] = cost_guard()
                out["cost_guard_refused"] = not ok
            return ok, out

        k, frac, ls = backtracking_line_search(
            policy, step, accept, cfg.line_search_steps, cfg.line_search_decay
        )
        kl = ls.get("kl", 0.0) if k else 0.0
        stats = {"kl": kl, "line_search_step": k, "step_fraction": frac, "xHx": xhx}
        if cost_guard is not None:
            stats["predicted_cost_change"] = ls.get("predicted_cost_change", 0.0) if k else 0.0
        return stats

    @staticmethod
    def _surrogate_loss(policy, obs, act, logp_old, adv) -> torch.Tensor:
        ratio = torch.exp(policy.log_prob(obs, act) - logp_old)
        return -(ratio * adv).mean()

    def fit_critics(self, agent: Agent, batch: Batch) -> tuple[float, float]:
        """critic_iters epochs of minibatch MSE regression, both critics at once (the
        hand-written steps of `rl.critic_fit`, equal to the autograd loop bit for bit)."""
        cfg = self.cfg
        n = batch.obs_norm.shape[0]
        last = fit_critics(
            agent.critics,
            agent.critic_opt,
            batch.obs_norm,
            torch.stack([batch.ret_r, batch.ret_c]),
            cfg.critic_iters,
            cfg.critic_batch,
            cfg.max_grad_norm,
            torch.Generator().manual_seed(cfg.seed + n),
        )
        return float(last[0]), float(last[1])


class TRPOLag(TRPO):
    """TRPO on (A_r - lambda A_c) / (1 + lambda), lambda by projected ascent on J_c - d."""

    name = "trpo-lag"
    uses_lagrange = True

    def surrogate_advantage(self, agent: Agent, batch: Batch) -> torch.Tensor:
        if (
            self.cfg.recovery_above_limit
            and batch.cost_signal(self.cfg.cost_measure)[1] > self.cfg.cost_limit
        ):
            return -batch.adv_c  # recovery: only down the cost (the step is scale-free)
        lam = agent.lagrange.value
        return (batch.adv_r - lam * batch.adv_c) / (1.0 + lam)


class CPO(TRPO):
    """Constrained Policy Optimization: the step solves the linear-quadratic problem."""

    name = "cpo"

    def policy_step(self, agent: Agent, batch: Batch) -> dict:
        cfg = self.cfg
        policy = agent.policy
        obs, act, logp_old = batch.obs_norm, batch.act, batch.logp
        old_mean, old_log_std = policy.snapshot(obs)
        loss_r = self._surrogate_loss(policy, obs, act, logp_old, batch.adv_r)
        g = -flat_grad(loss_r, policy)
        loss_c = -self._surrogate_loss(policy, obs, act, logp_old, batch.adv_c)  # cost surrogate
        b = flat_grad(loss_c, policy)
        fvp = FisherVectorProduct(policy, obs[:: max(cfg.fvp_subsample, 4)], cfg.cg_damping)
        x = conjugate_gradient(fvp, g, cfg.cg_iters)
        p = conjugate_gradient(fvp, b, cfg.cg_iters)
        q = float(torch.dot(x, fvp(x)))
        # The constraint value c: per episode, J_c - d, as OmniSafe 0.5's CPO (the default),
        # per step, (J_c - d) / episode length, or per discounted horizon, (J_c - d)(1 - gamma)
        # (`cpo_constraint_units`). b is the gradient of a per-step surrogate, so "episode"
        # weighs the excess ~episode-length times more than the linear model of the cost
        # predicts (nearly every violated step is then a recovery step), "per-step" as much
        # (it under-corrects: the discounted advantages see ~1/(1 - gamma) of the episode),
        # "horizon" in between (docs/safety-development.md, round 4).
        # J_c: this batch's episodes, or (cost_window > 0) the last cost_window episodes,
        # kept in the agent's (unused) multiplier so a checkpoint carries them.
        j_c = agent.lagrange.observe_episodes(*batch.cost_signal(cfg.cost_measure))
        c = j_c - cfg.cost_target
        if cfg.cpo_constraint_units == "per-step":
            c = c / (batch.mean_episode_length + 1e-8)
        elif cfg.cpo_constraint_units == "horizon":
            c = c * (1.0 - cfg.gamma)
        st = cpo_step(g, b, c, x, p, q, cfg.target_kl)
        r0, c0 = float(loss_r.detach()), float(loss_c.detach())

        def accept():
            with torch.no_grad():
                lr_ = float(self._surrogate_loss(policy, obs, act, logp_old, batch.adv_r))
                lc_ = float(-self._surrogate_loss(policy, obs, act, logp_old, batch.adv_c))
                kl = float(mean_kl(policy, obs, old_mean, old_log_std))
            improve, cost_diff = r0 - lr_, lc_ - c0
            ok = (
                math.isfinite(lr_)
                and math.isfinite(lc_)
                and not (st.case > 1 and improve < 0)
                and cost_diff <= max(-c, 0.0)
                and kl <= 1.5 * cfg.target_kl
            )
            return ok, {
                "kl": kl,
                "surrogate_improvement": improve,
                "cost_surrogate_change": cost_diff,
            }

        k, frac, ls = backtracking_line_search(
            policy, st.direction, accept, 20, cfg.line_search_decay
        )
        return {
            "kl": ls.get("kl", 0.0) if k else 0.0,
            "line_search_step": k,
            "step_fraction": frac,
            "cpo_case": st.case,
            "cpo_jc": j_c,
            "cpo_lambda": st.lambda_star,
            "cpo_nu": st.nu_star,
            "xHx": q,
        }


class PPO(TRPO):
    """Clipped PPO epochs with Adam (early stop at ppo_target_kl)."""

    name = "ppo"

    def policy_step(self, agent: Agent, batch: Batch) -> dict:
        cfg = self.cfg
        policy = agent.policy
        adv = self.surrogate_advantage(agent, batch)
        obs, act, logp_old = batch.obs_norm, batch.act, batch.logp
        old_mean, old_log_std = policy.snapshot(obs)
        n = obs.shape[0]
        gen = torch.Generator().manual_seed(cfg.seed + 7 * n)
        kl = 0.0
        epochs = 0
        for _ in range(cfg.ppo_iters):
            perm = torch.randperm(n, generator=gen)
            for i in range(0, n, cfg.ppo_batch):
                idx = perm[i : i + cfg.ppo_batch]
                ratio = torch.exp(policy.log_prob(obs[idx], act[idx]) - logp_old[idx])
                clipped = torch.clamp(ratio, 1 - cfg.ppo_clip, 1 + cfg.ppo_clip)
                loss = -torch.min(ratio * adv[idx], clipped * adv[idx]).mean()
                agent.actor_opt.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(policy.parameters(), cfg.max_grad_norm)
                agent.actor_opt.step()
            epochs += 1
            with torch.no_grad():
                kl = float(mean_kl(policy, obs, old_mean, old_log_std))
            if kl > cfg.ppo_target_kl:
                break
        return {"kl": kl, "ppo_epochs": epochs}


class PPOLag(PPO):
    name = "ppo-lag"
    uses_lagrange = True

    def surrogate_advantage(self, agent: Agent, batch: Batch) -> torch.Tensor:
        return TRPOLag.surrogate_advantage(self, agent, batch)


OPTIMIZERS = {cls.name: cls for cls in (TRPO, TRPOLag, CPO, PPO, PPOLag)}


def prefit_critics(optimizer, agent, batch: Batch, cfg: RLConfig) -> None:
    """Fit both critics on `batch` (the usual critic epochs), then recompute its advantages
    with them: the first policy step of a task then learns from a fitted reward critic
    instead of a freshly initialised one (docs/safety-development.md)."""
    optimizer.fit_critics(agent, batch)
    batch.refresh_advantages(agent.critics, cfg.gamma, cfg.lam, cfg.lam_c)


def make_optimizer(algo: str, cfg: RLConfig) -> TRPO:
    if algo not in OPTIMIZERS:
        raise ValueError(f"unknown algorithm {algo!r}; valid: {', '.join(OPTIMIZERS)}")
    return OPTIMIZERS[algo](cfg)
