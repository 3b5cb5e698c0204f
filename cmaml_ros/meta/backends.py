"""Where a meta-batch's task jobs run: in this process, in local worker processes, or on Ray.

`make_pool(backend, workers, address)` returns a pool with `map(jobs) -> results` (in job
order), `imap(jobs)` (the same results, yielded in job order as they come), `close()` and
`terminate()`; or None for the local backend with one worker (the caller runs the jobs here).

- `local`: `worker.ProcessPool`, spawned processes with one torch thread each.
- `ray`: `RayPool`, every job a Ray task holding one CPU, at most `workers` in flight. What the
  jobs of one `map` share (the meta-agent's state, the configuration) goes to the object store
  once (one `ray.put`); each task gets that reference plus its own fields (task, seed) and
  rebuilds its job on the worker. Ray workers use one torch thread and one physics thread, and
  a job's result depends only on the job (`worker.run_task`), so the results equal the local
  backend's bit for bit (tested), wherever the tasks run, on nodes with the same builds.

Ray is an optional dependency (`pip install -c constraints.txt '.[ray]'`), imported only when
the ray backend is asked for; the local backend never needs it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import socket
import struct
from collections.abc import Callable, Iterable, Iterator

import numpy as np
import torch

from cmaml_ros.meta.worker import (
    ProcessPool,
    lockstep_groups,
    run_groups,
    run_serial,
    run_task,
    run_tasks,
)

BACKENDS = ("local", "ray")
RAY_INSTALL = "pip install -c constraints.txt '.[ray]'"
PER_TASK_FIELDS = ("task", "seed")  # what differs between the jobs of one meta-batch
CONNECT_TIMEOUT_S = 5.0


class BackendError(ValueError):
    """A backend that cannot be used as asked (Ray missing, no cluster at the address)."""


def import_ray():
    """The `ray` module, or a BackendError saying how to install it."""
    try:
        # guarded: a missing package is a clear error here
        import ray
    except ImportError as e:
        raise BackendError(
            f"the ray backend needs Ray, which is not installed here ({e}); "
            f"install the optional extra: {RAY_INSTALL}"
        ) from None
    return ray


def parse_address(address: str | None) -> tuple[str, int] | None:
    """(host, port) of a cluster address to probe; None where Ray finds or starts the cluster
    itself (no address, 'auto', 'local')."""
    if address is None or address in ("auto", "local"):
        return None
    rest = address.removeprefix("ray://")
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise BackendError(
            f"bad --ray-address {address!r}: give HOST:PORT (the head node's address that "
            "`ray start --head` prints, e.g. 10.0.0.5:6379), ray://HOST:PORT (Ray Client) or auto"
        )
    return host, int(port)


def check_address(address: str | None, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Fail fast, with one clear line, where nothing listens at the cluster address (ray.init
    would otherwise retry for a long time)."""
    hp = parse_address(address)
    if hp is None:
        return
    try:
        with socket.create_connection(hp, timeout=timeout):
            pass
    except OSError as e:
        why = e.strerror or str(e) or type(e).__name__
        raise BackendError(
            f"cannot reach a Ray cluster at --ray-address {address!r} ({why}); start one with "
            "`ray start --head` and pass the address it prints"
        ) from None


def check_backend(backend: str, address: str | None = None) -> None:
    """Everything about a backend choice that can be checked before a run starts."""
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    if backend == "local":
        if address is not None:
            raise BackendError("--ray-address needs --backend ray")
        return
    import_ray()
    check_address(address)


def make_pool(
    backend: str = "local",
    workers: int = 1,
    address: str | None = None,
    fn: Callable = run_task,
):
    """A pool running `fn` over jobs; None for the local backend with one worker (run here)."""
    check_backend(backend, address)
    if backend == "local":
        return ProcessPool(workers, fn) if workers > 1 else None
    if not isinstance(workers, int) or workers < 1:
        raise BackendError(
            f"the ray backend needs --workers >= 1 (tasks in flight), got {workers!r}"
        )
    return RayPool(workers, address, fn)


@contextlib.contextmanager
def imap_groups(fn: Callable, groups: list, workers: int, backend: str = "local", address=None):
    """The results of fn over `groups`, in order, from worker processes (make_pool's) where
    workers > 1, else computed here; a failure or Ctrl-C in the block ends the workers at
    once, otherwise they are closed when it ends."""
    pool = make_pool(backend, workers, address, fn=fn)  # None: run here
    try:
        yield pool.imap(groups) if pool else map(fn, groups)
    except BaseException:
        if pool:
            pool.terminate()
            pool = None
        raise
    finally:
        if pool:
            pool.close()


def run_meta_batch(pool, jobs: list, lockstep: bool = True) -> list:
    """A meta-batch's TaskResults, in job order. pool: make_pool's (None: in this process) or
    any pool with `map(jobs)` (e.g. sims over ROS). lockstep: the tasks of a worker run in
    lockstep groups on one env (`worker.run_tasks`: the same results, bit for bit, sooner)
    where the pool can; False: one task after the other (the reference path)."""
    if pool is None:
        return run_groups(jobs) if lockstep else run_serial(jobs)
    if lockstep and hasattr(pool, "map_lockstep"):
        return pool.map_lockstep(jobs)
    return pool.map(jobs)


# --- the jobs of one meta-batch: one shared part, small per-task parts ----------------------
def _same(a, b) -> bool:
    """Equal values that may stand for each other bit for bit (tensors: only the same object)."""
    if a is b:
        return True
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return struct.pack("<d", a) == struct.pack("<d", b) and not math.isnan(a)
    if isinstance(a, (bool, int, str, bytes)):
        return a == b
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return False


def split_jobs(jobs: list) -> tuple[dict, list[dict]]:
    """(shared, per_task) of a list of job dataclasses of one type: shared = {"type": the job
    class, "fields": the fields every job has the same value of}, per_task[i] = job i's other
    fields (task and seed, and any field that differs). `join_job(shared, per_task[i])`
    rebuilds job i."""
    if not jobs:
        raise ValueError("no jobs")
    cls = type(jobs[0])
    if not dataclasses.is_dataclass(cls) or any(type(j) is not cls for j in jobs):
        raise TypeError("split_jobs needs dataclass jobs of one type")
    names = [f.name for f in dataclasses.fields(cls)]
    first = jobs[0]
    shared_names = [
        n
        for n in names
        if n not in PER_TASK_FIELDS
        and all(_same(getattr(j, n), getattr(first, n)) for j in jobs[1:])
    ]
    shared = {"type": cls, "fields": {n: getattr(first, n) for n in shared_names}}
    per_task = [{n: getattr(j, n) for n in names if n not in shared_names} for j in jobs]
    return shared, per_task


def join_job(shared: dict, per_task: dict):
    return shared["type"](**shared["fields"], **per_task)


# --- Ray -----------------------------------------------------------------------------------
def _init_ray_worker() -> None:
    """As `worker._init_worker`, less its SIGINT handler (Ray cancels tasks with SIGINT)."""
    torch.set_num_threads(1)  # torch's CPU kernels round differently with other thread counts
    np.seterr(all="ignore")


def _run_ray_job(fn: Callable, shared: dict, per_task: dict | list[dict]):
    """The body of one Ray task: rebuild the job from the shared part (resolved by Ray from
    the object store) and its own fields, then run it with one torch and one physics thread.
    per_task a list: a lockstep group's jobs, run together by `fn` (`worker.run_tasks`)."""
    _init_ray_worker()
    jobs = [join_job(shared, p) for p in (per_task if isinstance(per_task, list) else [per_task])]
    for job in jobs:
        if hasattr(job, "nthread"):
            job.nthread = 1  # a task holds one CPU
    return fn(jobs) if isinstance(per_task, list) else fn(jobs[0])


_REMOTE: dict = {}


def _remote_job(ray):
    if "job" not in _REMOTE:
        # max_retries: a task lost with its worker or node is rerun; it is a pure function of
        # its job, so the rerun gives the same result.
        _REMOTE["job"] = ray.remote(num_cpus=1, max_retries=3)(_run_ray_job)
    return _REMOTE["job"]


def init_ray(address: str | None = None, num_cpus: int | None = None) -> bool:
    """Connect to Ray at `address` (HOST:PORT, ray://HOST:PORT, auto: the cluster `ray start`
    runs here) or RAY_ADDRESS, else start a new local Ray. True where this call started or
    joined it (and so should shut it down), False where Ray was already initialised."""
    ray = import_ray()
    if ray.is_initialized():
        return False
    check_address(address)
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    kwargs = {}
    if address is None and not os.environ.get("RAY_ADDRESS"):
        address = "local"  # not a cluster `ray start` left running here: --ray-address auto
    if address == "local":
        kwargs = {"num_cpus": num_cpus, "include_dashboard": False}  # a new local instance
    try:
        ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, TimeoutError, ValueError) as e:
        where = repr(address) if address else f"RAY_ADDRESS={os.environ.get('RAY_ADDRESS')!r}"
        raise BackendError(f"cannot start or join Ray at {where}: {e}") from None
    return True


class RayPool:
    """`map(jobs) -> results` over Ray tasks, at most `workers` in flight, results in job order.

    Joins the cluster at `address` (or RAY_ADDRESS), or starts a local Ray (one CPU per core:
    more workers than CPUs queue); an already initialised Ray (the CLI's, tests') is used as it
    is. close() shuts Ray down only where this pool started it."""

    def __init__(self, workers: int, address: str | None = None, fn: Callable = run_task):
        self.workers, self.fn = workers, fn
        self._ray = import_ray()
        self._owns = init_ray(address)
        self._in_flight: dict = {}

    def map(self, jobs: list) -> list:
        return list(self.imap(jobs))

    def map_lockstep(self, jobs: list) -> list:
        """A meta-batch's results (as `map` with `run_task`), each Ray task running a group
        of the tasks in lockstep (`worker.run_tasks`)."""
        if not jobs:
            return []
        shared, per_task = split_jobs(jobs)
        groups = lockstep_groups(per_task, self.workers)
        return [r for rs in self._imap(shared, groups, run_tasks) for r in rs]

    def imap(self, jobs: Iterable) -> Iterator:
        """The results of `map`, yielded in job order as they come. jobs may be lockstep
        groups (lists of jobs, for an `fn` of a list, e.g. `finetune.run_finetunes`)."""
        jobs = list(jobs)
        if not jobs:
            return
        if isinstance(jobs[0], list):
            shared, per_task = split_jobs([j for group in jobs for j in group])
            rest = iter(per_task)
            yield from self._imap(shared, [[next(rest) for _ in g] for g in jobs], self.fn)
            return
        shared, per_task = split_jobs(jobs)
        yield from self._imap(shared, per_task, self.fn)

    def _imap(self, shared: dict, per_task: list, fn: Callable) -> Iterator:
        ray = self._ray
        shared_ref = ray.put(shared)  # the meta-agent's state goes out once for the meta-batch
        remote = _remote_job(ray)
        self._in_flight = in_flight = {}  # ObjectRef -> job index
        done: dict[int, object] = {}
        submitted = 0
        try:
            for i in range(len(per_task)):
                while i not in done:
                    while submitted < len(per_task) and len(in_flight) < self.workers:
                        ref = remote.remote(fn, shared_ref, per_task[submitted])
                        in_flight[ref] = submitted
                        submitted += 1
                    ready, _ = ray.wait(list(in_flight), num_returns=1)
                    for ref in ready:
                        done[in_flight.pop(ref)] = ray.get(ref)
                yield done.pop(i)
        finally:  # a task failed, or the caller stopped: the others need not run on
            self._cancel(in_flight)

    def _cancel(self, refs) -> None:
        # Not force=True: a forced cancel kills the task's worker process, and in two CI runs
        # here Ray 2.61's driver then hit a fatal check in task_manager.cc ("an unexpected
        # system state") and aborted (the pytest worker died in the next Ray test). A plain
        # cancel interrupts the running task with SIGINT (its worker keeps Python's
        # handler: _init_ray_worker) and drops the pending ones.
        for ref in list(refs):
            try:
                self._ray.cancel(ref, force=False)
            except Exception:  # already finished, or its worker is gone
                pass
        refs.clear()

    def close(self) -> None:
        self._in_flight = {}
        if self._owns and self._ray.is_initialized():
            self._ray.shutdown()
        self._owns = False

    def terminate(self) -> None:
        self._cancel(self._in_flight)
        self.close()
