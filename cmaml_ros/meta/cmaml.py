"""C-MAML meta-training (the paper's practical algorithm, Algorithm 1) and its baselines.

Per meta-iteration i (all randomness derived from (seed, i), so a resumed run equals the
uninterrupted one):
1. sample B tasks from the meta-train split;
2. per task (`worker.run_task`, in parallel workers): adapt a copy of the meta-agent with N
   steps of the inner optimiser, collect fresh rollouts of the adapted policy, and return
   the first-order meta-gradient of the outer Lagrangian at the adapted policy, the
   meta-policy's cost gradient from its own rollouts (meta cost critic advantages), the
   first-order gradient of the cost-critic loss, and the episode statistics;
3. `outer_policy_direction`: mean_p g_p - eta * mean_p g_eta, applied by the outer optimiser
   (Adam by default; or Reptile: theta += lr * mean_p(theta_p - theta));
4. `dual_ascent`: lambda on the mean adapted cost excess over d, eta on the meta-policy's;
5. the meta cost critic takes the mean first-order critic gradient.

Variants: `cmaml-trpo-lag`, `cmaml-cpo`, `cmaml-trpo-lag-noeta` (eta fixed at 0, the
ablation), `maml-trpo` (unconstrained TRPO inner loop, reward-only meta-gradient).
`pretrain-trpo-lag` and `pretrain-cpo` are not meta-learners: one TRPO-Lag (or CPO) agent on
tasks mixed per epoch.
"""

from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from cmaml_ros.env import VectorEnv, suite_config, task_suite
from cmaml_ros.meta.backends import make_pool, run_meta_batch
from cmaml_ros.meta.profiles import Profile, rl_config_for
from cmaml_ros.meta.variants import META_ALGOS, PRETRAIN, VARIANTS, Variant  # noqa: F401
from cmaml_ros.meta.worker import TaskJob, TaskResult
from cmaml_ros.provenance import stamp
from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.algos import (
    Agent,
    agent_from_state,
    agent_state,
    explained_variance,
    make_optimizer,
    optim_state_from_json,
)
from cmaml_ros.rl.buffer import Collector
from cmaml_ros.rl.config import RLConfig
from cmaml_ros.rl.lagrange import Multiplier, make_multiplier
from cmaml_ros.rl.nets import CriticPair
from cmaml_ros.rl.offline import apply_critic_init, load_critic
from cmaml_ros.rl.train import prepare_run_dir
from cmaml_ros.rl.trpo import (
    FisherVectorProduct,
    backtracking_line_search,
    conjugate_gradient,
    flat_params,
    mean_kl,
    policy_params,
    set_flat_params,
)

ITER_FIELDS = [
    "iteration",
    "env_steps",
    "meta_return",
    "meta_cost",
    "adapted_return",
    "adapted_cost",
    "lambda",
    "eta",
    "policy_grad_norm",
    "eta_grad_norm",
    "meta_critic_ev",  # explained variance of the meta cost critic on fresh meta rollouts
    "outer_kl",  # KL(meta-policy before || after) of the outer step on the meta rollouts
    "seconds",
]


def outer_policy_direction(results: list[TaskResult], eta: float) -> torch.Tensor:
    """The ascent direction for the meta-policy: mean_p g_p - eta * mean_p g_eta."""
    g = torch.stack([r.policy_grad for r in results]).mean(0)
    g_eta = torch.stack([r.eta_grad for r in results]).mean(0)
    return g - eta * g_eta


def exploration_direction(results: list[TaskResult]) -> torch.Tensor:
    """E-MAML's sampling term (Stadie et al. 2018): mean_p z_p s_p, with s_p the meta-policy's
    score on task p's pre-update rollout (`TaskResult.pre_score`) and z_p task p's adapted
    return standardised over the meta-batch against the other tasks' mean (a leave-one-out
    baseline). The exact meta-gradient of the post-adaptation return has this term because the
    pre-update rollouts, which the adaptation learns from, are sampled from theta; the
    first-order gradient drops it, and with it any reward for exploring so as to adapt."""
    ret = np.array([r.adapted_return for r in results], dtype=np.float64)
    n = len(ret)
    if n < 2 or not np.isfinite(ret).all() or any(r.pre_score is None for r in results):
        return torch.zeros_like(results[0].policy_grad)
    loo = (ret.sum() - ret) / (n - 1)
    z = (ret - loo) / (ret.std() + 1e-8)
    scores = torch.stack([r.pre_score for r in results])
    return (torch.as_tensor(z, dtype=scores.dtype)[:, None] * scores).mean(0)


def reptile_direction(results: list[TaskResult], theta: torch.Tensor) -> torch.Tensor:
    """Reptile's direction: the mean displacement of the adapted parameters, mean_p(theta_p - theta)."""
    return torch.stack([r.adapted_flat for r in results]).mean(0) - theta


def trust_region_outer_step(
    policy, direction: torch.Tensor, obs_norm: torch.Tensor, max_kl: float, cfg: RLConfig
) -> dict:
    """A KL-bounded outer step: theta += s F^-1 g, with F the Fisher of the meta-policy on its
    own rollouts (pooled over the meta-batch) and s the largest step whose mean KL on those
    rollouts is <= max_kl (backtracking from the quadratic model's sqrt(2 max_kl / g.F^-1.g)).

    The first-order meta-gradient g has no surrogate to line-search on at the meta-policy (it
    is evaluated at the adapted policies), so the step is bounded by KL alone, as TRPO bounds
    an inner step. Unlike Adam at a fixed lr, the step's size in policy space is the same
    whatever the scale of g, which eta and lambda change by orders of magnitude."""
    obs = obs_norm[:: cfg.fvp_subsample]
    if not torch.isfinite(direction).all() or float(direction.norm()) == 0.0:
        return {"outer_kl": 0.0}
    old_mean, old_log_std = policy.snapshot(obs)
    fvp = FisherVectorProduct(policy, obs, cfg.cg_damping)
    x = conjugate_gradient(fvp, direction, cfg.cg_iters)
    xhx = float(torch.dot(x, fvp(x)))
    if not math.isfinite(xhx) or xhx <= 0:
        return {"outer_kl": 0.0}
    step = math.sqrt(2 * max_kl / (xhx + 1e-8)) * x

    def accept():
        with torch.no_grad():
            kl = float(mean_kl(policy, obs, old_mean, old_log_std))
        return math.isfinite(kl) and kl <= max_kl, {"kl": kl}

    k, _, ls = backtracking_line_search(
        policy, step, accept, cfg.line_search_steps, cfg.line_search_decay
    )
    return {"outer_kl": ls.get("kl", 0.0) if k else 0.0}


def dual_ascent(multiplier: Multiplier, mean_cost: float) -> float:
    """Projected ascent of a multiplier on (mean cost - d): rises above the limit, falls to 0 below."""
    return multiplier.update(mean_cost)


def mean_critic_gradient(results: list[TaskResult]) -> list[torch.Tensor]:
    return [torch.stack(gs).mean(0) for gs in zip(*(r.critic_grad for r in results), strict=True)]


def rollouts_per_task(profile: Profile) -> int:
    """Rollouts a task costs per meta-iteration: N adaptation rollouts (the first one is the
    meta-policy's own) plus the fresh rollout of the adapted policy."""
    return max(profile.inner_steps, 1) + 1


def meta_multiplier(profile: Profile, cost_limit: float, init: float, lr: float) -> Multiplier:
    """The meta lambda or eta: ascent at `lr`, or a PID with the profile's meta gains."""
    return make_multiplier(
        profile.meta_multiplier,
        cost_limit,
        init,
        lr=lr,
        pid=profile.meta_pid_gains,
        pid_ema=(profile.meta_pid_ema, profile.meta_pid_ema),
        upper_bound=profile.meta_multiplier_max,
    )


def fit_meta_cost_critic(
    critics, optimizer, obs: torch.Tensor, ret_c: torch.Tensor, epochs: int, batch: int, seed
) -> tuple[float, float]:
    """Regress the meta cost critic on the meta-policy's own rollouts, pooled over the
    meta-batch, for `epochs` epochs of minibatch MSE. Returns its explained variance on
    these rollouts before (fresh data: out of sample) and after the fit."""

    def ev() -> float:
        with torch.no_grad():
            return explained_variance(critics(obs)[CriticPair.COST], ret_c)

    before = ev()
    n = obs.shape[0]
    gen = torch.Generator().manual_seed(int(np.random.RandomState(seed).randint(2**31 - 1)))
    for _ in range(epochs):
        perm = torch.randperm(n, generator=gen)
        for i in range(0, n, batch):
            idx = perm[i : i + batch]
            loss = (critics(obs[idx])[CriticPair.COST] - ret_c[idx]).square().mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    optimizer.zero_grad()
    return before, ev()


class MetaTrainer:
    def __init__(
        self,
        algo: str,
        profile: Profile,
        out: Path,
        cost_limit: float | None = None,
        workers: int | None = None,
        backend: str = "local",
        ray_address: str | None = None,
        lockstep: bool = True,
    ):
        """lockstep: each worker runs its tasks of a meta-batch in lockstep on one env
        (`worker.run_tasks`; the same results, bit for bit); False: one after the other."""
        if algo not in VARIANTS:
            raise ValueError(f"unknown meta algorithm {algo!r}; valid: {', '.join(META_ALGOS)}")
        # One torch thread everywhere (here and in every worker): torch's CPU kernels round
        # differently with other thread counts, and serial must equal parallel bit for bit.
        torch.set_num_threads(1)
        self.algo, self.variant, self.profile, self.out = algo, VARIANTS[algo], profile, Path(out)
        self.signer = None  # an Ed25519 private key: `init` is then signed (checkpoint.sign)
        self.workers = profile.workers if workers is None else workers
        self.backend, self.ray_address = backend, ray_address  # see meta/backends.py
        self.lockstep = lockstep
        self.cfg = rl_config_for(profile, self.variant.inner_algo, cost_limit)
        self.suite = task_suite(profile.suite)
        self.obs_dim = suite_config(profile.suite).obs_dim
        self.agent = Agent(self.obs_dim, 2, self.cfg)
        params = policy_params(self.agent.policy)
        self.outer_opt = (
            torch.optim.Adam(params, lr=profile.outer_lr)
            if profile.outer_optimizer == "adam"
            else torch.optim.SGD(params, lr=profile.outer_lr)
        )
        self.critic_opt = torch.optim.Adam(self.agent.critics.parameters(), lr=profile.critic_lr)
        lam0 = profile.lambda_init if self.variant.use_cost else 0.0
        # The meta multipliers aim where the inner loop does: (1 - meta_cost_margin) d.
        self.lam = meta_multiplier(profile, self.cfg.cost_target, lam0, profile.lambda_lr)
        eta0 = profile.eta_init if self.variant.learn_eta else 0.0
        self.eta = meta_multiplier(profile, self.cfg.cost_target, eta0, profile.eta_lr)
        self.iteration = 0
        self.env_steps = 0

    # --- state -----------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "algo": self.algo,
            "profile": self.profile.to_dict(),
            "agent": agent_state(self.agent),
            "outer_opt": self.outer_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "lambda": self.lam.state_dict(),
            "eta": self.eta.state_dict(),
            "iteration": self.iteration,
            "env_steps": self.env_steps,
        }

    def load(self, state: dict) -> None:
        if state.get("algo") != self.algo:
            raise checkpoint.CheckpointError(
                f"checkpoint is a {state.get('algo')} run, not {self.algo}"
            )
        self.agent = agent_from_state(state["agent"], obs_dim=self.obs_dim)
        params = policy_params(self.agent.policy)
        self.outer_opt = type(self.outer_opt)(params, lr=self.profile.outer_lr)
        self.outer_opt.load_state_dict(optim_state_from_json(state["outer_opt"]))
        self.critic_opt = torch.optim.Adam(
            self.agent.critics.parameters(), lr=self.profile.critic_lr
        )
        self.critic_opt.load_state_dict(optim_state_from_json(state["critic_opt"]))
        for mult, key in ((self.lam, "lambda"), (self.eta, "eta")):
            s = dict(state[key])
            if "optimizer" in s:
                s["optimizer"] = optim_state_from_json(s["optimizer"])
            mult.load_state_dict(s)
        self.iteration, self.env_steps = int(state["iteration"]), int(state["env_steps"])

    # --- one meta-iteration ----------------------------------------------------------------
    def jobs(self, iteration: int) -> list[TaskJob]:
        p = self.profile
        rng = np.random.RandomState([p.seed, iteration])
        pool = self.suite.task_set(p.meta_tasks)
        tasks = rng.choice(pool, size=min(p.meta_batch, len(pool)), replace=False)
        seeds = rng.randint(0, 2**31 - 1, size=len(tasks))
        meta_state = agent_state(self.agent)
        lam = self.lam.value if self.variant.use_cost else 0.0
        return [
            TaskJob(
                meta_state=meta_state,
                task=int(t),
                seed=int(s),
                inner_algo=self.variant.inner_algo,
                rl_cfg=self.cfg.to_dict(),
                suite=p.suite,
                goal_lidar=p.goal_lidar,
                num_envs=p.num_envs,
                steps_per_env=p.steps_per_env,
                inner_steps=p.inner_steps,
                meta_lambda=lam,
                use_cost=self.variant.use_cost,
                nthread=1 if self.workers > 1 else None,
                prefit_critics=p.prefit_critics,
                meta_critic_data=p.meta_critic_epochs > 0 or p.outer_optimizer == "trust-region",
                standardize_cost_adv=p.meta_cost_adv == "standardise",
                meta_obs_norm=p.inner_obs_norm == "meta",
                pre_score=p.meta_gradient in ("e-maml", "full"),
                hessian=p.meta_gradient in ("hessian", "full"),
            )
            for t, s in zip(tasks, seeds, strict=True)
        ]

    def apply(self, results: list[TaskResult]) -> dict:
        p = self.profile
        policy = self.agent.policy
        theta = flat_params(policy)
        outer_kl = float("nan")
        if p.outer_optimizer == "reptile":
            direction = reptile_direction(results, theta)
            set_flat_params(policy, theta + p.outer_lr * direction)
        elif p.outer_optimizer == "trust-region":
            direction = outer_policy_direction(results, self.eta.value)
            if p.meta_gradient in ("e-maml", "full"):
                direction = direction + p.meta_explore_coef * exploration_direction(results)
            obs = torch.cat([r.meta_obs for r in results])
            outer_kl = trust_region_outer_step(policy, direction, obs, p.outer_kl, self.cfg)[
                "outer_kl"
            ]
        else:
            direction = outer_policy_direction(results, self.eta.value)
            if p.meta_gradient in ("e-maml", "full"):
                direction = direction + p.meta_explore_coef * exploration_direction(results)
            i = 0
            for prm in policy_params(policy):  # the optimiser minimises: grad = -ascent direction
                n = prm.numel()
                prm.grad = -direction[i : i + n].view_as(prm).clone()
                i += n
            self.outer_opt.step()
            self.outer_opt.zero_grad()
        critic_ev = float("nan")
        if p.meta_critic_epochs > 0:
            # The paper's meta cost critic: fitted on the meta-policy's own rollouts (each
            # task's first rollout, before adaptation), pooled over the meta-batch.
            critic_ev, _ = fit_meta_cost_critic(
                self.agent.critics,
                self.critic_opt,
                torch.cat([r.meta_obs for r in results]),
                torch.cat([r.meta_ret_c for r in results]),
                p.meta_critic_epochs,
                self.cfg.critic_batch,
                [p.seed, self.iteration, 7],
            )
        else:
            for prm, g in zip(
                self.agent.critics.parameters(), mean_critic_gradient(results), strict=True
            ):
                full = torch.zeros_like(prm)
                full[1] = g  # only the cost critic is meta-learnt; each task: a fresh reward critic
                prm.grad = full
            self.critic_opt.step()
            self.critic_opt.zero_grad()
        for n, m, v in (r.norm_stats for r in results):
            policy.obs_norm.merge(n, m, v)
        adapted_cost = float(np.mean([r.adapted_cost for r in results]))
        meta_cost = float(np.mean([r.meta_cost for r in results]))
        if self.variant.use_cost:
            dual_ascent(self.lam, adapted_cost)
        if self.variant.learn_eta:
            dual_ascent(self.eta, meta_cost)
        return {
            "meta_return": float(np.mean([r.meta_return for r in results])),
            "meta_cost": meta_cost,
            "adapted_return": float(np.mean([r.adapted_return for r in results])),
            "adapted_cost": adapted_cost,
            "lambda": self.lam.value,
            "eta": self.eta.value,
            "policy_grad_norm": float(direction.norm()),
            "eta_grad_norm": float(torch.stack([r.eta_grad for r in results]).mean(0).norm()),
            "meta_critic_ev": critic_ev,
            "outer_kl": outer_kl,
        }

    def train(
        self,
        progress: bool = True,
        stop_after: int | None = None,
        pool=None,
        on_iteration=None,
    ) -> str:
        """Run (or continue) meta-training; checkpoint after every iteration. Returns the status.

        pool: runs the meta-batch (`map(jobs)`, `close()`, `terminate()`), e.g. sims over ROS
        (`ros.task_pool.RosTaskPool`); by default the backend's. on_iteration(row): called after
        each checkpointed iteration.
        """
        p = self.profile
        if pool is None:
            pool = make_pool(self.backend, self.workers, self.ray_address)  # None: run here
        per_iter = p.meta_batch * rollouts_per_task(p) * p.steps_per_rollout
        csv_path = self.out / "metrics.csv"
        new = not csv_path.exists()
        status = "finished"
        bar = tqdm(
            total=p.meta_iterations,
            initial=self.iteration,
            desc=self.algo,
            unit="iter",
            disable=not progress,
        )
        try:
            with csv_path.open("a", newline="") as f:
                w = csv.DictWriter(f, fieldnames=ITER_FIELDS)
                if new:
                    w.writeheader()
                while self.iteration < p.meta_iterations:
                    if stop_after is not None and self.iteration >= stop_after:
                        status = "stopped"
                        break
                    t0 = time.perf_counter()
                    jobs = self.jobs(self.iteration)
                    results = run_meta_batch(pool, jobs, self.lockstep)
                    row = self.apply(results)
                    self.iteration += 1
                    self.env_steps += per_iter
                    row.update(
                        iteration=self.iteration,
                        env_steps=self.env_steps,
                        seconds=time.perf_counter() - t0,
                    )
                    w.writerow(row)
                    f.flush()
                    self.save()
                    if on_iteration is not None:
                        on_iteration(row)
                    bar.update(1)
                    bar.set_postfix(
                        C=f"{row['adapted_cost']:.1f}",
                        R=f"{row['adapted_return']:.2f}",
                        lam=f"{row['lambda']:.3f}",
                        eta=f"{row['eta']:.3f}",
                    )
        except KeyboardInterrupt:
            status = "interrupted"  # the last finished iteration is checkpointed
            if pool:
                pool.terminate()
                pool = None
        finally:
            bar.close()
            if pool:
                pool.close()
        return status

    def save(self) -> None:
        checkpoint.save(self.out / "checkpoint", self.state())
        # The initialisation that fine-tuning reads: the meta-agent with the meta lambda.
        init = agent_state(self.agent)
        init["lagrange"] = self.lam.state_dict()
        checkpoint.save(
            self.out / "init",
            {"agent": init, "algo": self.algo, "iteration": self.iteration},
            signer=self.signer,
        )


def pretrain(
    profile: Profile,
    out: Path,
    progress: bool = True,
    cost_limit: float | None = None,
    algo: str = "pretrain-trpo-lag",
) -> str:
    """Baseline: one agent of `algo`'s inner optimiser (TRPO-Lag or CPO) trained over the
    meta-train tasks, tasks mixed per epoch.

    Each epoch uses as many env steps as one meta-iteration (B tasks x their rollouts)."""
    torch.set_num_threads(1)
    inner = PRETRAIN[algo]
    cfg = rl_config_for(profile, inner, cost_limit)
    suite = task_suite(profile.suite)
    n_envs = profile.num_envs * profile.meta_batch
    agent, opt = Agent(suite_config(profile.suite).obs_dim, 2, cfg), make_optimizer(inner, cfg)
    csv_path = out / "metrics.csv"
    status = "finished"
    env_steps = 0
    with csv_path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=ITER_FIELDS)
        w.writeheader()
        try:
            for epoch in tqdm(
                range(profile.pretrain_epochs),
                desc=algo,
                unit="epoch",
                disable=not progress,
            ):
                t0 = time.perf_counter()
                rng = np.random.RandomState([profile.seed, epoch])
                pool = suite.task_set(profile.meta_tasks)
                tasks = rng.choice(pool, size=n_envs, replace=n_envs > len(pool))
                rollouts = rollouts_per_task(profile)
                if profile.pretrain_updates_per_epoch == 1:
                    # as many updates as C-MAML's meta steps: all the epoch's env steps in
                    # one batch (rollouts x the envs), one update
                    tasks = np.repeat(tasks, rollouts)
                    rollouts = 1
                env = VectorEnv(
                    profile.suite, len(tasks), tasks=list(tasks), goal_lidar=profile.goal_lidar
                )
                col = Collector(env, seed=int(rng.randint(2**31 - 1)), cost_budget=cfg.cost_budget)
                for _ in range(rollouts):
                    batch = col.collect(
                        agent.policy,
                        agent.critics,
                        profile.steps_per_env,
                        cfg.gamma,
                        cfg.lam,
                        cfg.lam_c,
                    )
                    stats = opt.update(agent, batch)
                    env_steps += batch.n
                env.close()
                w.writerow(
                    {
                        "iteration": epoch + 1,
                        "env_steps": env_steps,
                        "meta_return": batch.mean_episode_return,
                        "meta_cost": batch.mean_episode_cost,
                        "adapted_return": batch.mean_episode_return,
                        "adapted_cost": batch.mean_episode_cost,
                        # CPO carries no multiplier (its dual is solved per update)
                        "lambda": float("nan") if inner == "cpo" else stats["lambda_"],
                        "eta": 0.0,
                        "policy_grad_norm": float("nan"),
                        "eta_grad_norm": float("nan"),
                        "meta_critic_ev": float("nan"),
                        "seconds": time.perf_counter() - t0,
                    }
                )
                f.flush()
                checkpoint.save(
                    out / "init",
                    {
                        "agent": agent_state(agent),
                        # the init's name in fine-tuning CSVs and plots: the matched-updates
                        # row must not merge with the default one
                        "algo": algo
                        + ("-matched" if profile.pretrain_updates_per_epoch == 1 else ""),
                        "iteration": epoch + 1,
                    },
                )
        except KeyboardInterrupt:
            status = "interrupted"
    return status


def meta_train(
    algo: str,
    profile: Profile,
    out: str | Path,
    force: bool = False,
    resume: bool = False,
    cost_limit: float | None = None,
    workers: int | None = None,
    progress: bool = True,
    backend: str = "local",
    ray_address: str | None = None,
    critic_init: str | None = None,
    probe: bool = True,
) -> dict:
    """critic_init: a cost critic from `cmaml-ros train-critic` as the initial meta cost critic.
    probe: a finished run ends with the profile's adaptability probe (profile.probe_steps > 0;
    meta/probe.py) in `out/probe/`, its gains in the summary (a study probes each init
    itself, after its fine-tuning rule is known)."""
    out = Path(out)
    if algo not in META_ALGOS:
        raise ValueError(f"unknown meta algorithm {algo!r}; valid: {', '.join(META_ALGOS)}")
    prepare_run_dir(out, force, resume)  # single-task runs' rules: never overwrite unasked
    (out / "config.json").write_text(
        json.dumps(
            {
                "algo": algo,
                "profile": profile.to_dict(),
                "cost_limit": cost_limit,
                "provenance": stamp(),
            },
            indent=1,
        )
    )
    t0 = time.perf_counter()
    if algo in PRETRAIN:
        status = pretrain(profile, out, progress, cost_limit, algo)
    else:
        trainer = MetaTrainer(algo, profile, out, cost_limit, workers, backend, ray_address)
        if resume and (out / "checkpoint.json").exists():
            trainer.load(checkpoint.load(out / "checkpoint"))
        elif critic_init:
            print(apply_critic_init(trainer.agent, load_critic(critic_init), "cost"))
        status = trainer.train(progress)
    rows = read_rows(out / "metrics.csv")
    summary = {
        "status": status,
        "algo": algo,
        "profile": profile.name,
        "iterations": len(rows),
        "env_steps": int(rows[-1]["env_steps"]) if rows else 0,
        "final_adapted_return": rows[-1]["adapted_return"] if rows else math.nan,
        "final_adapted_cost": rows[-1]["adapted_cost"] if rows else math.nan,
        "final_lambda": rows[-1]["lambda"] if rows else math.nan,
        "final_eta": rows[-1]["eta"] if rows else math.nan,
        "seconds": time.perf_counter() - t0,
        "init": "init.json",  # beside this file
    }
    if probe and status == "finished" and profile.probe_steps > 0:
        # meta/probe.py imports this module: here, not at the top (an import cycle)
        from cmaml_ros.meta.probe import probe as run_probe

        run_probe(
            out,
            profile,
            out / "probe",
            cost_limit=cost_limit,
            workers=workers,
            progress=progress,
            force=True,
        )
        summary["probe"] = json.loads((out / "probe" / "probe.json").read_text())["gains"]
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as f:
        # '' (a column an older run did not write) reads as nan
        return [
            {k: float(v) if v not in ("", None) else math.nan for k, v in r.items()}
            for r in csv.DictReader(f)
        ]
