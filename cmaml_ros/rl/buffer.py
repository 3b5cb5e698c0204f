"""Rollouts over a VectorEnv and GAE for reward and cost.

`Collector` keeps the env's current observations between epochs (episodes run across epoch
boundaries, as in OmniSafe and SB3). `collect` steps all B envs T times with the policy,
then evaluates both critics once on the whole (T, B) block and computes GAE(gamma, lambda)
for reward and cost, bootstrapping truncated episodes from the value of their final
observation and cutting the trace at every episode end.
"""

from __future__ import annotations

import math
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
    # mean reward per step over the epoch's kept steps (a gated or unfinished episode's too):
    # return per env step, comparable whatever the episodes' lengths
    reward_rate: float = float("nan")
    # steps a safety filter replaced the policy's action in (the batch holds the policy's own
    # actions, the ones it proposed: how an intervention enters the update, Collector's doc)
    interventions: int = 0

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

    def cost_signal(self, measure: str = "episode") -> tuple[np.ndarray, float]:
        """(costs to window, J_c) under `RLConfig.cost_measure`: the finished episodes' costs
        and their mean, or ("rate") one value, the cost per step x the episode length."""
        if measure == "rate":
            j_c = self.cost_rate * self.max_episode_steps
            return np.array([j_c]), j_c
        return self.episode_costs, self.mean_episode_cost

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
    """Collects epochs of experience from one VectorEnv.

    Under a safety filter (cmaml_ros.safety.filters: `filter(obs, actions) -> (sent,
    intervened)`) the env gets the filter's actions, and the intervention enters the update
    as Recovery RL's relabelling with a cost: the batch holds the policy's own (proposed)
    actions and their log-probabilities with the world's outcome of what was sent, and each
    intervened step adds `intervention_cost` to that step's learning cost. The policy so
    learns that proposing that action there led to an override and a cost, and stops
    proposing it; it is never credited with the filter's action, which it did not sample (an
    on-policy step with its log-probabilities would be biased, and a cost on it would push
    the policy away from the safe action). The judged cost (episode costs, cost per step)
    stays the world's; `Batch.interventions` counts the overrides."""

    def __init__(
        self,
        env,
        seed: int = 0,
        cost_budget: float | None = None,
        safety_filter=None,
        intervention_cost: float = 0.0,
    ):
        """cost_budget: each episode ends, terminal, at the step its cost passes it
        (`RLConfig.cost_budget`; the in-process VectorEnv's gate); safety_filter and
        intervention_cost: see the class."""
        if not (intervention_cost >= 0 and math.isfinite(intervention_cost)):
            raise ValueError(f"intervention_cost must be >= 0, got {intervention_cost!r}")
        self.env = env
        self.cost_budget = cost_budget
        self.safety_filter, self.intervention_cost = safety_filter, float(intervention_cost)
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
            sent = a.numpy().astype(np.float64)
            if self.safety_filter is not None:
                sent, _hit = self.safety_filter.filter(self.obs, sent)
            self.obs, _r, _te, _tr, info = self.env.step(sent)
            held = info.get("held")
            self.held = held.copy() if held is not None else np.zeros_like(self.held)
            n += 1
            self.acted_steps += 1
        return n

    def _mark_holds(self, steps: _Steps, t: int, info: dict) -> None:
        """Steps an e-stop held still without ending the episode (a realtime sim's hold,
        info["held"]): the command was not applied, so they are in no batch, and the step
        before a hold ends its segment as a terminal one (the early-terminated MDP, as in
        lockstep): the advantages of the steps before it see its cost, not the hold's."""
        held = info.get("held")
        if held is not None and held.any():
            steps.keep[t] = ~held
            starts = held & ~self.held  # a hold begins: the step before it is terminal
            if t > 0:  # (at t = 0 that step was in the last batch: already learned from)
                steps.term[t - 1, starts] = steps.done[t - 1, starts] = 1.0
            self.held = held.copy()
        elif self.held.any():
            self.held = np.zeros(self.env.num_envs, dtype=bool)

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
        steps, obs, t_policy, t_env = _rollout(
            env,
            self.obs,
            t_len,
            lambda o: policy.act(o, generator=self.generator),
            self.cost_budget,
            self._mark_holds,
            self.safety_filter,
        )
        self.obs = obs
        self.total_steps += t_len * b
        return steps.batch(
            obs,
            policy,
            critics,
            (gamma, lam, lam_c),
            advantages,
            env.cfg.max_episode_steps,
            {"rollout_env_s": t_env, "rollout_policy_s": t_policy},
            self.intervention_cost,
        )


class LockstepCollector:
    """Collects one epoch for each of G groups of slots of one VectorEnv, in lockstep: group
    g (slots g*n .. g*n + n - 1, e.g. one task of a meta-batch) acts with its own policy and
    its own noise generator, and gets its own Batch.

    Why not G Collectors: one env step over all G*n slots costs less than G steps of n slots
    (the world's per-step Python is shared; docs/scaling.md). Each group's Batch equals, bit
    for bit, the one a Collector over a VectorEnv of that group's n slots alone would give
    (tested): a slot's world depends only on its own task and actions, and each group's
    actions come from its own forward on its own n rows with its own generator. (One forward
    over all the rows, where the policies are equal, is not used: a matmul's rows round
    differently with the row count, and a rollout turns the last bit into another
    trajectory within a few steps.)
    In-process envs only: no e-stop holds (a realtime sim's `held`) are expected here.
    """

    def __init__(
        self,
        env,
        groups: int,
        seeds: list[int],
        cost_budget: float | None = None,
        safety_filter=None,
        intervention_cost: float = 0.0,
    ):
        """safety_filter, intervention_cost: as Collector's (the filter acts per robot: a
        group's batch is the one its Collector alone would give)."""
        self.safety_filter, self.intervention_cost = safety_filter, float(intervention_cost)
        if groups < 1 or env.num_envs % groups:
            raise ValueError(f"{env.num_envs} env slots do not split into {groups} groups")
        if len(seeds) != groups:
            raise ValueError(f"{groups} groups need {groups} seeds, got {len(seeds)}")
        self.env, self.groups, self.cost_budget = env, groups, cost_budget
        self.n = env.num_envs // groups
        # VectorEnv.reset's seed only draws random tasks (none here: every slot has its task),
        # so one reset serves every group's seed.
        self.obs, _ = env.reset(seed=seeds[0])
        self.generators = [torch.Generator().manual_seed(s) for s in seeds]

    def collect(
        self,
        policies: list[GaussianPolicy],
        critics: list[CriticPair],
        steps_per_env: int,
        gamma: float = 0.99,
        lam: float = 0.95,
        lam_c: float = 0.95,
    ) -> list[Batch]:
        """steps_per_env steps of every slot, group g acting with policies[g]; one Batch per
        group (its advantages from critics[g]). The env's time is shared equally among the
        groups' timings."""
        env, g_n, n = self.env, self.groups, self.n
        if len(policies) != g_n or len(critics) != g_n:
            raise ValueError(f"{g_n} groups need {g_n} policies and critics")

        def act(o: torch.Tensor):
            parts = [
                p.act(o[g * n : (g + 1) * n], generator=self.generators[g])
                for g, p in enumerate(policies)
            ]
            return tuple(torch.cat(x) for x in zip(*parts, strict=True))

        steps, obs, t_policy, t_env = _rollout(
            env, self.obs, steps_per_env, act, self.cost_budget, None, self.safety_filter
        )
        self.obs = obs
        t_env, t_policy = t_env / g_n, t_policy / g_n
        return [
            steps.slots(g * n, (g + 1) * n).batch(
                obs[g * n : (g + 1) * n],
                policies[g],
                critics[g],
                (gamma, lam, lam_c),
                True,
                env.cfg.max_episode_steps,
                {"rollout_env_s": t_env, "rollout_policy_s": t_policy},
                self.intervention_cost,
            )
            for g in range(g_n)
        ]


def _rollout(
    env, obs, t_len: int, act, cost_budget: float | None, after_step=None, safety_filter=None
):
    """t_len steps of every slot of `env` from `obs`, acting with act(obs tensor) -> (actions,
    log-probs, normalised obs); after_step(steps, t, info): what a collector adds per step;
    safety_filter (cmaml_ros.safety.filters): between the policy's actions and the env, its
    replacements marked in `steps.intervened`. Returns (the _Steps, the observations after
    the last step, policy s, env s)."""
    steps = _Steps(t_len, env.num_envs, env.single_observation_space.shape[0])
    # (the kwarg only when there is a budget: sims over ROS take no cost_budget)
    gate = {} if cost_budget is None else {"cost_budget": cost_budget}
    t_policy = t_env = 0.0
    for t in range(t_len):
        t0 = time.perf_counter()
        a, lp, on = act(torch.as_tensor(obs, dtype=torch.float32))
        sent = a.numpy().astype(np.float64)
        if safety_filter is not None:
            sent, steps.intervened[t] = safety_filter.filter(obs, sent)
        t1 = time.perf_counter()
        next_obs, r, te, tr, info = env.step(sent, **gate)
        t2 = time.perf_counter()
        t_policy += t1 - t0
        t_env += t2 - t1
        steps.record(t, obs, on, a, lp, r, te, tr, info)
        if "intervened" in info:  # a filter outside the process (ROS: what the sim received)
            steps.intervened[t] |= info["intervened"]
        if after_step is not None:
            after_step(steps, t, info)
        obs = next_obs
    return steps, obs, t_policy, t_env


class _Steps:
    """One rollout's (T, B) arrays, as the steps come; `batch` makes the Batch of them."""

    def __init__(self, t_len: int, b: int, obs_dim: int):
        self.t_len, self.b, self.obs_dim = t_len, b, obs_dim
        self.raw = np.zeros((t_len, b, obs_dim), dtype=np.float32)
        self.obs_n = torch.zeros((t_len, b, obs_dim))
        self.acts = torch.zeros((t_len, b, 2))
        self.logps = torch.zeros((t_len, b))
        self.rew = np.zeros((t_len, b), dtype=np.float32)
        self.cost = np.zeros((t_len, b), dtype=np.float32)
        self.term = np.zeros((t_len, b), dtype=np.float32)
        self.done = np.zeros((t_len, b), dtype=np.float32)
        self.keep = np.ones((t_len, b), dtype=bool)
        self.intervened = np.zeros((t_len, b), dtype=bool)  # a safety filter replaced the action
        # in step order, and in slot order within a step:
        self.episodes: list[tuple[int, int, float, float, float]] = []  # (t, slot, R, C, len)
        self.truncated: list[tuple[int, int, np.ndarray]] = []  # (t, slot, final obs)

    def record(self, t, obs, on, a, lp, r, te, tr, info) -> None:
        self.raw[t], self.obs_n[t], self.acts[t], self.logps[t] = obs, on, a, lp
        self.rew[t], self.cost[t], self.term[t] = r, info["cost"], te
        d = te | tr
        self.done[t] = d
        if d.any():
            for i in np.flatnonzero(tr & ~te):
                self.truncated.append((t, int(i), info["final_obs"][i]))
            ep = info["episode"]
            for i in np.flatnonzero(info["_episode"]):
                self.episodes.append((t, int(i), ep["return"][i], ep["cost"][i], ep["length"][i]))

    def slots(self, lo: int, hi: int) -> _Steps:
        """The same steps of slots lo..hi-1 only (views), renumbered from 0."""
        part = _Steps.__new__(_Steps)
        part.t_len, part.b, part.obs_dim = self.t_len, hi - lo, self.obs_dim
        names = ("raw", "obs_n", "acts", "logps", "rew", "cost", "term", "done", "keep")
        for name in (*names, "intervened"):
            setattr(part, name, getattr(self, name)[:, lo:hi])
        part.episodes = [(t, i - lo, *e) for t, i, *e in self.episodes if lo <= i < hi]
        part.truncated = [(t, i - lo, f) for t, i, f in self.truncated if lo <= i < hi]
        return part

    def batch(
        self,
        last_obs: np.ndarray,
        policy: GaussianPolicy,
        critics: CriticPair,
        gae_params: tuple[float, float, float],
        advantages: bool,
        max_episode_steps: int,
        timing: dict,
        intervention_cost: float = 0.0,
    ) -> Batch:
        """intervention_cost: added to the learning cost of each step a safety filter
        intervened in (the judged cost, the episodes' and cost_rate, stays the world's)."""
        t0 = time.perf_counter()
        obs_dim, keep = self.obs_dim, self.keep
        trunc, episodes = self.truncated, self.episodes
        inputs = _GaeInputs(
            obs_n=self.obs_n,
            last_obs_n=policy.obs_norm(torch.as_tensor(last_obs, dtype=torch.float32)),
            trunc_at=[(t, i) for t, i, _ in trunc],
            trunc_obs_n=(
                policy.obs_norm(
                    torch.as_tensor(np.stack([f for *_, f in trunc]), dtype=torch.float32)
                )
                if trunc
                else None
            ),
            rew=self.rew,
            cost=(
                self.cost + np.float32(intervention_cost) * self.intervened
                if intervention_cost and self.intervened.any()
                else self.cost
            ),
            done=self.done,
            keep=None if keep.all() else keep,
        )
        if advantages:
            adv_r, adv_c, ret_r, ret_c = inputs.advantages(critics, *gae_params)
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
            obs_norm=kept(self.obs_n.reshape(-1, obs_dim)),
            act=kept(self.acts.reshape(-1, 2)),
            logp=kept(self.logps.reshape(-1)),
            adv_r=adv_r,
            adv_c=adv_c,
            ret_r=ret_r,
            ret_c=ret_c,
            raw_obs=kept(torch.as_tensor(self.raw.reshape(-1, obs_dim))),
            episode_returns=np.asarray([e[2] for e in episodes], dtype=np.float64),
            episode_costs=np.asarray([e[3] for e in episodes], dtype=np.float64),
            episode_lengths=np.asarray([e[4] for e in episodes], dtype=np.float64),
            cost_rate=float(self.cost[keep].mean()) if keep.any() else 0.0,
            max_episode_steps=max_episode_steps,
            timing={**timing, "gae_s": t_gae},
            gae_inputs=inputs,
            held_steps=int((~keep).sum()),
            reward_rate=float(self.rew[keep].mean()) if keep.any() else 0.0,
            interventions=int(self.intervened[keep].sum()),
        )
