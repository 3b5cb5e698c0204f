"""One task's inner loop, as a pure function of its inputs: the unit a worker (or Ray) runs.

`run_task(job)` starts from the meta-agent (policy, meta cost critic, meta lambda) with a
fresh reward critic, runs N adaptation steps of the inner optimiser on the task, collects
fresh rollouts of the adapted policy and returns the task's meta-gradient terms. It depends
only on `job` (its env is built from the task and seed), so serial, process-parallel and
distributed runs give identical results. `run_tasks(jobs)` runs several tasks' inner loops in
lockstep on one env of all their slots (each worker's share of a meta-batch): the same
results, bit for bit, sooner.
"""

from __future__ import annotations

import copy
import math
import multiprocessing as mp
import signal
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from cmaml_ros.env import VectorEnv
from cmaml_ros.rl.algos import agent_from_state, make_optimizer, prefit_critics
from cmaml_ros.rl.buffer import Batch, Collector, LockstepCollector
from cmaml_ros.rl.config import RLConfig
from cmaml_ros.rl.nets import CriticPair, GaussianPolicy
from cmaml_ros.rl.trpo import flat_grad, flat_params, policy_params
from cmaml_ros.safety.filters import make_safety_filter


@dataclass
class TaskJob:
    meta_state: dict  # rl.algos.agent_state of the meta-agent
    task: int
    seed: int
    inner_algo: str  # trpo-lag | cpo | trpo
    rl_cfg: dict  # RLConfig as a dict
    suite: str
    goal_lidar: bool
    num_envs: int
    steps_per_env: int
    inner_steps: int
    meta_lambda: float  # lambda in the outer Lagrangian (0 for MAML-TRPO)
    use_cost: bool  # False: reward-only meta-gradient (MAML-TRPO)
    nthread: int | None = 1
    prefit_critics: bool = False  # fit both critics on the first rollout before the first step
    meta_critic_data: bool = False  # return the meta-policy's rollout for the meta cost critic
    # Levers of the meta-objective (profiles.py: meta_cost_adv, inner_obs_norm):
    standardize_cost_adv: bool = False  # cost advantages scaled to unit std in the meta-gradients
    meta_obs_norm: bool = False  # the inner steps keep theta's observation normaliser
    pre_score: bool = False  # return the meta-policy's score on its own rollout (e-maml)
    hessian: bool = False  # add MAML's second-order term to the policy gradient (hessian)


@dataclass
class TaskResult:
    task: int
    policy_grad: torch.Tensor  # grad of the outer Lagrangian at the adapted policy (ascent)
    eta_grad: torch.Tensor  # grad of the meta-policy's expected cost (meta cost critic advantages)
    critic_grad: list[
        torch.Tensor
    ]  # first-order grad of the cost-critic loss at the adapted critic
    adapted_flat: torch.Tensor  # adapted policy parameters (for Reptile)
    norm_stats: tuple  # (n, mean, var) of the meta-policy's observations
    meta_return: float  # mean episode return / cost of the meta-policy (first rollouts)
    meta_cost: float
    adapted_return: float  # ... and of the adapted policy (fresh rollouts)
    adapted_cost: float
    inner: list[dict] = field(default_factory=list)
    adapted_cost_per_step: float = float("nan")  # cost per env step of the fresh rollouts
    adapted_return_per_step: float = float("nan")  # ... and reward per env step
    # grad_theta of the mean log-probability of the meta-policy's own (pre-update) rollout:
    # the sampling term of the exact meta-gradient that first order drops (E-MAML)
    pre_score: torch.Tensor | None = None
    meta_obs: torch.Tensor | None = None  # the meta-policy's rollout: normalised observations
    meta_ret_c: torch.Tensor | None = None  # ... and its cost value targets
    # seconds of this task's work by part (bench scale's breakdown; no result depends on it)
    timing: dict = field(default_factory=dict)


def _cost_adv(batch: Batch, standardize: bool) -> torch.Tensor:
    """The batch's cost advantages: centred (as GAE gives them), or also scaled to unit std
    like the reward's, so that lambda and eta weigh gradients of one scale."""
    if not standardize:
        return batch.adv_c
    return batch.adv_c / (batch.adv_c.std() + 1e-8)


def lagrangian_policy_gradient(
    policy: GaussianPolicy,
    batch: Batch,
    lam: float,
    use_cost: bool = True,
    standardize_cost_adv: bool = False,
) -> torch.Tensor:
    """grad_theta E[log pi(a|s) (A_r - lambda A_c)] on `batch` (the outer Lagrangian's policy
    gradient, first-order: evaluated at the adapted parameters)."""
    adv_c = _cost_adv(batch, standardize_cost_adv)
    adv = batch.adv_r - lam * adv_c if use_cost else batch.adv_r
    objective = (policy.log_prob(batch.obs_norm, batch.act) * adv).mean()
    return flat_grad(objective, policy)


def meta_cost_gradient(
    policy: GaussianPolicy, batch: Batch, standardize_cost_adv: bool = False
) -> torch.Tensor:
    """grad_theta of the meta-policy's expected cost, E[log pi(a|s) A_c(s, a)], on the
    meta-policy's own rollouts, A_c from the meta cost critic (the eta term's direction)."""
    adv_c = _cost_adv(batch, standardize_cost_adv)
    return flat_grad((policy.log_prob(batch.obs_norm, batch.act) * adv_c).mean(), policy)


def inner_step_size(delta: torch.Tensor, g_inner: torch.Tensor) -> float:
    """The step length of a gradient step along g_inner that moves as far along it as the
    inner (TRPO) step delta did: alpha = delta.g / g.g (0 when g is 0). The TRPO step is
    s F^-1 g; taken as a gradient step of this size, it has the Jacobian I + alpha H, whose
    second term is what first-order MAML drops."""
    gg = float(g_inner @ g_inner)
    return float(delta @ g_inner) / gg if gg > 0 and np.isfinite(gg) else 0.0


def second_order_term(
    policy: GaussianPolicy, batch: Batch, adv: torch.Tensor, v: torch.Tensor
) -> torch.Tensor:
    """H v: the Hessian of the inner surrogate E[pi/pi_old A] on the pre-update `batch` at
    the policy's parameters, times v (double backward: the gradient of grad . v). With
    importance ratios at theta = theta_old, this is ProMP's low-variance curvature
    (its LVC Hessian) of the inner objective."""
    params = policy_params(policy)  # the order of flat_grad and flat_params
    ratio = torch.exp(policy.log_prob(batch.obs_norm, batch.act) - batch.logp)
    surrogate = (ratio * adv).mean()
    grads = torch.autograd.grad(surrogate, params, create_graph=True, allow_unused=True)
    flat = torch.cat(
        [
            (torch.zeros_like(p) if g is None else g).reshape(-1)
            for g, p in zip(grads, params, strict=True)
        ]
    )
    hv = torch.autograd.grad(flat @ v.detach(), params, allow_unused=True)
    return torch.cat(
        [
            (torch.zeros_like(p) if g is None else g).reshape(-1)
            for g, p in zip(hv, params, strict=True)
        ]
    ).detach()


def cost_critic_gradient(critics: CriticPair, batch: Batch) -> list[torch.Tensor]:
    """First-order gradient of the cost critic's regression loss at the adapted critic."""
    loss = (critics(batch.obs_norm)[CriticPair.COST] - batch.ret_c).square().mean()
    grads = torch.autograd.grad(loss, list(critics.parameters()))
    return [g[CriticPair.COST].clone() for g in grads]


def task_env(*jobs) -> VectorEnv:
    """The VectorEnv of one or more jobs (TaskJob or FinetuneJob; several share suite,
    goal_lidar, num_envs and nthread: `run_lockstep` checks): each job's num_envs slots on
    its task, in job order."""
    first, n = jobs[0], jobs[0].num_envs
    return VectorEnv(
        first.suite,
        n * len(jobs),
        tasks=[job.task for job in jobs for _ in range(n)],
        goal_lidar=first.goal_lidar,
        nthread=first.nthread,
    )


def run_alone(job, loop, env=None) -> float:
    """Drive a job's loop (_TaskLoop, finetune._FinetuneLoop: `agent`, `cfg`, `needs_batch`,
    `give`) to its end with a Collector of its own, on `env` (e.g. sims over ROS) or on an
    env built from the job and closed. Returns the seconds the env and collector took to set
    up."""
    cfg = loop.cfg
    t0 = time.perf_counter()
    own_env = env is None
    env = task_env(job) if own_env else env
    collector = Collector(
        env,
        seed=job.seed,
        cost_budget=cfg.cost_budget,
        safety_filter=make_safety_filter(cfg, job.suite, job.goal_lidar),
        intervention_cost=cfg.intervention_cost,
    )
    setup_s = time.perf_counter() - t0
    try:
        while loop.needs_batch:
            loop.give(
                collector.collect(
                    loop.agent.policy,
                    loop.agent.critics,
                    job.steps_per_env,
                    cfg.gamma,
                    cfg.lam,
                    cfg.lam_c,
                )
            )
    finally:
        if own_env:
            env.close()
    return setup_s


class _TaskLoop:
    """One task's inner loop, advanced one rollout at a time: `needs_batch` says whether it
    waits for a rollout of `agent.policy` (with `agent.critics` for its advantages), `give`
    hands it one, and `result` is its TaskResult once done. Whoever collects decides how:
    `run_alone` with a Collector of its own (`run_task`), `run_lockstep` for several tasks
    (`run_tasks`)."""

    def __init__(self, job: TaskJob):
        t0 = time.perf_counter()
        self.job = job
        self.timing: dict[str, float] = {}
        self.cfg = cfg = RLConfig.from_dict(job.rl_cfg)
        self.agent = agent_from_state(job.meta_state, cfg=cfg)
        self.agent.critics.reset(CriticPair.REWARD)  # a fresh reward critic for every task
        self.agent.lagrange.set_value(job.meta_lambda)
        self.optimizer = make_optimizer(job.inner_algo, cfg)
        if job.hessian and job.inner_algo not in ("trpo-lag", "trpo"):
            raise ValueError(f"the second-order term needs a TRPO inner step, not {job.inner_algo}")
        self.result: TaskResult | None = None
        self._steps = self._run()
        self.add("setup_s", time.perf_counter() - t0)
        next(self._steps)  # up to the first rollout

    @property
    def needs_batch(self) -> bool:
        return self.result is None

    def add(self, part: str, seconds: float) -> None:
        self.timing[part] = self.timing.get(part, 0.0) + seconds

    def give(self, batch: Batch) -> None:
        for part, seconds in batch.timing.items():
            self.add(part, seconds)
        try:
            self._steps.send(batch)
        except StopIteration as done:
            self.result = done.value

    def _run(self):
        job, agent, cfg, add = self.job, self.agent, self.cfg, self.add
        first = yield
        t0 = time.perf_counter()
        eta_grad = meta_cost_gradient(agent.policy, first, job.standardize_cost_adv)
        pre_score = (
            flat_grad(agent.policy.log_prob(first.obs_norm, first.act).mean(), agent.policy)
            if job.pre_score
            else None
        )
        norm_stats = agent.policy.obs_norm.batch_stats(first.raw_obs)
        meta_obs = first.obs_norm if job.meta_critic_data else None
        meta_ret_c = first.ret_c.clone() if job.meta_critic_data else None
        add("meta_gradients_s", time.perf_counter() - t0)
        if job.prefit_critics:
            t0 = time.perf_counter()
            prefit_critics(self.optimizer, agent, first, cfg)
            add("critic_prefit_s", time.perf_counter() - t0)
        inner = []
        batch = first
        theta_norm = copy.deepcopy(agent.policy.obs_norm.state_dict())
        theta_policy = copy.deepcopy(agent.policy) if job.hessian else None
        for k in range(job.inner_steps):
            if k > 0:
                batch = yield
            stats = self.optimizer.update(agent, batch)
            if job.meta_obs_norm:  # the adapted policy sees its inputs as theta does
                agent.policy.obs_norm.load_state_dict(theta_norm)
            add("policy_update_s", stats["policy_update_s"])
            add("critic_update_s", stats["critic_update_s"])
            inner.append(
                {
                    "return": batch.mean_episode_return,
                    "cost": batch.mean_episode_cost,
                    "cost_per_step": batch.cost_rate,
                    "return_per_step": batch.reward_rate,
                    "lambda": stats["lambda_"],
                }
            )
        post = yield
        t0 = time.perf_counter()
        policy_grad = lagrangian_policy_gradient(
            agent.policy, post, job.meta_lambda, job.use_cost, job.standardize_cost_adv
        )
        if job.hessian:
            # MAML's second-order term, through the first inner step (the others: first
            # order): (I + alpha H) g, H at theta on its own rollout, with the advantages and
            # multiplier the inner step used (after its multiplier update)
            t1 = time.perf_counter()
            lam = inner[0]["lambda"] if inner else job.meta_lambda
            adv = (
                first.adv_r
                if job.inner_algo == "trpo"
                else (first.adv_r - lam * first.adv_c) / (1.0 + lam)
            )
            g_in = flat_grad(
                (
                    torch.exp(theta_policy.log_prob(first.obs_norm, first.act) - first.logp) * adv
                ).mean(),
                theta_policy,
            )
            alpha = inner_step_size(flat_params(agent.policy) - flat_params(theta_policy), g_in)
            policy_grad = policy_grad + alpha * second_order_term(
                theta_policy, first, adv, policy_grad
            )
            add("second_order_s", time.perf_counter() - t1)
        critic_grad = cost_critic_gradient(agent.critics, post)
        add("meta_gradients_s", time.perf_counter() - t0)
        return TaskResult(
            task=job.task,
            policy_grad=policy_grad,
            eta_grad=eta_grad,
            critic_grad=critic_grad,
            adapted_flat=flat_params(agent.policy),
            norm_stats=norm_stats,
            meta_return=first.mean_episode_return,
            meta_cost=first.mean_episode_cost,
            adapted_return=post.mean_episode_return,
            adapted_cost=post.mean_episode_cost,
            inner=inner,
            adapted_cost_per_step=post.cost_rate,
            adapted_return_per_step=post.reward_rate,
            pre_score=pre_score,
            meta_obs=meta_obs,
            meta_ret_c=meta_ret_c,
            timing=self.timing,
        )


def run_task(job: TaskJob, env=None) -> TaskResult:
    """One task's inner loop. `env`: a VectorEnv-like env already on the task (e.g. sims
    over ROS, `ros.task_pool.RosTaskPool`); by default one is built from the job and closed."""
    torch.set_num_threads(1)
    loop = _TaskLoop(job)
    loop.add("setup_s", run_alone(job, loop, env))
    return loop.result


# What the jobs of one lockstep group must share: one env steps them all.
LOCKSTEP_SHARED = ("suite", "goal_lidar", "num_envs", "steps_per_env", "nthread")


def run_lockstep(jobs: list, loops: list, shared: tuple[str, ...] = LOCKSTEP_SHARED) -> None:
    """Drive the loops of several jobs (worker._TaskLoop, finetune._FinetuneLoop: each with
    `agent`, `cfg`, `needs_batch` and `give`) to their end in lockstep, on one VectorEnv of all
    their slots (rl/buffer.LockstepCollector): every loop gets the rollout a Collector on an
    env of its own would give it, bit for bit. The jobs must share the fields `shared` and
    their loops the cost budget and GAE settings (ValueError otherwise)."""
    first = jobs[0]
    for job in jobs[1:]:
        differs = [f for f in shared if getattr(job, f) != getattr(first, f)]
        if differs:
            raise ValueError(f"jobs run in lockstep must share {', '.join(differs)}")
    settings = {(lp.cfg.cost_budget, lp.cfg.gamma, lp.cfg.lam, lp.cfg.lam_c) for lp in loops}
    if len(settings) > 1:
        raise ValueError("jobs run in lockstep must share cost_budget, gamma, lam and lam_c")
    safety = {_safety_settings(lp.cfg) for lp in loops}
    if len(safety) > 1:
        raise ValueError("jobs run in lockstep must share their safety filter's settings")
    ((cost_budget, *gae),) = settings
    env = task_env(*jobs)
    try:
        cfg = loops[0].cfg
        collector = LockstepCollector(
            env,
            len(jobs),
            [job.seed for job in jobs],
            cost_budget,
            safety_filter=make_safety_filter(cfg, first.suite, first.goal_lidar),
            intervention_cost=cfg.intervention_cost,
        )
        while any(lp.needs_batch for lp in loops):
            if not all(lp.needs_batch for lp in loops):  # every job takes as many rollouts
                raise RuntimeError("jobs in lockstep fell out of step")
            batches = collector.collect(
                [lp.agent.policy for lp in loops],
                [lp.agent.critics for lp in loops],
                first.steps_per_env,
                *gae,
            )
            for lp, batch in zip(loops, batches, strict=True):
                lp.give(batch)
    finally:
        env.close()


def _safety_settings(cfg: RLConfig) -> tuple:
    return (
        cfg.safety_filter,
        cfg.safety_critic,
        cfg.safety_threshold,
        cfg.safety_candidates,
        cfg.safety_margin_m,
        cfg.intervention_cost,
        cfg.seed if cfg.safety_filter == "critic" else None,  # its candidates' seed
    )


def run_tasks(jobs: list[TaskJob]) -> list[TaskResult]:
    """Several tasks' inner loops in lockstep, on one VectorEnv of all their slots: each
    task's results equal `run_task(job)`'s bit for bit (tested), in less time (one env step
    for all the tasks' slots; docs/scaling.md)."""
    if len(jobs) <= 1:
        return [run_task(j) for j in jobs]
    torch.set_num_threads(1)
    loops = [_TaskLoop(job) for job in jobs]
    run_lockstep(jobs, loops, (*LOCKSTEP_SHARED, "inner_steps"))
    return [lp.result for lp in loops]


def run_serial(jobs: list[TaskJob]) -> list[TaskResult]:
    """The jobs one after the other, each with its own env (the per-task reference)."""
    return [run_task(j) for j in jobs]


# A lockstep group's env gain levels off by ~40 slots (docs/scaling.md); more tasks per group
# would only hold more rollouts in memory at once.
LOCKSTEP_MAX_TASKS = 8


def lockstep_groups(jobs: list, workers: int = 1) -> list[list]:
    """The jobs in contiguous groups of near-equal size, at least one per worker (where there
    are jobs enough) and at most LOCKSTEP_MAX_TASKS each; in job order."""
    if not jobs:
        return []
    count = min(len(jobs), max(workers, math.ceil(len(jobs) / LOCKSTEP_MAX_TASKS)))
    size, extra = divmod(len(jobs), count)
    groups, start = [], 0
    for g in range(count):
        end = start + size + (g < extra)
        groups.append(jobs[start:end])
        start = end
    return groups


def run_groups(jobs: list[TaskJob]) -> list[TaskResult]:
    """The jobs in this process, in lockstep groups (`run_tasks`)."""
    return [r for group in lockstep_groups(jobs) for r in run_tasks(group)]


class ProcessPool:
    """A persistent pool of worker processes (spawned: no inherited threads or locks)."""

    def __init__(self, workers: int, fn=run_task):
        self.workers, self.fn = workers, fn  # fn: a module-level function of one job
        self._pool = mp.get_context("spawn").Pool(workers, initializer=_init_worker)

    def map(self, jobs: list[TaskJob]) -> list[TaskResult]:
        return self._pool.map(self.fn, jobs, chunksize=1)

    def imap(self, jobs):
        """The results of `map`, yielded in job order as they come."""
        return self._pool.imap(self.fn, jobs)

    def map_lockstep(self, jobs: list[TaskJob]) -> list[TaskResult]:
        """A meta-batch's results (as `map` with `run_task`), each worker running a group
        of the tasks in lockstep (`run_tasks`)."""
        groups = lockstep_groups(jobs, self.workers)
        return [r for rs in self._pool.map(run_tasks, groups, chunksize=1) for r in rs]

    def close(self) -> None:
        self._pool.close()
        self._pool.join()

    def terminate(self) -> None:
        self._pool.terminate()
        self._pool.join()


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C and ends the pool
    torch.set_num_threads(1)
    np.seterr(all="ignore")
