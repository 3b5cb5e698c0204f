"""Scale-out (meta/backends.py): Ray gives the local backend's results bit for bit, the shared
part of a meta-batch goes to the object store once per iteration, and every way of asking for
Ray that cannot work (Ray not installed, no cluster at the address) is one clear line."""

import json
import os
import pickle
import socket
import subprocess
import sys

import pytest
import torch
import yaml
from clirun import cli_process as _cli

from cmaml_ros.env import task_suite
from cmaml_ros.meta.backends import (
    BackendError,
    check_backend,
    join_job,
    make_pool,
    parse_address,
    split_jobs,
)
from cmaml_ros.meta.cmaml import MetaTrainer
from cmaml_ros.meta.finetune import finetune
from cmaml_ros.meta.profiles import load_profile
from cmaml_ros.rl.trpo import policy_params

# Three tasks on two workers: a slot is refilled while results come back out of order.
TINY = {"meta_batch": 3, "num_envs": 1, "steps_per_env": 250, "inner_steps": 1}
INSTALL = "pip install -c constraints.txt '.[ray]'"


# Under pytest-xdist (`make test`), this module's tests share one worker and so one Ray.
pytestmark = pytest.mark.xdist_group("ray")


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray (2 CPUs, no dashboard) for the module's Ray tests."""
    ray = pytest.importorskip("ray")
    if ray.is_initialized():
        yield ray
        return
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(
        address="local",  # a new instance, never a cluster `ray start` left running here
        num_cpus=2,
        include_dashboard=False,
        object_store_memory=100 * 2**20,
        log_to_driver=False,
    )
    try:
        yield ray
    finally:
        ray.shutdown()


def _state(trainer):
    a = trainer.agent
    return torch.cat(
        [p.detach().reshape(-1) for p in [*policy_params(a.policy), *a.critics.parameters()]]
    )


def _rows(path):
    # Every column but the wall-clock seconds.
    return [r.split(",")[:-1] for r in path.read_text().splitlines()]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # closed again: nothing listens there


def test_a_meta_batch_shares_everything_but_task_and_seed(tmp_path):
    tr = MetaTrainer("cmaml-trpo-lag", load_profile("smoke", **TINY, workers=1), tmp_path)
    jobs = tr.jobs(0)
    shared, per_task = split_jobs(jobs)
    assert shared["type"] is type(jobs[0])
    assert shared["fields"]["meta_state"] is jobs[0].meta_state
    assert [set(p) for p in per_task] == [{"task", "seed"}] * len(jobs)
    assert len(pickle.dumps(shared)) > 50 * max(len(pickle.dumps(p)) for p in per_task)
    for job, part in zip(jobs, per_task, strict=True):
        rebuilt = join_job(shared, part)
        for name, value in vars(job).items():
            got = getattr(rebuilt, name)
            assert got is value or got == value, name
    # A field that differs between jobs travels with each task; -0.0 is not 0.0.
    jobs[1].meta_lambda = 0.5
    jobs[2].meta_lambda = -0.0
    jobs[0].meta_lambda = 0.0
    shared, per_task = split_jobs(jobs)
    assert "meta_lambda" not in shared["fields"]
    assert [join_job(shared, p).meta_lambda for p in per_task] == [0.0, 0.5, -0.0]
    assert str(join_job(shared, per_task[2]).meta_lambda) == "-0.0"


def test_ray_backend_gives_the_local_result_with_one_put_per_iteration(
    ray_local, tmp_path, monkeypatch
):
    prof = load_profile("smoke", **TINY, meta_iterations=2)
    puts = []
    real_put = ray_local.put
    monkeypatch.setattr(ray_local, "put", lambda obj, **kw: puts.append(obj) or real_put(obj, **kw))
    runs = {}
    for backend, workers in (("local", 1), ("ray", 2)):
        out = tmp_path / backend
        out.mkdir()
        tr = MetaTrainer("cmaml-trpo-lag", prof, out, workers=workers, backend=backend)
        assert tr.train(progress=False) == "finished"
        runs[backend] = tr
    assert torch.equal(_state(runs["local"]), _state(runs["ray"]))
    assert runs["local"].lam.value == runs["ray"].lam.value
    assert runs["local"].eta.value == runs["ray"].eta.value
    assert _rows(tmp_path / "local" / "metrics.csv") == _rows(tmp_path / "ray" / "metrics.csv")
    # The meta-agent went out once per meta-iteration, as the shared part of the jobs.
    assert len(puts) == prof.meta_iterations
    assert all("meta_state" in p["fields"] for p in puts)
    assert ray_local.is_initialized(), "a pool that joined a running Ray leaves it running"


def test_finetune_on_ray_equals_local(ray_local, tmp_path):
    prof = load_profile("smoke", num_envs=1, steps_per_env=250, finetune_tasks=3)
    paths = {}
    for backend, workers in (("local", 1), ("ray", 2)):
        paths[backend] = finetune(
            "random",
            prof,
            tmp_path / backend,
            steps=1,
            seeds=1,
            workers=workers,
            backend=backend,
            progress=False,
        )
    assert paths["local"].read_text() == paths["ray"].read_text()
    assert len(paths["ray"].read_text().splitlines()) == 1 + 3 * 2
    cfg = json.loads((tmp_path / "ray" / "config.json").read_text())
    assert cfg["init"] == "random" and cfg["tasks"] == list(task_suite("env2").heldout[:3])
    assert cfg["cost_limit"] == cfg["rl"]["cost_limit"] == prof.cost_limit


def test_a_failing_task_raises_its_error_in_the_driver(ray_local, tmp_path):
    tr = MetaTrainer("cmaml-trpo-lag", load_profile("smoke", **TINY, workers=2), tmp_path)
    jobs = tr.jobs(0)
    jobs[1].suite = "env9"  # this task fails as its env is built
    pool = make_pool("ray", 2)
    with pytest.raises(Exception, match="env9"):
        pool.map(jobs)
    assert pool._in_flight == {}, "the other tasks were cancelled"
    pool.close()
    assert ray_local.is_initialized()


@pytest.mark.e2e
def test_bench_scale_reports_every_figure(ray_local, tmp_path, capsys):
    from cmaml_ros.cli import main

    prof = load_profile("smoke", meta_batch=2, num_envs=1, steps_per_env=250).to_dict()
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump({**prof, "name": "tiny"}))
    args = ["bench", "scale", "--profile", str(path), "--iterations", "1", "--warmup", "0"]
    assert main([*args, "--json", "--out", str(tmp_path / "scale.json")]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r == json.loads((tmp_path / "scale.json").read_text())
    assert r["profile"] == "tiny" and r["identical_results"] is True
    for b in ("local", "ray", "local_per_task"):
        assert r[b]["iteration_s_1_worker"] > 0 and r[b]["iteration_s_2_workers"] > 0
        assert r[b]["efficiency"] == pytest.approx(r[b]["speedup"] / 2)
    assert r["ray_vs_local_2_workers"] > 0
    assert r["payload_bytes"] > 10_000 and r["payload_put_get_ms"] > 0
    assert r["per_task_bytes"] < 1_000
    assert set(r["targets"]) >= {"local_efficiency_met", "ray_efficiency_met", "ray_vs_local_met"}
    parts = r["breakdown_s_per_iteration_1_worker"]
    assert {"rollout_env_s", "rollout_policy_s", "gae_s", "policy_update_s", "critic_update_s",
            "meta_gradients_s", "outer_update_s", "other_s"} <= set(parts)  # fmt: skip
    # The parts add up to the 1-worker iteration (the rest is its own part).
    assert sum(parts.values()) == pytest.approx(r["local"]["iteration_s_1_worker"], abs=0.01)
    one_by_one = r["breakdown_s_per_iteration_1_worker_per_task"]
    assert sum(one_by_one.values()) == pytest.approx(
        r["local_per_task"]["iteration_s_1_worker"], abs=0.01
    )
    for w in ("1_worker", "2_workers"):  # per-task time over lockstep time, each measured
        assert r[f"lockstep_speedup_{w}"] == pytest.approx(
            r["local_per_task"][f"iteration_s_{w}"] / r["local"][f"iteration_s_{w}"]
        )


def test_without_ray_the_local_backend_works_and_ray_says_how_to_install(tmp_path):
    """Ray made unimportable in a fresh interpreter (sys.modules['ray'] = None)."""
    prof = load_profile("smoke", **TINY, meta_iterations=1, workers=1).to_dict()
    (tmp_path / "tiny.yaml").write_text(yaml.safe_dump(prof))
    calls = [
        ["meta-train", "--backend", "ray", "--out", str(tmp_path / "m")],
        ["finetune", "--init", "random", "--backend", "ray", "--out", str(tmp_path / "f")],
        ["bench", "scale"],
        ["meta-train", "--profile", str(tmp_path / "tiny.yaml"), "--out", str(tmp_path / "l")],
    ]
    code = (
        "import json, sys\n"
        "sys.modules['ray'] = None\n"
        "from cmaml_ros.cli import main\n"
        "for argv in json.loads(sys.argv[1]):\n"
        "    print('rc', main(argv), file=sys.stderr, flush=True)\n"
        "print('ray' in sys.modules and sys.modules['ray'] is None)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code, json.dumps(calls)], capture_output=True, text=True, timeout=300
    )
    assert r.returncode == 0 and r.stdout.split()[-1] == "True", r.stderr
    assert [x for x in r.stderr.split() if x.isdigit()][-4:] == ["2", "2", "2", "0"], r.stderr
    errors = [line for line in r.stderr.splitlines() if ": error: " in line]
    assert len(errors) == 3 and all(INSTALL in e for e in errors), r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "m").exists() and not (tmp_path / "f").exists()
    assert json.loads((tmp_path / "l" / "summary.json").read_text())["status"] == "finished"


def test_bad_ray_address_is_a_clear_error(tmp_path, capsys):
    pytest.importorskip("ray")
    from cmaml_ros.cli import main

    port = _free_port()
    cases = [
        (["--backend", "ray", "--ray-address", f"127.0.0.1:{port}"], "cannot reach a Ray cluster"),
        (["--backend", "ray", "--ray-address", "no-port-here"], "bad --ray-address"),
        (["--backend", "ray", "--ray-address", "127.0.0.1:99999"], "bad --ray-address"),
        (["--ray-address", f"127.0.0.1:{port}"], "--ray-address needs --backend ray"),
    ]
    for extra, message in cases:
        assert main(["meta-train", "--out", str(tmp_path / "m"), *extra]) == 2
        assert message in capsys.readouterr().err
        assert not (tmp_path / "m").exists()
    assert main(["finetune", "--init", "random", "--out", str(tmp_path / "f"), *cases[0][0]]) == 2
    assert cases[0][1] in capsys.readouterr().err and not (tmp_path / "f").exists()
    # The same from a fresh process: one line, no traceback.
    r = _cli("meta-train", "--out", str(tmp_path / "m"), *cases[0][0])
    assert r.returncode == 2 and cases[0][1] in r.stderr and "Traceback" not in r.stderr


def test_backend_arguments_are_checked():
    assert parse_address(None) is None and parse_address("auto") is None
    assert parse_address("10.0.0.5:6379") == ("10.0.0.5", 6379)
    assert parse_address("ray://head:10001") == ("head", 10001)
    assert parse_address("[::1]:6379") == ("::1", 6379)
    for bad in ("head", "head:", ":6379", "head:0", "head:port"):
        with pytest.raises(BackendError, match="bad --ray-address"):
            parse_address(bad)
    with pytest.raises(BackendError, match="unknown backend 'dask'"):
        check_backend("dask")
    with pytest.raises(BackendError, match="needs --backend ray"):
        make_pool("local", 2, "127.0.0.1:6379")
    assert make_pool("local", 1) is None  # one local worker: the caller runs the jobs itself
