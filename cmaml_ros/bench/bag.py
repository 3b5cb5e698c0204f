"""`cmaml-ros bench bag`: bag write / read throughput and what recording costs the lockstep loop.

- write_msgs_per_s: `mcap_io.BagWriter` writing real serialized sim messages (the `step`
  JointState and the three lidar LaserScans of env2 frames, 1 : 3), crash-safe settings
  (chunks closed and flushed every 0.5 s or 1 MiB), file closed and metadata.yaml written
  inside the timing; also with zstd and lz4 chunks, interleaved with the plain writes in 3
  rounds (medians), each codec's size and write rate as a ratio to no compression.
- read_msgs_per_s: `mcap_io.iter_messages` over that bag (raw bytes, every message).
- loop_slowdown: a lockstep `sim_node` driven by `RosVectorEnv` from this process, phases of
  `loop_s` seconds without a recorder and with a recorder process recording every topic
  (`--all`), interleaved (off, all, hot, off, all, hot, ...) in one run against the same sim;
  (mean rate without - mean rate with) / mean rate without. `hot` records only `/step` and
  `/cmd_vel` (the learner's hot path): a detail key, it separates the recorder's own cost from
  the sim publishing every topic once someone subscribes to them. Each recorded phase also
  reports the frames missing from its `/step` stream and the samples DDS reported lost.
- replay_slow_reader: `bag play --as-fast-as-possible` of 100,000 messages into a KEEP_ALL
  Python reader slower than the player: messages lost (0 expected) and in order.

Imports inside the functions, on purpose: `cmaml-ros bench` loads a benchmark's stack (rclpy,
the nodes' parts) only when that benchmark runs.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from cmaml_ros.ros.procs import ros_env_vars as _env
from cmaml_ros.ros.procs import stop


def sim_messages(frames: int = 200) -> list[tuple[str, str, bytes]]:
    """(topic, type, CDR bytes) of real env2 frames: step + 3 lidar scans per frame."""
    from rclpy.serialization import serialize_message

    from cmaml_ros.env import PointGoalEnv, task_suite
    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.msgs_py.convert import Frame, frame_messages

    env = PointGoalEnv("env2")
    obs, _ = env.reset(seed=0, options={"task": task_suite("env2").heldout[0]})
    rng = np.random.default_rng(0)
    topics = (C.STEP, *C.LIDAR_TOPICS)
    types = {C.STEP: "sensor_msgs/msg/JointState"} | dict.fromkeys(
        C.LIDAR_TOPICS, "sensor_msgs/msg/LaserScan"
    )
    out = []
    for k in range(frames):
        obs, reward, term, trunc, info = env.step(rng.uniform(-1, 1, 2))
        if term or trunc:  # a new episode (1,000 steps each)
            obs, _ = env.reset(seed=k, options={"task": env.task})
        f = Frame(
            obs,
            reward,
            {c: float(info[c]) for c in C.COST_FIELDS},
            term,
            trunc,
            k + 1,
            0,
            env.task,
            bool(info["goal_met"]),
            tuple(float(v) for v in env.world.robot_pose[0]),
            tuple(float(v) for v in env.world.qvel[0, 0:3]),
        )
        for topic, msg in frame_messages(f, (k + 1) * 20_000_000, topics=topics).items():
            out.append(("/" + topic, types[topic], serialize_message(msg)))
    env.close()
    return out


def _write(bag: Path, msgs, n: int, compression: str = "") -> tuple[float, int]:
    from cmaml_ros.bags.mcap_io import BagWriter

    t0 = time.perf_counter()
    w = BagWriter(bag, compression=compression)
    ids = {}
    for topic, typ, _raw in msgs:
        if topic not in ids:
            ids[topic] = w.add_topic(topic, typ, [])
    m = len(msgs)
    t = time.time_ns()
    write, tick = w.write, w.tick
    for i in range(n):
        topic, _typ, raw = msgs[i % m]
        write(ids[topic], t + i * 5000, raw)
        if not i & 255:
            tick()
    w.close()
    return n / (time.perf_counter() - t0), sum(f.stat().st_size for f in bag.iterdir())


def _read(bag: Path) -> tuple[float, int]:
    from cmaml_ros.bags.mcap_io import iter_messages

    t0 = time.perf_counter()
    n = 0
    for _ in iter_messages(bag):
        n += 1
    return n / (time.perf_counter() - t0), n


def _stop(p: subprocess.Popen) -> int:
    return stop(p, grace_s=10.0)


PHASES = {"off": None, "all": [], "hot": ["topics:=['/step','/cmd_vel']"], "sink": ["sink"]}


def sink_main() -> int:
    """The `sink` phase's process: subscribes to every sim topic as the recorder does (raw,
    reliable, depth 1000, the same batching) and drops what it takes. The lockstep loop then
    pays what any subscriber to every topic costs (the sim builds and publishes them all),
    without our writer."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.msgs_py.convert import FRAME_TOPIC_TYPES as MSG_TYPES
    from cmaml_ros.ros.session import STOP, close_node, ros_session

    types = {"/" + t: typ for t, typ in MSG_TYPES.items()}
    types |= {C.CLOCK: Clock, "/" + C.EPISODE: DiagnosticArray, "/" + C.SIM_STATS: DiagnosticArray}
    types["/" + C.CMD_VEL] = TwistStamped
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    with ros_session([]):
        node = rclpy.create_node("bag_sink")
        subs = [
            node.create_subscription(t, name, lambda _m: None, qos, raw=True)
            for name, t in types.items()
        ]
        ws = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, node.context.handle)
        by_ptr = {s.handle.pointer: s for s in subs}
        while not STOP.requested:
            ws.clear_entities()
            for s in subs:
                ws.add_subscription(s.handle)
            ws.wait(50_000_000)
            for ptr in ws.get_ready_entities("subscription"):
                s = by_ptr[ptr]
                while s.handle.take_message(s.msg_type, True) is not None:
                    pass
            time.sleep(0.01)
        close_node(node)
    return 0


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process so far (Linux /proc)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def loop_rates(
    loop_s: float = 5.0, rounds: int = 2, tmp: Path | None = None, phases: dict | None = None
) -> dict:
    """Lockstep steps/s without a recorder (`off`), with one recording every topic (`all`),
    and with one recording /step + /cmd_vel (`hot`), interleaved `rounds` times against one
    sim; `phases` maps a name to the recorder's extra parameters (None: no recorder)."""
    phases = PHASES if phases is None else phases
    from cmaml_ros.bags.info import bag_info
    from cmaml_ros.env import task_suite
    from cmaml_ros.learner.vector_env import RosVectorEnv
    from cmaml_ros.ros.session import ros_session

    domain = 140 + os.getpid() % 40
    os.environ.update(_env(domain))
    task = task_suite("env2").heldout[0]
    params = ["suite:=env2", f"task:={task}", "mode:=lockstep"]
    sim = subprocess.Popen(
        [sys.executable, "-m", "cmaml_ros.sim_node", "--ros-args"]
        + [a for p in params for a in ("-p", p)],
        env=_env(domain),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    rates: dict[str, list[float]] = {k: [] for k in phases}
    recorded: dict[str, list] = {k: [] for k, v in phases.items() if v is not None}
    rng = np.random.default_rng(0)
    tmp = Path(tmp or tempfile.mkdtemp(prefix="bench_bag_"))
    rec = None
    try:
        with ros_session([]):
            env = RosVectorEnv([""], suite="env2", timeout_s=20.0, node_name="bench_bag_env")
            env.reset()
            for _ in range(200):
                env.step(rng.uniform(-1, 1, (1, 2)))
            for r in range(rounds):
                for phase, extra in phases.items():
                    bag = tmp / f"{phase}{r}"
                    hot = any(x.startswith("topics:=") for x in extra or [])
                    if extra is not None:
                        # The readers there before this recorder (the env reads step_batch,
                        # not step, since it reads the sims' rows): wait for one more of each.
                        base = (
                            env.node.count_subscribers("/step"),
                            env.cmd_pubs[0].get_subscription_count(),
                            env.node.count_subscribers("/lidar/goal"),
                        )
                        args = ["-p", f"out:={bag}", "-p", "discover_s:=0.3"]
                        args += [a for x in extra for a in ("-p", x)]
                        cmd = ["cmaml_ros.bags.recorder", "--ros-args", *args]
                        if extra == ["sink"]:
                            cmd = ["cmaml_ros.bench.bag", "--sink"]
                        rec = subprocess.Popen(
                            [sys.executable, "-m", *cmd],
                            env=_env(domain),
                            stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL,
                        )
                        end = time.monotonic() + 30
                        while not (
                            env.node.count_subscribers("/step") > base[0]
                            and env.cmd_pubs[0].get_subscription_count() > base[1]
                            and (hot or env.node.count_subscribers("/lidar/goal") > base[2])
                        ):
                            if time.monotonic() > end or rec.poll() is not None:
                                raise RuntimeError("the recorder did not subscribe within 30 s")
                            env.step(rng.uniform(-1, 1, (1, 2)))
                        t_settle = time.monotonic() + 1.0  # the sim refreshes listeners at 2 Hz
                        while time.monotonic() < t_settle:
                            env.step(rng.uniform(-1, 1, (1, 2)))
                    n = 0
                    cpu0 = _cpu_s(rec.pid) if rec is not None else 0.0
                    t0 = time.perf_counter()
                    t_end = t0 + loop_s
                    while time.perf_counter() < t_end:
                        env.step(rng.uniform(-1, 1, (1, 2)))
                        n += 1
                    wall = time.perf_counter() - t0
                    rates[phase].append(n / wall)
                    if rec is not None:
                        cpu = (_cpu_s(rec.pid) - cpu0) / wall
                        code = _stop(rec)
                        rec = None
                        got = {"exit": code, "cpu_per_s": round(cpu, 3)}
                        if bag.exists():
                            info = bag_info(bag)
                            got["messages"] = info["messages"]
                            # lockstep at full speed: frames the recorder never got
                            step = info["topics"].get("/step", {})
                            got["missing_frames"] = step.get("missing_frames", 0)
                            got["dds_lost"] = sum(
                                t.get("dds_lost", 0) for t in info["topics"].values()
                            )
                        recorded[phase].append(got)
            env.close()
    finally:
        if rec is not None:
            _stop(rec)
        _stop(sim)
    return {"rates": rates, "recorded": recorded}


def replay_into_slow_reader(
    n: int, tmp: Path, work_us_per_msg: float = 20.0, domain: int | None = None
) -> dict:
    """`bag play --as-fast-as-possible` of n messages into a KEEP_ALL reader in this process
    that spends `work_us_per_msg` per message (slower than the player): received, lost,
    out of order, seconds from the first message to the last."""
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from std_msgs.msg import UInt64

    from cmaml_ros.bags.mcap_io import BagWriter
    from cmaml_ros.ros.session import Inbox, close_node, ros_session

    w = BagWriter(tmp / "replay")
    tid = w.add_topic("/seq", "std_msgs/msg/UInt64", [{"reliability": "reliable", "depth": 10}])
    for k in range(n):
        w.write(tid, 1_000_000_000 + k * 1000, serialize_message(UInt64(data=k)))
    w.close()
    domain = 180 + os.getpid() % 40 if domain is None else domain
    os.environ.update(_env(domain))
    got: list[int] = []
    t_first = t_last = None
    with ros_session([]):
        import rclpy

        node = rclpy.create_node("bench_slow_reader")
        inbox = Inbox(node)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_ALL, depth=1, reliability=ReliabilityPolicy.RELIABLE
        )
        inbox.subscribe("seq", UInt64, "/seq", qos)
        player = subprocess.Popen(
            [sys.executable, "-m", "cmaml_ros.cli", "bag", "play", str(tmp / "replay"),
             "--as-fast-as-possible", "--no-clock", "--wait-for-subscribers", "60"],
            env=_env(domain), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        try:
            end = time.monotonic() + 600
            while len(got) < n and time.monotonic() < end:
                msgs = inbox.wait(0.1)
                if not msgs and player.poll() is not None:
                    break
                for _k, m in msgs:
                    got.append(m.data)
                    t_last = time.monotonic()
                    t_first = t_first or t_last
                    if len(got) % 100 == 0:
                        time.sleep(work_us_per_msg * 100 / 1e6)
            rc = player.wait(timeout=120)
        finally:
            if player.poll() is None:
                player.kill()
                player.wait()
        close_node(node)
    in_order = all(a < b for a, b in itertools.pairwise(got))
    return {
        "messages": n,
        "received": len(set(got)),
        "lost": n - len(set(got)),
        "in_order": in_order,
        "player_exit": rc,
        "seconds": round((t_last or 0) - (t_first or 0), 2),
        "reader_work_us_per_msg": work_us_per_msg,
    }


def bench_bag(quick: bool = False, loop_s: float | None = None, smoke: bool = False) -> dict:
    """smoke: the smallest sizes, to check that every part runs (the figures mean nothing)."""
    # 2,000 frames (8,000 messages, several chunks' worth): no chunk holds a message twice, so
    # the codecs' sizes are those of a real recording, not of a repeated cycle
    msgs = sim_messages(20 if smoke else 2_000)
    n = 2_000 if smoke else 100_000 if quick else 300_000
    with tempfile.TemporaryDirectory(prefix="bench_bag_") as d:
        d = Path(d)
        # The codecs interleaved, rounds of each (a loaded machine's speed drifts): the median
        # write and read rate of each, and its size (the same bytes every round)
        codecs = {"plain": "", "zstd": "zstd", "lz4": "lz4"}
        rates: dict = {c: {"write": [], "read": []} for c in codecs}
        sizes: dict = {}
        for r in range(1 if smoke else 3):
            for name, codec in codecs.items():
                w, sizes[name] = _write(d / f"{name}{r}", msgs, n, codec)
                got, n_read = _read(d / f"{name}{r}")
                assert n_read == n, (name, n_read, n)
                rates[name]["write"].append(w)
                rates[name]["read"].append(got)
        med = {c: {k: float(np.median(v)) for k, v in rw.items()} for c, rw in rates.items()}
        write_rate, read_rate, size = med["plain"]["write"], med["plain"]["read"], sizes["plain"]
        loop_s = loop_s or (0.5 if smoke else 3.0)
        loops = loop_rates(loop_s, rounds=1 if smoke else 2 if quick else 4, tmp=d / "loops")
        replay = replay_into_slow_reader(1_000 if smoke else 20_000 if quick else 100_000, d)
    mean = {k: float(np.mean(v)) for k, v in loops["rates"].items()}
    return {
        "write_msgs_per_s": round(write_rate),
        "read_msgs_per_s": round(read_rate),
        "loop_slowdown": round((mean["off"] - mean["all"]) / mean["off"], 3),
        "loop_slowdown_hot_path": round((mean["off"] - mean["hot"]) / mean["off"], 3),
        "loop_slowdown_sink_all_topics": round((mean["off"] - mean["sink"]) / mean["off"], 3),
        "lockstep_steps_per_s_without": round(mean["off"], 1),
        "lockstep_steps_per_s_recording_all": round(mean["all"], 1),
        "lockstep_steps_per_s_recording_hot_path": round(mean["hot"], 1),
        "lockstep_steps_per_s_sink_all_topics": round(mean["sink"], 1),
        "lockstep_rates": {k: [round(x, 1) for x in v] for k, v in loops["rates"].items()},
        "recorded": loops["recorded"],
        "replay_slow_reader": replay,
        "write_msgs_per_s_zstd": round(med["zstd"]["write"]),
        "read_msgs_per_s_zstd": round(med["zstd"]["read"]),
        "write_msgs_per_s_lz4": round(med["lz4"]["write"]),
        "read_msgs_per_s_lz4": round(med["lz4"]["read"]),
        "messages": n,
        "mean_message_bytes": round(float(np.mean([len(m[2]) for m in msgs])), 1),
        "bag_bytes": size,
        "bag_bytes_zstd": sizes["zstd"],
        "bag_bytes_lz4": sizes["lz4"],
        # each codec against no compression, in the same rounds
        "size_ratio_zstd": round(sizes["zstd"] / size, 3),
        "size_ratio_lz4": round(sizes["lz4"] / size, 3),
        "write_ratio_zstd": round(med["zstd"]["write"] / write_rate, 3),
        "write_ratio_lz4": round(med["lz4"]["write"] / write_rate, 3),
        "write_MB_per_s": round(write_rate * size / n / 1e6, 1),
    }


def format_bag_table(r: dict) -> str:
    return "\n".join(f"{k:40} {v}" for k, v in r.items())


if __name__ == "__main__":
    if "--sink" in sys.argv:
        from cmaml_ros.ros.session import exit_now

        exit_now(sink_main())
    print(json.dumps(bench_bag(quick="--quick" in sys.argv)))
