"""`cmaml-ros bench scale`: meta-iteration time on 1 and 2 workers, local processes and Ray.

One meta-iteration of a profile (default: repro, B = 4 tasks x 10 envs x 1000 steps) is timed
the way `MetaTrainer.train` runs it (jobs, the meta-batch on the pool, the outer update), for:
local with 1 worker (in this process), local with n workers (`ProcessPool`), and Ray with 1 and n
tasks in flight (`RayPool`), each worker's tasks in lockstep on one env (`worker.run_tasks`, as
MetaTrainer runs them); and local with 1 and n workers one task after the other (the per-task
path, `lockstep=False`: the baseline of `lockstep_speedup`). Every configuration starts from the same meta-agent and runs the
same iterations (same tasks, same seeds), interleaved one iteration at a time so that a change in
the machine's load hits all of them alike; pools are started and warmed up (`--warmup`
iterations, untimed) first. Every task uses one torch and one physics thread, so the 1-worker
time is one core's and the speed-up is the pool's alone. The final meta-agents are compared bit
for bit (`identical_results`).

Also: the object-store cost of the part of the jobs the meta-batch shares (the meta-agent's
state and configuration: what `RayPool` puts once per iteration): its pickled size, ray.put +
ray.get in the driver, and a Ray task round trip that receives it against an empty one.
"""

from __future__ import annotations

import os
import pickle
import statistics
import tempfile
import time
from pathlib import Path

import torch

from cmaml_ros.meta.backends import import_ray, init_ray, make_pool, run_meta_batch, split_jobs
from cmaml_ros.meta.cmaml import MetaTrainer
from cmaml_ros.meta.profiles import Profile, load_profile
from cmaml_ros.rl.trpo import policy_params

TARGETS = {"efficiency": 0.8, "ray_vs_local": 1.10}


def _touch(shared) -> int:
    return len(shared["fields"])


def _empty() -> int:
    return 0


def _state(trainer: MetaTrainer) -> torch.Tensor:
    a = trainer.agent
    return torch.cat(
        [p.detach().reshape(-1) for p in [*policy_params(a.policy), *a.critics.parameters()]]
    )


def _median_ms(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def transfer_cost(jobs: list, repeat: int = 20) -> dict:
    """Object-store figures of the shared part of a meta-batch's jobs (Ray must be up)."""
    # Ray loads only for the Ray backend
    import ray

    shared, per_task = split_jobs(jobs)
    touch, empty = ray.remote(num_cpus=1)(_touch), ray.remote(num_cpus=1)(_empty)
    ray.get([touch.remote(shared), empty.remote()])  # warm

    def put_get():
        ray.get(ray.put(shared))

    def task_with():
        ray.get(touch.remote(ray.put(shared)))

    return {
        "payload_bytes": len(pickle.dumps(shared, protocol=5)),
        "per_task_bytes": max(len(pickle.dumps(p, protocol=5)) for p in per_task),
        "payload_put_get_ms": _median_ms(put_get, repeat),
        "task_roundtrip_with_payload_ms": _median_ms(task_with, repeat),
        "task_roundtrip_empty_ms": _median_ms(lambda: ray.get(empty.remote()), repeat),
    }


def add_breakdown(parts: dict, results, outer_s: float, iteration_s: float) -> None:
    """Add one meta-iteration's seconds by part to `parts`: each task's work (summed over
    the meta-batch: rollouts' env, policy and GAE, inner policy and critic updates, the
    meta-gradients), the outer update (`apply`), and the rest (building and passing jobs)."""
    tasks_s = 0.0
    for r in results:
        for k, v in r.timing.items():
            parts[k] = parts.get(k, 0.0) + v
            tasks_s += v
    parts["outer_update_s"] = parts.get("outer_update_s", 0.0) + outer_s
    rest = iteration_s - tasks_s - outer_s
    parts["other_s"] = parts.get("other_s", 0.0) + rest


def bench_scale(
    profile: str | Profile = "repro",
    iterations: int = 2,
    warmup: int = 1,
    workers: int = 2,
    ray_address: str | None = None,
    algo: str = "cmaml-trpo-lag",
    progress: bool = False,
) -> dict:
    if iterations < 1 or warmup < 0 or workers < 2:
        raise ValueError(
            f"need --iterations >= 1, --warmup >= 0 and workers >= 2, got {iterations}, {warmup}, {workers}"
        )
    prof = profile if isinstance(profile, Profile) else load_profile(profile)
    owns_ray = init_ray(ray_address, num_cpus=max(workers, os.cpu_count() or 1))
    # (backend, workers, lockstep); the per-task rows are the lockstep rows' baseline
    configs = [
        ("local", 1, False),
        ("local", 1, True),
        ("local", workers, False),
        ("local", workers, True),
        ("ray", 1, True),
        ("ray", workers, True),
    ]
    load_before = os.getloadavg()
    t_start = time.perf_counter()
    trainers, pools, times = {}, {}, {c: [] for c in configs}
    parts: dict[bool, dict[str, float]] = {False: {}, True: {}}  # 1-worker iterations by part
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for c in configs:
                backend, w, lockstep = c
                out = Path(tmp) / f"{backend}{w}{'-lockstep' if lockstep else ''}"
                trainers[c] = MetaTrainer(algo, prof, out, workers=w, lockstep=lockstep)
                pools[c] = make_pool(backend, w, ray_address)
            for i in range(warmup + iterations):
                for c in configs:
                    tr, pool = trainers[c], pools[c]
                    t0 = time.perf_counter()
                    jobs = tr.jobs(i)
                    for j in jobs:
                        j.nthread = 1  # one physics thread per task, the 1-worker run too
                    results = run_meta_batch(pool, jobs, c[2])
                    t1 = time.perf_counter()
                    tr.apply(results)
                    dt = time.perf_counter() - t0
                    if i >= warmup:
                        times[c].append(dt)
                        if c[:2] == ("local", 1):
                            add_breakdown(parts[c[2]], results, time.perf_counter() - t1, dt)
                    if progress:
                        how = "lockstep" if c[2] else "per task"
                        print(f"iteration {i} {c[0]} x{c[1]} {how}: {dt:.2f} s", flush=True)
            transfer = transfer_cost(trainers[configs[0]].jobs(warmup + iterations))
    finally:
        for p in pools.values():
            if p is not None:
                p.close()
        if owns_ray:
            # Ray loads only for the Ray backend
            import ray

            ray.shutdown()
    load_after = os.getloadavg()
    ref = _state(trainers[configs[0]])
    identical = all(
        torch.equal(_state(tr), ref)
        and tr.lam.value == trainers[configs[0]].lam.value
        and tr.eta.value == trainers[configs[0]].eta.value
        for tr in trainers.values()
    )
    mean = {c: statistics.fmean(ts) for c, ts in times.items()}
    result: dict = {
        "profile": prof.name,
        "algo": algo,
        "meta_batch": prof.meta_batch,
        "num_envs": prof.num_envs,
        "steps_per_env": prof.steps_per_env,
        "inner_steps": prof.inner_steps,
        "env_steps_per_iteration": prof.meta_batch
        * (max(prof.inner_steps, 1) + 1)
        * prof.steps_per_rollout,
        "iterations_timed": iterations,
        "warmup_iterations": warmup,
        "workers": workers,
        "cpu_count": os.cpu_count(),
        "loadavg_before": [round(x, 2) for x in load_before],
        "loadavg_after": [round(x, 2) for x in load_after],
        "ray_version": import_ray().__version__,
        "ray_address": ray_address,
    }
    for name, backend, lockstep in (
        ("local", "local", True),
        ("ray", "ray", True),
        ("local_per_task", "local", False),
    ):
        t1, tn = mean[(backend, 1, lockstep)], mean[(backend, workers, lockstep)]
        result[name] = {
            "iteration_s_1_worker": t1,
            f"iteration_s_{workers}_workers": tn,
            "speedup": t1 / tn,
            "efficiency": t1 / tn / workers,
            "times_s_1_worker": times[(backend, 1, lockstep)],
            f"times_s_{workers}_workers": times[(backend, workers, lockstep)],
        }
    for w in (1, workers):  # per-task time / lockstep time, same backend, same workers
        key = f"lockstep_speedup_{w}_worker" + ("s" if w > 1 else "")
        result[key] = mean[("local", w, False)] / mean[("local", w, True)]
    result["breakdown_s_per_iteration_1_worker"] = {
        k: round(v / iterations, 3) for k, v in parts[True].items()
    }
    result["breakdown_s_per_iteration_1_worker_per_task"] = {
        k: round(v / iterations, 3) for k, v in parts[False].items()
    }
    result[f"ray_vs_local_{workers}_workers"] = (
        mean[("ray", workers, True)] / mean[("local", workers, True)]
    )
    result["ray_vs_local_1_worker"] = mean[("ray", 1, True)] / mean[("local", 1, True)]
    result.update(transfer)
    result["identical_results"] = identical
    result["targets"] = {
        f"efficiency_{workers}_workers_min": TARGETS["efficiency"],
        "ray_vs_local_max": TARGETS["ray_vs_local"],
        "local_efficiency_met": result["local"]["efficiency"] >= TARGETS["efficiency"],
        "ray_efficiency_met": result["ray"]["efficiency"] >= TARGETS["efficiency"],
        "ray_vs_local_met": result[f"ray_vs_local_{workers}_workers"] <= TARGETS["ray_vs_local"],
    }
    result["bench_seconds"] = time.perf_counter() - t_start
    return result


def format_scale_table(r: dict) -> str:
    w = r["workers"]
    lines = [
        f"profile {r['profile']}: {r['meta_batch']} tasks x {r['num_envs']} envs x "
        f"{r['steps_per_env']} steps, {r['iterations_timed']} timed iterations "
        f"(load {r['loadavg_before'][0]:.2f} -> {r['loadavg_after'][0]:.2f}, {r['cpu_count']} cores)",
        f"{'backend':14} {'1 worker s':>11} {f'{w} workers s':>12} {'speed-up':>9} {'efficiency':>11}",
    ]
    for b in ("local", "ray", "local_per_task"):
        x = r[b]
        lines.append(
            f"{b.replace('_per_task', ' 1 by 1'):14} {x['iteration_s_1_worker']:11.2f} {x[f'iteration_s_{w}_workers']:12.2f} "
            f"{x['speedup']:9.2f} {x['efficiency']:11.2f}"
        )
    lines += [
        f"ray / local at {w} workers: {r[f'ray_vs_local_{w}_workers']:.3f}",
        f"lockstep speed-up (tasks one by one / in lockstep): 1 worker "
        f"{r['lockstep_speedup_1_worker']:.2f}, {w} workers {r[f'lockstep_speedup_{w}_workers']:.2f}",
        f"shared payload: {r['payload_bytes']:,} bytes, put+get {r['payload_put_get_ms']:.2f} ms; "
        f"task round trip {r['task_roundtrip_with_payload_ms']:.2f} ms "
        f"(empty {r['task_roundtrip_empty_ms']:.2f} ms)",
        f"identical results: {r['identical_results']}",
    ]
    for key, what in (
        ("breakdown_s_per_iteration_1_worker", "in lockstep"),
        ("breakdown_s_per_iteration_1_worker_per_task", "one by one"),
    ):
        parts = r.get(key)
        if parts:
            total = sum(parts.values())
            lines.append(
                f"a 1-worker iteration by part, tasks {what} (s): "
                + ", ".join(
                    f"{k.removesuffix('_s')} {v:.2f} ({100 * v / total:.0f}%)"
                    for k, v in sorted(parts.items(), key=lambda kv: -kv[1])
                )
            )
    return "\n".join(lines)
