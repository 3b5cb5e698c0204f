"""Experience bags: crash-safe recording, split / zstd, recovery and repair, and the dataset
reader (episodes equal to what the learner saw). Real sim / recorder processes in their own
ROS domain, real MCAP files; every process is ended and every wait has a timeout."""

from __future__ import annotations

import array
import math
import os
import shutil
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
from rosproc import session, wait_recorded, wait_recorder_matched, wait_until

from cmaml_ros.bags.dataset import (
    Episode,
    iter_episodes,
    parse_joint_state,
    parse_twist_stamped,
    transitions,
)
from cmaml_ros.bags.info import BagError, BagRecoveryWarning, bag_info
from cmaml_ros.bags.mcap_io import BagWriter, iter_messages
from cmaml_ros.bags.repair import repair_bag
from cmaml_ros.env import task_suite
from cmaml_ros.msgs_py import contract as C

TASK = task_suite("env2").seeds[0]
SIM = ["--ros-args", "-p", "suite:=env2", "-p", f"task:={TASK}", "-p", "mode:=lockstep"]
HOT = "topics:=['/step','/cmd_vel']"
JS, TW = "sensor_msgs/msg/JointState", "geometry_msgs/msg/TwistStamped"


def _env():
    from cmaml_ros.learner.vector_env import RosVectorEnv

    return RosVectorEnv([""], suite="env2", timeout_s=20.0, node_name="bag_test_env")


def _recorder(procs, out, *params):
    return procs.start(
        "cmaml_ros.bags.recorder",
        "--ros-args",
        "-p",
        f"out:={out}",
        "-p",
        "discover_s:=0.3",
        *[a for p in params for a in ("-p", p)],
    )


def _drive(env, actions):
    """Step with fixed actions; the arrays the learner saw (next_obs = the final obs at an end;
    observations as its networks take them, float32; the env's are float64)."""
    obs, _ = env.reset()
    ref = {k: [] for k in ("obs", "action", "reward", "cost", "terminated", "truncated")}
    ref["next_obs"] = []
    for a in actions:
        o2, r, term, trunc, info = env.step(a[None])
        done = bool(term[0] or trunc[0])
        ref["obs"].append(obs[0])
        ref["action"].append(a)
        ref["reward"].append(r[0])
        ref["cost"].append(info["cost"][0])
        ref["terminated"].append(term[0])
        ref["truncated"].append(trunc[0])
        ref["next_obs"].append(info["final_obs"][0] if done else o2[0])
        obs = o2
    out = {k: np.array(v) for k, v in ref.items()}
    out["obs"], out["next_obs"] = out["obs"].astype(np.float32), out["next_obs"].astype(np.float32)
    return out


def test_dataset_from_a_recorded_run_equals_what_the_learner_saw(ros, tmp_path):
    _, procs = ros
    # The sim publishes its start-up frame before its readiness line; a recorder started
    # after that line cannot receive it (volatile), so the frames recorded are ours alone.
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    bag = tmp_path / "bag"
    # Split files mid-episode, by size (a duration in receive time depends on the machine's
    # speed: idle, the whole run fits in 1 s; the duration split is tested with BagWriter).
    rec = _recorder(procs, bag, HOT, "max_bag_size:=400000")
    actions = np.random.default_rng(3).uniform(-1.2, 1.2, (1060, 2))  # crosses an episode end
    with session():
        env = _env()
        wait_recorder_matched(env)
        ref = _drive(env, actions)
        # reset, steps, the next first frame: stop the recorder once it has them all
        wait_recorded(env.node, {"/cmd_vel": 1060, "/step": 1 + 1060 + 1})
        env.close()
    assert procs.stop(rec) == 0, "SIGINT closes the bag cleanly"
    assert ref["truncated"].sum() == 1 and ref["truncated"][999], "one 1000-step episode ended"
    assert len(list(bag.glob("*.mcap"))) >= 2, "split by size"

    eps = list(iter_episodes(bag, complete_only=False))
    assert [len(e) for e in eps] == [1000, 60] and [e.complete for e in eps] == [True, False]
    assert all(isinstance(e, Episode) and e.task == TASK and e.namespace == "" for e in eps)
    assert eps[1].episode == eps[0].episode + 1
    for k, want in ref.items():
        got = np.concatenate([getattr(e, k) for e in eps])
        assert got.dtype == want.dtype and np.array_equal(got, want), k
    assert eps[0].obs.dtype == np.float32 and eps[0].obs.shape == (1000, 60)
    assert np.all(np.diff(np.concatenate([e.stamps for e in eps])) > 0)

    complete = list(iter_episodes(bag))  # complete_only by default
    assert len(complete) == 1 and len(complete[0]) == 1000
    tr = transitions(bag, namespace="/")
    assert set(tr) >= {"obs", "action", "reward", "cost", "next_obs", "episode", "task"}
    assert np.array_equal(tr["action"], ref["action"][:1000])
    assert np.array_equal(tr["next_obs"], ref["next_obs"][:1000])
    assert len(transitions(bag, namespace="/robot9")["reward"]) == 0

    info = bag_info(bag)
    assert info["complete"] and info["topics"]["/cmd_vel"]["count"] == 1060
    # lockstep as fast as it goes, recorded whole: no frame missing, nothing lost per DDS
    assert (
        info["topics"]["/step"]["missing_frames"] == 0 and "dds_lost" not in info["topics"]["/step"]
    )
    assert info["topics"]["/step"]["count"] == 1 + 1060 + 1  # reset, steps, the next first frame
    assert info["episodes"] == 2 and info["tasks"] == [TASK]


def test_a_sigkilled_recorder_loses_only_its_last_interval_and_is_repaired(ros, tmp_path):
    from mcap.reader import make_reader
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    _, procs = ros
    # The sim publishes its start-up frame before its readiness line; a recorder started
    # after that line cannot receive it (volatile), so the frames recorded are ours alone.
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    bag = tmp_path / "bag"
    rec = _recorder(procs, bag, HOT, "flush_s:=0.3")
    with session():
        env = _env()
        wait_recorder_matched(env)
        _drive(env, np.random.default_rng(4).uniform(-1, 1, (150, 2)))
        # Kill once the recorder says all of it is flushed (reset + 150 frames, 150 commands).
        status = wait_recorded(env.node, {"/cmd_vel": 150, "/step": 151}, key="flushed")
        rec.kill()  # SIGKILL in the middle of the run
        rec.wait(timeout=30)
        for a in np.random.default_rng(5).uniform(-1, 1, (50, 1, 2)):
            env.step(a)  # the run goes on, unrecorded
        env.close()
    assert not (bag / "metadata.yaml").exists()
    flushed = {t: v["flushed"] for t, v in status.items()}
    assert flushed["/cmd_vel"] == 150 and flushed["/step"] in (151, 152), status
    assert all(v["received"] == v["flushed"] for v in status.values()), "nothing was in flight"
    n = sum(flushed.values())

    # The invariant: every message flushed before the kill is recovered, nothing else.
    with pytest.warns(BagRecoveryWarning, match=rf"recovered {n} messages.*tail.*lost"):
        info = bag_info(bag)
    assert not info["complete"] and info["recovered"]
    assert {t: v["count"] for t, v in info["topics"].items()} == flushed
    with pytest.warns(BagRecoveryWarning):
        eps = list(iter_episodes(bag, complete_only=False))
    assert [len(e) for e in eps if len(e)] == [150] and not eps[-1].complete

    r = subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", "bag", "repair", str(bag)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert f"recovered {n} messages" in r.stdout and "metadata.yaml" in r.stdout
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a repaired bag reads without any warning
        assert bag_info(bag)["complete"]
        assert [len(e) for e in iter_episodes(bag, complete_only=False) if len(e)] == [150]
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert reader.message_count == n
        assert sum(1 for _ in reader.messages()) == n
        assert {c.topic for c in reader.connections} == {"/step", "/cmd_vel"}
    (f,) = bag.glob("*.mcap")
    with f.open("rb") as fh:
        mr = make_reader(fh)
        assert mr.get_summary().statistics.message_count == n
        assert sum(1 for _ in mr.iter_messages()) == n


def _same(a, b) -> bool:
    """An rclpy message equals a rosbags-deserialized one, field by field."""
    if hasattr(a, "get_fields_and_field_types"):
        return all(_same(getattr(a, f), getattr(b, f)) for f in a.get_fields_and_field_types())
    if isinstance(a, list | tuple) and a and hasattr(a[0], "get_fields_and_field_types"):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, list | tuple | array.array | np.ndarray):
        x, y = np.asarray(a), np.asarray(b)
        if x.dtype.kind in "fc":
            return x.shape == y.shape and np.array_equal(x, y, equal_nan=True)
        return x.shape == y.shape and bool(np.all(x == y))
    if isinstance(a, bytes):  # rclpy's `byte` fields; rosbags gives ints
        return list(a) == np.atleast_1d(b).tolist()
    if isinstance(a, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def test_every_recorded_type_round_trips_split_and_zstd(ros, tmp_path):
    import rclpy
    from mcap.reader import make_reader
    from rclpy.qos import QoSProfile
    from rclpy.serialization import deserialize_message
    from rosbags.highlevel import AnyReader
    from rosbags.interfaces import QosReliability
    from rosbags.typesys import Stores, get_typestore

    from cmaml_ros.ros.calls import message_class
    from cmaml_ros.ros.session import Inbox
    from cmaml_ros.sim.node import MSG_TYPES

    _, procs = ros
    # The sim publishes its start-up frame before its readiness line; a recorder started
    # after that line cannot receive it (volatile), so the frames recorded are ours alone.
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    bag = tmp_path / "bag"
    rec = _recorder(
        procs, bag, "compression:=zstd", "max_bag_size:=25000", "chunk_size:=8000", "flush_s:=0.2"
    )
    topics = {"/" + t: typ for t, typ in MSG_TYPES.items()}
    topics.update({C.CLOCK: message_class("rosgraph_msgs/msg/Clock")})
    topics["/" + C.EPISODE] = message_class("diagnostic_msgs/msg/DiagnosticArray")
    topics["/" + C.CMD_VEL] = message_class("geometry_msgs/msg/TwistStamped")
    seen: dict[str, list] = {t: [] for t in topics}
    with session():
        watcher = rclpy.create_node("bag_watcher")
        inbox = Inbox(watcher)
        for t, typ in topics.items():
            inbox.subscribe(t, typ, t, QoSProfile(depth=1000))
        env = _env()
        wait_recorder_matched(env, [t for t in topics if t != "/" + C.CMD_VEL])

        def drain():
            for t, m in inbox.poll():
                seen[t].append(m)
            return seen

        # The sim publishes a semantic topic once it has seen a listener (it looks every
        # 0.5 s): step until every per-frame topic flows, then drive what is compared.
        rng = np.random.default_rng(6)
        env.reset()
        frames = 1
        per_frame = [t for t in topics if t not in ("/" + C.EPISODE, "/" + C.CMD_VEL)]
        while not all(drain()[t] for t in per_frame):
            assert frames < 5000, {t: len(v) for t, v in seen.items()}
            env.step(rng.uniform(-1, 1, (1, 2)))
            frames += 1
        _drive(env, rng.uniform(-1, 1, (40, 2)))
        frames += 41
        # Until the watcher has every frame, and the recorder every command and frame (both
        # matched before the first); the other topics: as many as the watcher, less a head.
        assert wait_until(lambda: len(drain()["/step"]) >= frames, 60)
        status = wait_recorded(env.node, {"/step": frames, "/cmd_vel": frames - 2})
        assert status["/cmd_vel"]["received"] == frames - 2, status  # one command per step
        wait_recorded(env.node, {t: len(drain()[t]) - 2 for t in per_frame})
        drain()
        env.close()
        watcher.destroy_node()
    assert procs.stop(rec) == 0
    files = sorted(bag.glob("*.mcap"))
    assert len(files) >= 3, "split by size"

    ts = get_typestore(Stores.ROS2_JAZZY)
    recorded: dict[str, list] = {}
    in_order = []
    with AnyReader([bag], default_typestore=ts) as reader:
        assert {c.topic for c in reader.connections} >= set(topics)
        step_conn = next(c for c in reader.connections if c.topic == "/step")
        assert step_conn.ext.offered_qos_profiles[0].reliability == QosReliability.RELIABLE
        last = 0
        for conn, t, raw in reader.messages():
            assert t >= last
            last = t
            recorded.setdefault(conn.topic, []).append((conn.msgtype, raw))
            in_order.append((conn.topic, raw))
        assert sum(map(len, recorded.values())) == reader.message_count
        for topic, msgs in seen.items():
            assert len(msgs) >= (1 if topic == "/" + C.EPISODE else 40), topic
            # Under load the recorder's reader can match a moment after the watcher's: it may
            # miss the first message or two of a topic, never one later (a contiguous tail).
            missed = len(msgs) - len(recorded[topic])
            assert 0 <= missed <= 2, (topic, missed)
            for m, (msgtype, raw) in zip(msgs[missed:], recorded[topic], strict=True):
                # raw bytes as published (DDS leaves CDR padding bytes unset, so they are not
                # compared): rclpy and rosbags read back what the watcher received
                assert deserialize_message(raw, type(m)) == m, topic
                assert _same(m, reader.deserialize(raw, msgtype)), topic
                if msgtype == JS:
                    fast = parse_joint_state(raw)
                    assert list(fast.name) == list(m.name)
                    assert np.array_equal(fast.position, np.asarray(m.position))
                elif msgtype == TW:
                    stamp, a = parse_twist_stamped(raw)
                    assert a.tolist() == [m.twist.linear.x, m.twist.angular.z]
                    assert stamp == m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    total = 0
    for f in files:
        with f.open("rb") as fh:
            summary = make_reader(fh).get_summary()
            assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)
            total += summary.statistics.message_count
    assert total == sum(map(len, recorded.values()))
    mine = [(c.topic, raw) for c, _t, _p, raw in iter_messages(bag)]
    assert mine == in_order, "our reader: the same messages in the same order"


# --- no processes: synthetic runs -----------------------------------------------------------
def _step_raw(k: int, episode: int, stamp: int, end: bool, obs_seed: int) -> bytes:
    from rclpy.serialization import serialize_message

    from cmaml_ros.msgs_py.convert import Frame, step_message, to_time

    rng = np.random.default_rng(obs_seed)
    cost = dict.fromkeys(C.COST_FIELDS, 0.0) | {"cost": float(k % 2)}
    f = Frame(
        rng.normal(size=60), 0.1 * k, cost, False, end, k, episode, 7, False, (0, 0, 0), (0, 0, 0)
    )
    return serialize_message(step_message(f, to_time(stamp)))


def _cmd_raw(stamp: int, a) -> bytes:
    from rclpy.serialization import serialize_message

    from cmaml_ros.msgs_py.convert import command_message

    return serialize_message(command_message(stamp, np.asarray(a)))


def _episodes_written(tmp_path, name, specs, **kw):
    bag = tmp_path / name
    w = BagWriter(bag, **kw)
    for ns, lengths, t0 in specs:
        _simple_run(w, ns, lengths, t0)
    w.close()
    return bag


def _simple_run(w: BagWriter, ns: str, lengths, t0: int) -> None:
    """Episodes (truncated at the end of each) as a sim and learner would publish them; every
    third command is logged only after the frame it caused (a recorder's take order)."""
    step = w.add_topic(f"{ns}/step", JS, [])
    cmd = w.add_topic(f"{ns}/cmd_vel", TW, [])
    t, frame, late = t0, 0, None
    for ep, n in enumerate(lengths):
        for k in range(n + 1):
            stamp = frame * 20_000_000
            frame += 1
            w.write(step, t, _step_raw(k, ep, stamp, k == n, frame))
            t += 1000
            if late is not None:
                w.write(cmd, t, late)
                t += 1000
                late = None
            if k < n:
                raw = _cmd_raw(stamp, [k / 10, -ep])
                if k % 3 == 1:
                    late = raw
                else:
                    w.write(cmd, t, raw)
                    t += 1000


def test_episodes_stream_across_split_files_bags_and_namespaces(tmp_path):
    one = _episodes_written(tmp_path, "one", [("", [5, 7, 3], 10_000)], max_bag_size=3000)
    assert len(list(one.glob("*.mcap"))) >= 3
    eps = list(iter_episodes(one))
    assert [len(e) for e in eps] == [5, 7, 3] and all(e.complete for e in eps)
    e = eps[1]
    assert np.array_equal(e.action[:, 0], np.arange(7) / 10) and np.all(e.action[:, 1] == -1)
    assert np.array_equal(e.reward, 0.1 * np.arange(1, 8)) and e.truncated.tolist() == [0] * 6 + [1]
    assert np.array_equal(e.obs[1:], e.next_obs[:-1]) and e.task == 7
    # two bags recorded at the same time, one robot each: merged in log-time order
    a = _episodes_written(tmp_path, "a", [("/r1", [4, 4], 10_000)], compression="zstd")
    b = _episodes_written(tmp_path, "b", [("/r2", [6], 10_500)])
    both = list(iter_episodes([a, b]))
    assert sorted((e.namespace, len(e)) for e in both) == [("/r1", 4), ("/r1", 4), ("/r2", 6)]
    assert [len(e) for e in iter_episodes([a, b], namespace="r2")] == [6]
    tr = transitions([a, b])
    assert len(tr["reward"]) == 14 and tr["obs"].shape == (14, 60)


def test_writer_flushes_chunks_regularly_and_a_killed_file_is_recovered(tmp_path):
    bag = tmp_path / "bag"
    w = BagWriter(bag, flush_s=0.05, max_bag_duration_s=0.5)
    tid = w.add_topic("/step", JS, [])
    t0 = time.time_ns()
    for i in range(28):
        w.write(tid, t0 + i * 100_000_000, _step_raw(i, 0, i, False, i))  # 10 Hz log time
    w.tick(now=time.monotonic() + 1.0)  # past flush_s: messages 25..27 of file 5 are on disk
    w.write(tid, t0 + 28 * 100_000_000, _step_raw(28, 0, 28, False, 28))  # not flushed yet
    crashed = tmp_path / "crashed"
    shutil.copytree(bag, crashed)  # the directory as a SIGKILL would leave it
    w.close()
    files = sorted(crashed.glob("*.mcap"))
    assert len(files) == 6 and not (crashed / "metadata.yaml").exists()
    with pytest.warns(BagRecoveryWarning, match="bag_5.mcap.*recovered 3 messages"):
        msgs = list(iter_messages(crashed))
    assert len(msgs) == 28, "everything but the unflushed last message"
    assert [t for _c, t, _p, _r in msgs] == sorted(t for _c, t, _p, _r in msgs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert len(list(iter_messages(bag))) == 29
    assert bag_info(bag)["files"] == 6


def test_foreign_or_corrupt_inputs_give_a_clear_bag_error(tmp_path):
    from mcap.writer import Writer

    cases = {}
    (tmp_path / "empty").mkdir()
    cases["empty"] = (tmp_path / "empty", "no metadata.yaml and no .mcap")
    rnd = tmp_path / "random"
    rnd.mkdir()
    (rnd / "random_0.mcap").write_bytes(os.urandom(4096))
    cases["random"] = (rnd, "not an MCAP file")
    text = tmp_path / "notes.txt"
    text.write_text("hello\n" * 100)
    cases["text"] = (text, "not an MCAP file")
    yml = tmp_path / "badyaml"
    yml.mkdir()
    (yml / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    cases["yaml"] = (yml, "cannot open")
    missing = tmp_path / "missing"
    missing.mkdir()
    (missing / "metadata.yaml").write_text(
        "rosbag2_bagfile_information: {version: 9, storage_identifier: mcap,"
        " relative_file_paths: [gone.mcap]}\n"
    )
    cases["missing"] = (missing, "missing")
    foreign = tmp_path / "foreign.mcap"
    with foreign.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        w.finish()
    cases["foreign"] = (foreign, "profile")
    cases["none"] = (tmp_path / "nope", "does not exist")
    for path, match in cases.values():
        with pytest.raises(BagError, match=match):
            bag_info(path)
        with pytest.raises(BagError, match=match):
            list(iter_episodes(path))
        if not path.is_file():
            with pytest.raises(BagError, match=match):
                repair_bag(path)
    r = subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", "bag", "info", str(rnd)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode != 0 and "not an MCAP file" in r.stderr and "Traceback" not in r.stderr


def test_bag_info_counts_frames_missing_from_a_step_stream_and_dds_losses(tmp_path):
    from cmaml_ros.bags.info import format_info

    bag = tmp_path / "bag"
    w = BagWriter(bag)
    tid = w.add_topic("/step", JS, [])
    t0 = 1_000_000_000
    frames = [(0, k) for k in range(10) if k not in (3, 4)] + [(1, k) for k in range(2, 5)]
    for i, (ep, k) in enumerate(frames):  # episode 0 lacks frames 3, 4; episode 1 starts at 2
        w.write(tid, t0 + i, _step_raw(k, ep, t0 + i, False, i))
    w.custom_data["dds_lost:/step"] = "3"  # as the recorder writes what DDS reported
    w.close()
    info = bag_info(bag)
    assert info["topics"]["/step"]["missing_frames"] == 4
    assert info["topics"]["/step"]["dds_lost"] == 3
    assert "4 frames missing, 3 lost (DDS)" in format_info(info)


def test_a_command_logged_many_frames_after_its_frame_is_not_lost():
    """The recorder drains one topic's queue, then the next: a command can be logged after
    several frames of the next episode. The episode waits for a command newer than its
    frames (one learner's commands arrive in order), so it stays complete."""
    from cmaml_ros.bags.dataset import _Namespace
    from cmaml_ros.msgs_py.convert import OBS_DIM

    ns = _Namespace("", complete_only=True)
    obs, cost = np.zeros(OBS_DIM, np.float32), {"cost": 0.0}

    def frame(ep, k, stamp, trunc=False):
        step = {"episode": ep, "episode_step": k, "task": 1, "reward": 0.1,
                "terminated": 0.0, "truncated": 1.0 if trunc else 0.0}  # fmt: skip
        return ns.frame(obs, step, cost, stamp)

    out = []
    for k in range(4):  # episode 0: frames 0..3, truncated at 3; commands for 0, 1 in time
        out += frame(0, k, 10 + k, trunc=k == 3)
        if k < 2:
            ns.command(10 + k, np.array([0.5, 0.5]))
    for k in range(8):  # episode 1: 8 frames before the late command for frame 2 comes
        out += frame(1, k, 20 + k)
    assert out == [], "episode 0 must wait for its last command"
    ns.command(12, np.array([0.5, 0.5]))
    ns.command(20, np.array([0.5, 0.5]))  # (newer than every frame of episode 0)
    out += frame(1, 8, 28)
    assert len(out) == 1 and out[0].complete and len(out[0]) == 3
