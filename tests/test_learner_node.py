"""The learner node through real processes: realtime fine-tuning, the Finetune action, meta-
training over sims that die, discovery, kills and restarts, refusals, and the signed policies it
publishes.

Each test has its own ROS_DOMAIN_ID on localhost, ends every process it starts, and every
wait has a timeout."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
from rosnodes import (
    SIM,
    TASK,
    _learner,
)
from rosproc import session, wait_until

from cmaml_ros.env import task_suite
from cmaml_ros.msgs_py import contract as C


def test_realtime_finetune_keeps_driving_the_robot_while_it_updates(ros, tmp_path):
    import csv

    _, procs = ros
    procs.start(
        "cmaml_ros.sim_node",
        "--ros-args",
        "-p",
        "suite:=env2",
        "-p",
        f"task:={TASK}",
        "-p",
        "mode:=realtime",
        "-p",
        "rate_hz:=100.0",
        "-p",
        f"trace:={tmp_path / 'sim.csv'}",
    )
    ft = _learner(
        procs,
        "['']",
        tmp_path / "ft",
        "-p",
        "updates:=2",
        "-p",
        "steps_per_update:=200",
        "-p",
        "timeout_s:=20.0",
        "-p",
        f"trace:={tmp_path / 'learner.csv'}",
    )
    assert ft.wait(timeout=180) == 0
    rows = list(csv.DictReader((tmp_path / "ft" / "updates.csv").open()))
    assert [int(r["update"]) for r in rows] == [1, 2]
    # Every update took frames' worth of time, and the sim was answered meanwhile.
    assert all(int(r["acted_during_update"]) > 0 for r in rows), rows
    # The traces (ros/trace.py) of both processes are on one clock: every frame the learner
    # took was published before, every command the sim received was sent before.
    procs.stop_all()
    sim = list(csv.DictReader((tmp_path / "sim.csv").open()))
    learner = list(csv.DictReader((tmp_path / "learner.csv").open()))
    pub = {r["stamp"]: float(r["t"]) for r in sim if r["kind"] == "pub"}
    took = {r["stamp"]: float(r["t"]) for r in learner if r["kind"] == "frame"}
    sent = {r["stamp"]: float(r["t"]) for r in learner if r["kind"] == "cmd_out"}
    got = {r["stamp"]: float(r["t"]) for r in sim if r["kind"] == "cmd_in"}
    assert len(took) > 400 and set(took) <= set(pub)
    assert all(pub[s] <= t for s, t in took.items())
    both = set(sent) & set(got)
    assert len(both) > 400 and all(sent[s] <= got[s] for s in both)
    from cmaml_ros.ros.trace import MARKS

    marks = [int(float(r["a"])) for r in learner if r["kind"] == "mark"]
    assert marks.count(MARKS["update_start"]) == 2 and marks.count(MARKS["update_end"]) == 2


@pytest.mark.e2e
def test_finetune_as_an_action_gives_feedback_a_result_and_saves_on_cancel(ros, tmp_path):
    """learner_node action:=true serves cmaml_ros_interfaces/action/Finetune: a goal sets the
    sims' task and makes its updates with feedback per update; a cancel ends the update in
    progress, saves and says canceled; a bad goal is rejected; Ctrl-C exits 0."""
    from cmaml_ros.cli.graph import tools
    from cmaml_ros.rl import checkpoint

    _, procs = ros
    procs.start("cmaml_ros.sim_node", *SIM)
    out = tmp_path / "ft"
    learner = _learner(
        procs, "['']", out, "-p", "action:=true", "-p", "steps_per_update:=200",
        "-p", "timeout_s:=20.0",
    )  # fmt: skip
    procs.wait_ready(learner)

    def send(*args, timeout=300):
        r = subprocess.run(
            [sys.executable, "-m", "cmaml_ros.cli", "action", "send-goal", "/finetune", *args,
             "--timeout", "120"],
            env=procs.env, capture_output=True, text=True, timeout=timeout,
        )  # fmt: skip
        return r.returncode, r.stdout + r.stderr

    other = task_suite("env2").heldout[1]
    rc, log = send("--task", str(other), "--updates", "2")
    assert rc == 0, log
    assert "update 1: env steps 200" in log and "update 2: env steps 400" in log, log
    assert f"succeeded: 2 update(s); checkpoint {out / 'checkpoint.json'}" in log, log
    assert tools.param_get("/sim", "task", 10.0) == other
    assert checkpoint.load(out / "checkpoint")["update"] == 2
    rc, log = send("--updates", "50", "--cancel-after", "1", "--from-init")
    assert rc == 0 and "canceled: " in log, log
    done = int(log.split("canceled: ")[1].split(" update")[0])
    assert 1 <= done < 50 and checkpoint.load(out / "checkpoint")["update"] == 2 + done, log
    rc, log = send("--task", "100000", "--updates", "1")
    assert rc == 2 and "goal rejected" in log, log  # (a CLI error)
    learner.send_signal(signal.SIGINT)
    assert learner.wait(timeout=60) == 0, procs.output(learner)[-2000:]
    assert "rejected: task 100000 is not in suite" in procs.output(learner)


def test_meta_train_through_two_batched_sims_drops_one_that_dies_and_goes_on(ros, tmp_path):
    import csv

    from cmaml_ros.rl import checkpoint

    _, procs = ros
    sims = {  # two batched sims of 2 robots each
        ns: procs.start(
            "cmaml_ros.sim_node", "--ros-args", "-r", f"__ns:={ns}", *SIM[1:], "-p", "num_envs:=2"
        )
        for ns in ("/a", "/b")
    }
    out = tmp_path / "meta"
    learner = _learner(
        procs,
        "['*']",  # discover the sims on the graph
        out,
        "-p",
        "mode:=meta-train",
        "-p",
        "profile:=smoke",
        "-p",
        "meta_iterations:=2",
        "-p",
        "steps_per_update:=150",
        "-p",
        "timeout_s:=3.0",
        "-p",
        "min_sims:=2",  # look until both are found (a fresh process may see one late)
        "-p",
        "discover_s:=60.0",
    )
    rows = out / "metrics.csv"
    assert wait_until(lambda: rows.exists() and len(rows.read_text().splitlines()) >= 2, 150)
    sims["/b"].kill()
    sims["/b"].wait()
    rc = learner.wait(timeout=150)
    log = procs.output(learner)
    assert rc == 0, log[-3000:]
    assert "meta-training on 2 sim(s), 4 robot(s): ['/a', '/b']" in log
    assert "meta-training on 1 sim(s), 2 robot(s): ['/a']" in log
    assert "dropping sim '/b' from the batch" in log and "1 sim(s) left" in log
    assert [int(r["iteration"]) for r in csv.DictReader(rows.open())] == [1, 2]
    state = checkpoint.load(out / "checkpoint")
    assert state["iteration"] == 2 and state["algo"] == "cmaml-trpo-lag"
    assert (out / "init.json").exists()


def test_sim_discovery_ends_once_the_fleet_is_found(ros):
    """min_sims: discovery returns as soon as that many sims are on the graph, not at the end
    of its wait (real nodes named sim, in two namespaces of this process's domain)."""
    import rclpy

    from cmaml_ros.learner.task_pool import discover_sims

    with session():
        sims = [rclpy.create_node("sim", namespace=ns) for ns in ("/x", "/y")]
        probe = rclpy.create_node("probe")
        t0 = time.monotonic()
        found = discover_sims(probe, wait_s=120.0, enough=2)
        took = time.monotonic() - t0
        assert found == ["/x", "/y"]
        assert took < 60.0, f"waited {took:.1f} s of 120 with both sims found"
        for n in (probe, *sims):
            n.destroy_node()


def test_kill9_of_the_sim_times_out_clearly_and_the_learner_continues(ros, tmp_path):
    import csv

    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", *SIM)
    learner = _learner(
        procs,
        "['']",
        tmp_path / "ft",
        "-p",
        "updates:=3",
        "-p",
        "steps_per_update:=400",
        "-p",
        "timeout_s:=2.0",
    )
    rows = tmp_path / "ft" / "updates.csv"
    assert wait_until(lambda: rows.exists() and len(rows.read_text().splitlines()) >= 2, 120)
    sim.kill()
    sim.wait()
    assert procs.outputs[learner.pid].wait_for("did not answer within 2.0 s", 60)
    procs.start("cmaml_ros.sim_node", *SIM)
    assert learner.wait(timeout=180) == 0
    log = procs.output(learner)
    assert "did not answer within 2.0 s" in log and "keeping the agent" in log
    updates = [int(r["update"]) for r in csv.DictReader(rows.open())]
    assert updates == [1, 2, 3]


def test_kill9_of_the_learner_and_a_restart_resume_from_its_checkpoint(ros, tmp_path):
    import csv

    _, procs = ros
    procs.start("cmaml_ros.sim_node", *SIM)
    args = ("-p", "updates:=3", "-p", "steps_per_update:=400", "-p", "timeout_s:=10.0")
    learner = _learner(procs, "['']", tmp_path / "ft", *args)
    rows = tmp_path / "ft" / "updates.csv"
    assert wait_until(lambda: rows.exists() and len(rows.read_text().splitlines()) >= 2, 120)
    learner.kill()
    learner.wait()
    done = [int(r["update"]) for r in csv.DictReader(rows.open())]
    again = _learner(procs, "['']", tmp_path / "ft", *args, "-p", "resume:=true")
    assert again.wait(timeout=180) == 0
    log = procs.output(again)
    assert (
        f"resumed from {tmp_path / 'ft' / 'checkpoint.json'} at update {done[-1]}" in log
        or "resumed from" in log
    )
    updates = [int(r["update"]) for r in csv.DictReader(rows.open())]
    assert updates[-1] == 3 and updates[: len(done)] == done


def test_the_learner_refuses_a_bad_init_and_an_unasked_resume_in_one_line(ros, tmp_path):
    """Both before any sim is waited for (none runs here): exit 2, one line, no traceback."""
    _, procs = ros
    bad = _learner(procs, "['']", tmp_path / "ft", "-p", "init:=/nonexistent")
    assert bad.wait(timeout=60) == 2
    log = procs.output(bad)
    assert "error: init:=/nonexistent does not load" in log and "Traceback" not in log
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "checkpoint.json").write_text("{}")  # an earlier run's
    again = _learner(procs, "['']", tmp_path / "old", "-p", "init:=/nonexistent")
    assert again.wait(timeout=60) == 2
    log = procs.output(again)
    assert "holds the checkpoint of an earlier run; pass resume:=true" in log
    assert "resumed" not in log and "Traceback" not in log
    # With trusted keys, an init no trusted key signed (the shipped model, not this key's).
    from cmaml_ros.models import SHIPPED
    from cmaml_ros.signing import new_keypair

    _, pub = new_keypair(tmp_path / "ours")
    untrusted = _learner(
        procs, "['']", tmp_path / "ft2", "-p", f"init:={SHIPPED}", "-p", f"trusted_keys:={pub}"
    )
    assert untrusted.wait(timeout=60) == 2
    log = procs.output(untrusted)
    assert "does not load" in log and "which is not trusted" in log and "Traceback" not in log
    # Deploying is the deploy node's; with autostart a policy that does not load ends it.
    moved = _learner(procs, "['']", tmp_path / "ft3", "-p", "mode:=deploy")
    assert moved.wait(timeout=60) == 2 and "python -m cmaml_ros.deploy_node" in procs.output(moved)
    dead = procs.start(
        "cmaml_ros.deploy_node", "--ros-args", "-p", "policy:=/nonexistent", "-p", "autostart:=true"
    )  # fmt: skip
    assert dead.wait(timeout=60) == 2
    log = procs.output(dead)
    assert "cannot deploy policy '/nonexistent'" in log and "autostart: configure failed" in log
    assert "Traceback" not in log


@pytest.mark.e2e
def test_finetune_publishes_signed_policies_that_a_deploy_node_loads_and_it_refuses_the_rest(
    ros, tmp_path
):
    """The learner fine-tunes the shipped meta-policy by the protocol's rule and signs what it
    publishes; a deployer trusting its key loads those and refuses a forged one (another
    key), a replayed one (an earlier message again), a bit-flipped one and one for another
    observation size, keeping the last trusted policy. (Without trusted keys the deployer
    loads any valid message by the same code: test_signing.py.)"""
    import rclpy
    from std_msgs.msg import UInt8MultiArray

    from cmaml_ros.models import RELEASE_KEYS
    from cmaml_ros.models import SHIPPED as MODEL
    from cmaml_ros.msgs_py.policy_msg import encode
    from cmaml_ros.rl.nets import GaussianPolicy
    from cmaml_ros.ros.session import Inbox
    from cmaml_ros.signing import load_signing_key, new_keypair

    _, procs = ros
    key, learner_pub = new_keypair(tmp_path / "learner")
    pub_file = tmp_path / "trusted.pub"  # the learner's key, and the release key of its init
    pub_file.write_text(learner_pub.read_text() + RELEASE_KEYS.read_text())
    stranger, _ = new_keypair(tmp_path / "stranger")
    procs.start("cmaml_ros.sim_node", "--ros-args", "-r", "__ns:=/a", *SIM[1:])
    procs.start("cmaml_ros.sim_node", "--ros-args", "-r", "__ns:=/b", *SIM[1:])
    deploy = procs.start(
        "cmaml_ros.deploy_node", "--ros-args", "-r", "__node:=deployer", "-r", "__ns:=/b",
        "-r", "policy:=/policy", "-p", f"policy:={MODEL}", "-p", "autostart:=true",
        "-p", f"trusted_keys:={pub_file}",
    )  # fmt: skip
    procs.wait_ready(deploy)
    with session():
        node = rclpy.create_node("policy_tap")
        inbox = Inbox(node)  # every policy the learner publishes, from the first
        inbox.subscribe("p", UInt8MultiArray, "/" + C.POLICY, C.LATCHED_QOS)
        ft = _learner(
            procs, "['/a']", tmp_path / "ft", "-p", "updates:=2", "-p", "steps_per_update:=300",
            "-p", "timeout_s:=20.0", "-p", f"init:={MODEL}", "-p", f"signing_key:={key}",
            "-p", "finetune_profile:=safe-quick",
        )  # fmt: skip
        seen = []
        assert wait_until(
            lambda: bool(seen.extend(m for _k, m in inbox.poll())) or len(seen) >= 3, 180
        )
        assert ft.wait(timeout=180) == 0
        assert "initialised from cmaml-trpo-lag" in procs.output(ft)
        out = procs.outputs[deploy.pid]
        assert out.wait_for("loaded policy update 2", 60), procs.output(deploy)[-2000:]
        pub = node.create_publisher(UInt8MultiArray, "/" + C.POLICY, C.LATCHED_QOS)
        assert wait_until(lambda: pub.get_subscription_count() >= 1, 60)
        flipped = UInt8MultiArray()
        data = bytearray(seen[-1].data)
        data[-5] ^= 0x01
        flipped.data = bytes(data)
        bad = {
            "not trusted": encode(GaussianPolicy(60, 2), 9, signer=load_signing_key(stranger)),
            "replayed": seen[0],
            "SHA-256 mismatch": flipped,
            "this node needs 60/2": encode(GaussianPolicy(48, 2), 10, signer=load_signing_key(key)),
        }
        for why, msg in bad.items():
            pub.publish(msg)
            assert wait_until(lambda why=why: why in procs.output(deploy), 60), why
        node.destroy_node()
    procs.stop(deploy)
    log = procs.output(deploy)
    assert "loaded policy update 9" not in log and "(4 refused so far)" in log  # every one
    assert "loaded policy update 10" not in log and deploy.returncode == 0
    # A learner given a profile that does not exist: one clear line, a non-zero exit
    bad = _learner(procs, "['/a']", tmp_path / "bad", "-p", "finetune_profile:=nope")
    assert bad.wait(timeout=180) != 0
    assert "finetune_profile: unknown profile 'nope'" in procs.output(bad)
