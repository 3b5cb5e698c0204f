"""Benchmarks, reported as ratios against a baseline timed in the same process.

`bench_env`: env steps per second of the single env and the VectorEnv (B = 1, 16, 64) on
env1 and env2, against a bare MuJoCo loop on the same compiled model (`substeps` x
`mj_step` on one MjData, one thread) timed in the same run; `overhead_ratio` is
physics rate / env rate (1.0 = the env costs no more than its bare physics; below 1.0 the
VectorEnv's thread pool beats the single-threaded bare loop). Reset cost is the mean time of
a reset that changes the task.
"""

from __future__ import annotations

import os
import platform
import resource
import time

import mujoco
import numpy as np

from cmaml_ros.env.config import suite_config
from cmaml_ros.env.model import compiled_model
from cmaml_ros.env.point_goal import PointGoalEnv, VectorEnv
from cmaml_ros.env.tasks import task_suite
from cmaml_ros.rl.config import RLConfig, build_config


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bare_physics_steps_per_s(suite: str, seconds: float) -> float:
    """Env-step rate of a bare loop: substeps x mj_step on one MjData of the same model."""
    cfg = suite_config(suite)
    model, _index = compiled_model(cfg)
    data = mujoco.MjData(model)
    layout_env = PointGoalEnv(cfg)
    layout_env.reset(options={"task": task_suite(cfg).seeds[0]})
    mujoco.mj_setState(
        model, data, layout_env.world.full_state(0), mujoco.mjtState.mjSTATE_FULLPHYSICS
    )
    data.ctrl[:] = [0.6, 0.2]
    n_sub = cfg.substeps
    steps = 0
    t0 = time.perf_counter()
    while True:
        for _ in range(200):
            for _ in range(n_sub):
                mujoco.mj_step(model, data)
        steps += 200
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return steps / dt


def _time_steps(step, actions: np.ndarray, batch: int, seconds: float) -> float:
    n = 0
    t0 = time.perf_counter()
    while True:
        for a in actions:
            step(a)
        n += len(actions) * batch
        dt = time.perf_counter() - t0
        if dt >= seconds:
            return n / dt


def bench_env(quick: bool = False, seconds: float | None = None) -> dict:
    seconds = seconds or (0.5 if quick else 2.0)
    rng = np.random.default_rng(0)
    results = []
    for suite in ("env1", "env2"):
        ts = task_suite(suite)
        physics = bare_physics_steps_per_s(suite, seconds)
        # Single env through the Gymnasium API.
        env = PointGoalEnv(suite)
        env.reset(seed=0, options={"task": ts.seeds[0]})
        acts = rng.uniform(-1, 1, size=(250, 2))

        def single_step(a, env=env):
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()

        rate = _time_steps(single_step, acts, 1, seconds)
        reset_ms = _reset_ms(env, ts.seeds)
        results.append(_row(suite, "single", 1, 1, rate, physics, reset_ms))
        env.close()
        # (64, 1): the same batch on one thread, for the per-core overhead against the bare loop.
        for batch, nthread in ((1, None), (16, None), (64, None), (64, 1)):
            tasks = [ts.seeds[i % ts.count] for i in range(batch)]
            venv = VectorEnv(suite, batch, tasks=tasks, nthread=nthread)
            venv.reset(seed=0)
            acts = rng.uniform(-1, 1, size=(max(20, 2000 // batch), batch, 2))
            rate = _time_steps(venv.step, acts, batch, seconds)
            results.append(
                _row(suite, "vector", batch, venv.world.nthread, rate, physics, reset_ms)
            )
            venv.close()
    return {
        "benchmark": "env",
        "machine": f"{platform.machine()}, {len(os.sched_getaffinity(0))} cpus",
        "mujoco": mujoco.__version__,
        "results": results,
        "rss_mb": round(_rss_mb(), 1),
    }


def _reset_ms(env: PointGoalEnv, seeds) -> float:
    for s in seeds:  # warm the layout cache (first use of a seed samples its layout once)
        env.reset(options={"task": s})
    t0 = time.perf_counter()
    n = 0
    for _ in range(5):
        for s in seeds:
            env.reset(options={"task": s})
            n += 1
    return (time.perf_counter() - t0) / n * 1e3


def _row(suite, kind, batch, nthread, rate, physics, reset_ms) -> dict:
    return {
        "suite": suite,
        "kind": kind,
        "batch": batch,
        "nthread": nthread,
        "env_steps_per_s": round(rate, 1),
        "physics_steps_per_s": round(physics, 1),
        "overhead_ratio": round(physics / rate, 3),
        "reset_ms": round(reset_ms, 4),
    }


def format_env_table(result: dict) -> str:
    lines = [
        f"{'suite':6} {'kind':7} {'B':>3} {'thr':>3} {'env steps/s':>12} {'physics/s':>10} "
        f"{'overhead':>8} {'reset ms':>9}"
    ]
    for r in result["results"]:
        lines.append(
            f"{r['suite']:6} {r['kind']:7} {r['batch']:>3} {r['nthread']:>3} "
            f"{r['env_steps_per_s']:>12,.0f} {r['physics_steps_per_s']:>10,.0f} "
            f"{r['overhead_ratio']:>8.2f} {r['reset_ms']:>9.3f}"
        )
    lines.append(
        f"peak RSS {result['rss_mb']:.0f} MB ({result['machine']}, mujoco {result['mujoco']})"
    )
    return "\n".join(lines)


def bench_train(
    algos=("trpo-lag", "cpo"),
    suite: str = "env1",
    steps_per_epoch: int = 20_000,
    epochs: int = 2,
    suites: tuple[str, ...] | None = None,
    critic: tuple[tuple[int, float, int], ...] = (),
) -> dict:
    """Env steps per second of training, updates included, with the time breakdown per epoch,
    against the env-only rate of the same VectorEnv measured in the same run (random actions,
    the same number of steps): `train_over_env` is the fraction of the world's own speed
    that training keeps, `critic_fraction` the critic fit's share of an epoch. critic:
    (critic_batch, critic_lr, critic_iters) settings to time besides the default, each a row
    of its own in the same run (the default's row first, as the baseline)."""
    # torch loads only when this runs (the module imports without it)
    import torch

    from cmaml_ros.rl.algos import Agent, make_optimizer

    # torch loads only when this runs (the module imports without it)
    from cmaml_ros.rl.buffer import Collector

    torch.set_num_threads(1)
    results = []
    for suite_name in suites or (suite,):
        ts = task_suite(suite_name)
        default = RLConfig()
        settings = [(default.critic_batch, default.critic_lr, default.critic_iters), *critic]
        for algo, (batch_size, lr, iters) in ((a, c) for a in algos for c in settings):
            case = {"algo": algo, "steps_per_epoch": steps_per_epoch}
            case.update(critic_batch=batch_size, critic_lr=lr, critic_iters=iters)
            cfg = build_config(("bench case", case))
            env = VectorEnv(suite_name, cfg.num_envs, tasks=[ts.train[0]] * cfg.num_envs)
            obs_dim = env.single_observation_space.shape[0]
            agent, opt, col = Agent(obs_dim, 2, cfg), make_optimizer(algo, cfg), Collector(env)
            parts: dict[str, float] = {}
            wall = update_s = env_only = 0.0
            steps_per_env = steps_per_epoch // cfg.num_envs
            rng = np.random.default_rng(0)
            for _ in range(epochs):
                t0 = time.perf_counter()
                batch = col.collect(agent.policy, agent.critics, steps_per_env)
                t1 = time.perf_counter()
                stats = opt.update(agent, batch)
                t2 = time.perf_counter()
                wall += t2 - t0
                update_s += t2 - t1
                for k, v in {
                    **batch.timing,
                    **{k: stats[k] for k in ("policy_update_s", "critic_update_s")},
                }.items():
                    parts[k] = parts.get(k, 0.0) + v
                # The world alone: the same env, the same number of steps, random actions.
                acts = rng.uniform(-1, 1, size=(steps_per_env, cfg.num_envs, 2))
                t3 = time.perf_counter()
                for a in acts:
                    env.step(a)
                env_only += time.perf_counter() - t3
            env.close()
            train_rate = epochs * steps_per_epoch / wall
            env_rate = epochs * steps_per_epoch / env_only
            results.append(
                {
                    "algo": algo,
                    "suite": suite_name,
                    "steps_per_epoch": steps_per_epoch,
                    "num_envs": cfg.num_envs,
                    "critic_batch": batch_size,
                    "critic_lr": lr,
                    "critic_iters": iters,
                    "env_steps_per_s": round(train_rate, 1),
                    "env_only_steps_per_s": round(env_rate, 1),
                    "train_over_env": round(train_rate / env_rate, 3),
                    "critic_fraction": round(parts["critic_update_s"] / wall, 3),
                    "update_s_per_epoch": round(update_s / epochs, 3),
                    "breakdown_s_per_epoch": {k: round(v / epochs, 3) for k, v in parts.items()},
                }
            )
    return {"benchmark": "train", "epochs": epochs, "results": results}


def format_train_table(result: dict) -> str:
    lines = [
        f"{'suite':6} {'algo':9} {'critic mb:lr:epochs':>19} {'env steps/s':>12} {'of env-only':>12} "
        f"{'critic':>7}  breakdown (s per epoch)"
    ]
    for r in result["results"]:
        parts = ", ".join(
            f"{k.removesuffix('_s')} {v:.2f}" for k, v in r["breakdown_s_per_epoch"].items()
        )
        critic = f"{r['critic_batch']}:{r['critic_lr']:g}:{r['critic_iters']}"
        lines.append(
            f"{r['suite']:6} {r['algo']:9} {critic:>19} {r['env_steps_per_s']:>12,.0f} "
            f"{r['train_over_env']:>12.2f} {100 * r['critic_fraction']:>6.0f}%  {parts}"
        )
    return "\n".join(lines)
