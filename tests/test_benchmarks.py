"""Every benchmark runs: each `cmaml-ros bench` verb at its smoke size, and each script under
`benchmarks/` at its shortest, completes and reports every figure. No speed is asserted (speed
is what the benchmarks themselves measure, as ratios).

`bench env`, `bench train` and `bench finetune` are cheap and run in the default suite (`make test`); `bench
scale` is tests/test_scale.py's. The ones that start ROS stacks for minutes are marked `bench`
and run by `make test-bench` (CI runs it after `make test`), one at a time: each picks its own
ROS domain from its pid, and two side by side could meet in one.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from clirun import cli, cli_process

ROOT = Path(__file__).parents[1]


def _script(name: str, *args: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / name), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )


def test_bench_train_smoke_reports_the_breakdown():
    r = cli(
        "bench", "train", "--smoke", "--json", "--suites", "env1,env2", "--critic", "256:2e-3:3"
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["size"].startswith("smoke")
    # the default critic (128:1e-3, 10 epochs) and the one asked for, for every suite and algo
    assert [
        (x["suite"], x["algo"], x["critic_batch"], x["critic_lr"], x["critic_iters"])
        for x in out["results"]
    ] == [
        (s, a, *c)
        for s in ("env1", "env2")
        for a in ("trpo-lag", "cpo")
        for c in ((128, 1e-3, 10), (256, 2e-3, 3))
    ]
    for x in out["results"]:
        assert set(x["breakdown_s_per_epoch"]) == {
            "rollout_env_s",
            "rollout_policy_s",
            "gae_s",
            "policy_update_s",
            "critic_update_s",
        }
        assert 0 < x["critic_fraction"] < 1 and x["train_over_env"] > 0


@pytest.mark.parametrize("bad", ["128", "128:1e-3:3:4", "x:1e-3", "128:1e-3:0", "0:1e-3", "128:-1"])
def test_bench_train_refuses_a_critic_setting_that_is_not_one(bad):
    r = cli("bench", "train", "--smoke", "--critic", bad)
    assert r.returncode == 2 and f"--critic: {bad!r} is not MINIBATCH:LR[:EPOCHS]" in r.stderr


def test_bench_finetune_smoke_times_both_paths_and_compares_their_rows(tmp_path):
    r = cli("bench", "finetune", "--smoke", "--json", "--out", str(tmp_path / "ft.json"))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out == json.loads((tmp_path / "ft.json").read_text())
    assert out["size"].startswith("smoke") and out["identical_rows"] is True
    assert out["runs"] == 2 and out["lockstep_groups"] == [2]
    assert out["lockstep_speedup"] == pytest.approx(out["run_s_one_by_one"] / out["run_s_lockstep"])
    for how in ("one_by_one", "lockstep"):  # the parts add up to a run
        parts = out["breakdown_s_per_run"][how]
        assert {"rollout_env_s", "rollout_policy_s", "gae_s", "policy_update_s",
                "critic_update_s", "other_s"} == set(parts)  # fmt: skip
        assert sum(parts.values()) == pytest.approx(out[f"run_s_{how}"], abs=1e-3)


@pytest.mark.bench
def test_bench_bag_smoke_reports_every_figure(tmp_path):
    r = cli_process("bench", "bag", "--smoke", "--json", "--out", tmp_path / "bag.json")
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads((tmp_path / "bag.json").read_text())
    assert json.loads(r.stdout) == out
    for k in (
        "write_msgs_per_s",
        "read_msgs_per_s",
        "write_msgs_per_s_zstd",
        "loop_slowdown",
        "loop_slowdown_hot_path",
        "lockstep_steps_per_s_recording_all",
        "bag_bytes",
    ):
        assert out[k] > 0 or k.startswith("loop_slowdown"), k
    replay = out["replay_slow_reader"]
    assert replay["lost"] == 0 and replay["in_order"] and replay["player_exit"] == 0


@pytest.mark.bench
def test_bench_ros_smoke_reports_every_part():
    r = cli_process("bench", "ros", "--smoke", "--json", timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout)
    assert out["pingpong_steps_per_s"] > 0
    assert {(x["B"], x["sims"]) for x in out["lockstep"]} == {(1, 1), (16, 1), (16, 2)}
    assert all(x["ros_steps_per_s"] > 0 and x["ratio"] > 0 for x in out["lockstep"])
    mi = out["meta_iteration"]
    assert mi["profile"] == "smoke" and mi["ratio"] > 0 and mi["ratio_two"] > 0
    assert mi["ratio_per_task"] == pytest.approx(mi["ros_s"] / mi["inprocess_per_task_s"], abs=1e-3)
    # every realtime case runs (each its own learner run directory): idle, busy, busy FIFO
    cases = {(x["B"], x["load"], x["priority"] > 0) for x in out["realtime"]}
    assert cases == {(1, "idle", False), (1, "busy", False), (1, "busy", True)}, cases
    for rt in out["realtime"]:
        assert rt["ticks"] > 0 and {"missed", "overruns", "p99_ms"} <= set(rt)
    # the safety filter in the loop: both rules (the committed risk critic), every command
    # through it counted by the filter itself
    assert [x["rule"] for x in out["filter"]] == ["lidar", "critic"]
    for x in out["filter"]:
        assert x["ratio"] > 0 and x["filter_commands"] == 200 and x["filter_latency_us_max"] > 0


def test_a_bench_node_that_fails_is_named_with_its_last_log_lines():
    """bench ros: when a wait on its nodes fails, the error names each node, whether it
    exited (and its code) and the last lines of its log (a real process that fails)."""
    from cmaml_ros.bench.ros import _naming_nodes, _start

    p = _start("cmaml_ros.no_such_node", 231)
    assert p.wait(timeout=60) != 0
    with pytest.raises(TimeoutError) as e, _naming_nodes([p]):
        raise TimeoutError("the learner never drove the realtime sim")
    text = str(e.value)
    assert "the learner never drove the realtime sim" in text
    assert "no_such_node (exited with code 1)" in text, text
    assert "No module named cmaml_ros.no_such_node" in text, text


@pytest.mark.bench
def test_chaos_quick_recovers_from_every_fault_and_accepts_no_untrusted_policy(tmp_path):
    """The 2-minute soak under the fault injector. Asserted: what must hold however loaded the
    machine is (recoveries, nothing died by itself, no untrusted policy loaded, bags readable,
    at most one update lost per learner kill); the timing bounds are the JSON's `ok`, reported
    by the script, and not asserted here (a CI machine's load is not ours to bound)."""
    out_file = tmp_path / "chaos.json"
    r = _script(
        "chaos.py", "--quick", "--out", str(out_file), "--work", str(tmp_path / "w"), timeout=900
    )
    assert out_file.exists(), r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(out_file.read_text())
    assert out["faults"] >= 3 and out["recoveries"] == out["faults"], out["per_fault"]
    assert out["died_by_itself"] == [] and out["bags_unreadable"] == 0
    assert out["untrusted_policies_sent"] > 0 and out["untrusted_policies_accepted"] == 0
    assert (out["learner_updates_lost_max"] or 0) <= 1
    assert out["robot_never_stopped"] == 0
    assert set(out["exit_codes"]) >= {"sim", "monitor", "recorder", "learner", "deployer"}


@pytest.mark.bench
def test_soak_half_a_minute_reports_rss_and_exit_codes(tmp_path):
    out_file = tmp_path / "soak.json"
    r = _script(
        "soak.py", "--minutes", "0.5", "--warmup-minutes", "0", "--out", str(out_file),
        timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(out_file.read_text())
    assert set(out["exit_codes"]) == {"sim_node", "safety_monitor", "recorder", "learner_node"}
    assert all(c == 0 for c in out["exit_codes"].values()), out["exit_codes"]
    assert out["steps_after_warmup"] > 0 and set(out["rss_growth_after_warmup_mb"]) == set(
        out["exit_codes"]
    )


@pytest.mark.bench
def test_graph_tools_benchmark_lists_the_stack(tmp_path):
    out_file = tmp_path / "graph.json"
    r = _script("graph_tools.py", "--runs", "2", "--out", str(out_file), timeout=600)
    assert out_file.exists(), r.stdout[-3000:] + r.stderr[-3000:]
    out = json.loads(out_file.read_text())
    assert out["runs"] == 2 and out["daemon"]["complete"] == 2, out  # the daemon's: complete
    assert len(out["no_daemon"]["seconds"]) == 2, out


@pytest.mark.bench
@pytest.mark.parametrize("mode", ["sleep", "rcl"])
def test_wakeup_probe_reports_its_late_wakeups(mode):
    r = _script("wakeup_probe.py", "--mode", mode, "--seconds", "2", timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["mode"] == mode and out["periods"] > 0 and isinstance(out["late_over_5ms"], list)


def test_bag_codecs_rewrites_a_bag_with_every_codec(tmp_path):
    """benchmarks/bag_codecs.py on a bag of real sim messages: every codec's size and time,
    the compressed ones smaller, every message written each time."""
    from cmaml_ros.bags.mcap_io import BagWriter, iter_messages
    from cmaml_ros.bench.bag import sim_messages

    bag = tmp_path / "bag"
    w = BagWriter(bag)
    ids = {}
    for i, (topic, typ, raw) in enumerate(sim_messages(20) * 5):
        ids.setdefault(topic, w.add_topic(topic, typ, []))
        w.write(ids[topic], 1_000 + i, raw)
    w.close()
    r = _script("bag_codecs.py", str(bag), "--rounds", "1", "--out", str(tmp_path / "c.json"),
                timeout=120)  # fmt: skip
    assert r.returncode == 0, r.stderr
    out = json.loads((tmp_path / "c.json").read_text())
    assert out["messages"] == len(list(iter_messages(bag))) == 400
    assert set(out["bytes"]) == {"none", "lz4", "zstd"}
    assert out["size_ratio"]["lz4"] < 1 and out["size_ratio"]["zstd"] < 1
