"""Rollouts over a VectorEnv and GAE for reward and cost.

`Collector` keeps the env's current observations between epochs (episodes run across epoch
boundaries, as in OmniSafe and SB3). `collect` steps all B envs T times with the policy,
then evaluates both critics once on the whole (T, B) block and computes GAE(gamma, lambda)
for reward and cost, bootstrapping truncated episodes from the value of their final
observation and cutting the trace at every episode end.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch

from cmaml_ros.rl.nets import CriticPair, GaussianPolicy


@dataclass
class Batch:
    """One epoch of experience, flattened to N = T * B samples (torch, float32)."""

    obs_norm: torch.Tensor  # (N, obs_dim): observations as the policy saw them
    act: torch.Tensor  # (N, act_dim): the sampled (unclipped) actions
    logp: torch.Tensor  # (N,)
    adv_r: torch.Tensor  # (N,) reward advantage, standardised
    adv_c: torch.Tensor  # (N,) cost advantage, centred
    ret_r: torch.Tensor  # (N,) reward value targets
    ret_c: torch.Tensor  # (N,) cost value targets
    raw_obs: torch.Tensor  # (N, obs_dim): for the normaliser update after the epoch
    episode_returns: np.ndarray  # completed episodes in this epoch
    episode_costs: np.ndarray
    episode_lengths: np.ndarray
    cost_rate: float  # mean cost per step over the epoch
    max_episode_steps: int
    timing: dict = field(default_factory=dict)
    gae_inputs: _GaeInputs | None = None  # what `refresh_advantages` recomputes from
    held_steps: int = 0  # robot-steps an e-stop held still: left out of the N samples

    def refresh_advantages(self, critics: CriticPair, gamma: float, lam: float, lam_c: float):
        """Recompute advantages and value targets with other critics (e.g. critics fitted on
        this very batch before the first policy step of a task)."""
        if self.gae_inputs is None:
            raise ValueError("this batch keeps no GAE inputs")
        self.adv_r, self.adv_c, self.ret_r, self.ret_c = self.gae_inputs.advantages(
            critics, gamma, lam, lam_c
        )

    @property
    def n(self) -> int:
        return self.obs_norm.shape[0]

    @property
    def mean_episode_cost(self) -> float:
        """J_c: mean cost of the episodes finished this epoch (else cost rate x horizon)."""
        if len(self.episode_costs):
            return float(np.mean(self.episode_costs))
        return self.cost_rate * self.max_episode_steps

    @property
    def mean_episode_return(self) -> float:
        return float(np.mean(self.episode_returns)) if len(self.episode_returns) else float("nan")

    @property
    def mean_episode_length(self) -> float:
        return (
            float(np.mean(self.episode_lengths))
            if len(self.episode_lengths)
            else float(self.max_episode_steps)
        )


@dataclass
class _GaeInputs:
    """A rollout's (T, B) arrays, kept so advantages can be recomputed with other critics."""

    obs_n: torch.Tensor  # (T, B, obs_dim)
    last_obs_n: torch.Tensor  # (B, obs_dim): the observations after the last step
    trunc_at: list[tuple[int, int]]  # (t, env) of truncated (not terminated) episode ends
    trunc_obs_n: torch.Tensor | None  # their final observations
    rew: np.ndarray
    cost: np.ndarray
    done: np.ndarray
    keep: np.ndarray | None = None  # (T, B) bool: the samples to learn from (None: all)

    def advantages(self, critics: CriticPair, gamma: float, lam: float, lam_c: float):
        """GAE for reward (standardised) and cost (centred), bootstrapping truncated episodes
        from the value of their final observation; flat float32 tensors of the kept samples
        (standardised over them)."""
        t_len, b, obs_dim = self.obs_n.shape
        done = self.done
        with torch.no_grad():
            v = critics(self.obs_n.reshape(-1, obs_dim)).reshape(2, t_len, b).numpy()
            v_r, v_c = v[0], v[1]
            last = critics(self.last_obs_n).numpy()
            next_r = np.concatenate([v_r[1:], last[0][None]], axis=0) * (1.0 - done)
            next_c = np.concatenate([v_c[1:], last[1][None]], axis=0) * (1.0 - done)
            if self.trunc_at:
                fr, fc = critics(self.trunc_obs_n).numpy()
                for k, (t, i) in enumerate(self.trunc_at):
                    next_r[t, i], next_c[t, i] = fr[k], fc[k]
        adv_r, ret_r = gae(self.rew, v_r, next_r, done, gamma, lam)
        adv_c, ret_c = gae(self.cost, v_c, next_c, done, gamma, lam_c)
        if self.keep is not None:  # row-major, as reshape(-1): the kept samples in order
            adv_r, adv_c, ret_r, ret_c = (x[self.keep] for x in (adv_r, adv_c, ret_r, ret_c))
        adv_r = (adv_r - adv_r.mean()) / (adv_r.std() + 1e-8)
        adv_c = adv_c - adv_c.mean()

        def flat_t(x):
            return torch.as_tensor(x.reshape(-1), dtype=torch.float32)

        return flat_t(adv_r), flat_t(adv_c), flat_t(ret_r), flat_t(ret_c)


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    dones: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """GAE over (T, B) arrays; next_values already hold 0 / V(final obs) / V(s_t+1) per step.

    Returns (advantages, value targets).
    """
    t_len = rewards.shape[0]
    adv = np.zeros_like(rewards)
    running = np.zeros(rewards.shape[1], dtype=rewards.dtype)
    deltas = rewards + gamma * next_values - values
    not_done = 1.0 - dones
    for t in range(t_len - 1, -1, -1):
        running = deltas[t] + gamma * lam * not_done[t] * running
        adv[t] = running
    return adv, adv + values


class Collector:
    """Collects epochs of experience from one VectorEnv."""

    def __init__(self, env, seed: int = 0, cost_budget: float | None = None):
        """cost_budget: each episode ends, terminal, at the step its cost passes it
        (`RLConfig.cost_budget`; the in-process VectorEnv's gate)."""
        self.env = env
        self.cost_budget = cost_budget
        self.obs, _ = env.reset(seed=seed)
        self.generator = torch.Generator().manual_seed(seed)
        self.total_steps = 0
        self.acted_steps = 0  # steps act_while took (in no batch)
        self.held = np.zeros(env.num_envs, dtype=bool)  # robots an e-stop held at the last step

    def reset(self, seed: int | None = None) -> None:
        self.obs, _ = self.env.reset(seed=seed)

    def act_while(self, policy: GaussianPolicy, keep_going, generator=None) -> int:
        """Step the env with `policy` while `keep_going()`, learning nothing from it.

        For realtime sims, which do not wait: the robot keeps being driven (by the policy that
        collected the last batch) while an update runs, instead of holding a stale command.
        Episode bookkeeping goes on (episode returns stay whole); the steps are in no batch.
        Returns the number of steps taken.
        """
        n = 0
        gen = (
            generator if generator is not None else torch.Generator().manual_seed(self.total_steps)
        )
        while keep_going():
            with torch.no_grad():
                a, _, _ = policy.act(torch.as_tensor(self.obs, dtype=torch.float32), generator=gen)
            self.obs, _r, _te, _tr, info = self.env.step(a.numpy().astype(np.float64))
            held = info.get("held")
            self.held = held.copy() if held is not None else np.zeros_like(self.held)
            n += 1
            self.acted_steps += 1
        return n

    def collect(
        self,
        policy: GaussianPolicy,
        critics: CriticPair,
        steps_per_env: int,
        gamma: float = 0.99,
        lam: float = 0.95,
        lam_c: float = 0.95,
        advantages: bool = True,
    ) -> Batch:
        """steps_per_env steps of every env slot with `policy`. advantages=False leaves the
        advantages and value targets empty (NaN) for whoever updates to fill in with
        `Batch.refresh_advantages` (the learner's update process: a realtime robot is driven
        meanwhile instead of waiting for GAE here)."""
        env = self.env
        b, t_len = env.num_envs, steps_per_env
        obs_dim = env.single_observation_space.shape[0]
        raw = np.zeros((t_len, b, obs_dim), dtype=np.float32)
        obs_n = torch.zeros((t_len, b, obs_dim))
        acts = torch.zeros((t_len, b, 2))
        logps = torch.zeros((t_len, b))
        rew = np.zeros((t_len, b), dtype=np.float32)
        cost = np.zeros((t_len, b), dtype=np.float32)
        term = np.zeros((t_len, b), dtype=np.float32)
        done = np.zeros((t_len, b), dtype=np.float32)
        trunc_at: list[tuple[int, int]] = []
        trunc_obs: list[np.ndarray] = []
        ep_r, ep_c, ep_l = [], [], []
        t_policy = t_env = 0.0
        obs = self.obs
        # Steps an e-stop held still without ending the episode (a realtime sim's hold,
        # info["held"]): the command was not applied, so they are in no batch, and the step
        # before a hold ends its segment as a terminal one (the early-terminated MDP, as in
        # lockstep): the advantages of the steps before it see its cost, not the hold's.
        keep = np.ones((t_len, b), dtype=bool)
        for t in range(t_len):
            t0 = time.perf_counter()
            o = torch.as_tensor(obs, dtype=torch.float32)
            a, lp, on = policy.act(o, generator=self.generator)
            t1 = time.perf_counter()
            if self.cost_budget is None:
                next_obs, r, te, tr, info = env.step(a.numpy().astype(np.float64))
            else:
                next_obs, r, te, tr, info = env.step(
                    a.numpy().astype(np.float64), cost_budget=self.cost_budget
                )
            t2 = time.perf_counter()
            t_policy += t1 - t0
            t_env += t2 - t1
            raw[t], obs_n[t], acts[t], logps[t] = obs, on, a, lp
            rew[t], cost[t], term[t] = r, info["cost"], te
            d = te | tr
            done[t] = d
            held = info.get("held")
            if held is not None and held.any():
                keep[t] = ~held
                starts = held & ~self.held  # a hold begins: the step before it is terminal
                if t > 0:  # (at t = 0 that step was in the last batch: already learned from)
                    term[t - 1, starts] = done[t - 1, starts] = 1.0
                self.held = held.copy()
            elif self.held.any():
                self.held = np.zeros(b, dtype=bool)
            if d.any():
                for i in np.flatnonzero(tr & ~te):
                    trunc_at.append((t, int(i)))
                    trunc_obs.append(info["final_obs"][i])
                m = info["_episode"]
                ep_r.extend(info["episode"]["return"][m])
                ep_c.extend(info["episode"]["cost"][m])
                ep_l.extend(info["episode"]["length"][m])
            obs = next_obs
        self.obs = obs
        self.total_steps += t_len * b

        t0 = time.perf_counter()
        inputs = _GaeInputs(
            obs_n=obs_n,
            last_obs_n=policy.obs_norm(torch.as_tensor(obs, dtype=torch.float32)),
            trunc_at=trunc_at,
            trunc_obs_n=(
                policy.obs_norm(torch.as_tensor(np.stack(trunc_obs), dtype=torch.float32))
                if trunc_at
                else None
            ),
            rew=rew,
            cost=cost,
            done=done,
            keep=None if keep.all() else keep,
        )
        if advantages:
            adv_r, adv_c, ret_r, ret_c = inputs.advantages(critics, gamma, lam, lam_c)
        else:
            adv_r = adv_c = ret_r = ret_c = torch.full((int(keep.sum()),), float("nan"))
        t_gae = time.perf_counter() - t0
        if keep.all():  # views, no copies: a realtime learner acts again sooner (docs/ros.md)

            def kept(x: torch.Tensor) -> torch.Tensor:
                return x

        else:
            k = torch.as_tensor(keep.reshape(-1))

            def kept(x: torch.Tensor) -> torch.Tensor:
                return x[k]

        return Batch(
            obs_norm=kept(obs_n.reshape(-1, obs_dim)),
            act=kept(acts.reshape(-1, 2)),
            logp=kept(logps.reshape(-1)),
            adv_r=adv_r,
            adv_c=adv_c,
            ret_r=ret_r,
            ret_c=ret_c,
            raw_obs=kept(torch.as_tensor(raw.reshape(-1, obs_dim))),
            episode_returns=np.asarray(ep_r, dtype=np.float64),
            episode_costs=np.asarray(ep_c, dtype=np.float64),
            episode_lengths=np.asarray(ep_l, dtype=np.float64),
            cost_rate=float(cost[keep].mean()) if keep.any() else 0.0,
            max_episode_steps=env.cfg.max_episode_steps,
            timing={"rollout_env_s": t_env, "rollout_policy_s": t_policy, "gae_s": t_gae},
            gae_inputs=inputs,
            held_steps=int((~keep).sum()),
        )
