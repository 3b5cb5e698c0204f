"""`cmaml-ros bench ros`: training through ROS against in process, and realtime (docs/ros.md).

All in one run, in a private ROS domain on localhost:
- pingpong: a responder process answers every `cmd_vel` with one prebuilt `step` message,
  taken with a wait set: the transport's ceiling for one robot's message exchange;
- lockstep: env steps/s of one batched `sim_node` of B robots through `RosVectorEnv`, and of
  the in-process `VectorEnv`, on env1 and env2 at B = 1, 16, 64; and of two sims of B / 2
  robots (`sims: 2`, stepping side by side on two cores) at B = 16, 64;
- meta_iteration: one C-MAML meta-iteration of the repro profile (smoke with --quick)
  through ROS (a batched sim, `RosTaskPool`) and in process (one worker); and on two cores:
  two sims of half the robots against two in-process workers;
- filter: the safety filter node in a lockstep loop (one robot, the lidar rule and the
  committed risk critic): steps/s through it against straight to the sim, and its latency;
- realtime: the sim at 50 Hz on its own clock, driven by `learner_node` fine-tuning (an
  update every 1,000 frames), B = 1 and 16, idle and with one CPU-bound process per core
  (also with the sim's and learner's loops at SCHED_FIFO priority 50, `realtime_priority`);
  the sim counts ticks without a fresh command (missed) and the command latency.

Imports inside the functions, on purpose: `cmaml-ros bench` loads a benchmark's stack (rclpy,
the nodes' parts) only when that benchmark runs.
"""

from __future__ import annotations

import contextlib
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
from cmaml_ros.ros.sched import steal_ms


def pong_main() -> int:
    """The responder: answer each command with one step message (stamp echoed)."""
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from sensor_msgs.msg import JointState

    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.msgs_py.convert import Frame, step_message, to_time
    from cmaml_ros.ros.session import STOP, Inbox, close_node, ros_session

    with ros_session([]):
        node = rclpy.create_node("pong")
        inbox = Inbox(node)
        inbox.subscribe("cmd", TwistStamped, C.CMD_VEL, C.CMD_QOS)
        pub = node.create_publisher(JointState, C.STEP, C.STEP_QOS)
        frame = Frame(
            np.zeros(60),
            0.0,
            dict.fromkeys(C.COST_FIELDS, 0.0),
            False,
            False,
            0,
            0,
            0,
            False,
            (0, 0, 0),
            (0, 0, 0),
        )
        msg = step_message(frame, to_time(0))
        n = 0
        while not STOP.requested:
            for _k, _cmd in inbox.wait(0.05):
                n += 1
                msg.header.stamp = to_time(n)
                pub.publish(msg)
        close_node(node)
    return 0


def _pingpong(steps: int) -> float:
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from sensor_msgs.msg import JointState

    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.msgs_py.convert import command_message
    from cmaml_ros.ros.session import Inbox, close_node

    node = rclpy.create_node("ping")
    inbox = Inbox(node)
    inbox.subscribe("step", JointState, C.STEP, C.STEP_QOS)
    pub = node.create_publisher(TwistStamped, C.CMD_VEL, C.CMD_QOS)
    cmd = command_message(0, np.zeros(2))
    end = time.monotonic() + 20
    while pub.get_subscription_count() == 0 or node.count_publishers(C.STEP) == 0:
        if time.monotonic() > end:
            raise TimeoutError("ping-pong responder did not appear")
        time.sleep(0.05)
    time.sleep(0.5)

    def run(n):
        for _ in range(n):
            pub.publish(cmd)
            while not inbox.wait(2.0):
                raise TimeoutError("ping-pong responder stopped answering")

    run(200)
    t0 = time.perf_counter()
    run(steps)
    rate = steps / (time.perf_counter() - t0)
    close_node(node)
    return rate


def _stop(p: subprocess.Popen) -> None:
    stop(p, grace_s=10.0)


def own_domain() -> int:
    """A ROS domain for this bench process (from its pid), set in its environment too: the
    nodes it starts and its own rclpy share it, apart from other runs."""
    domain = 180 + os.getpid() % 40
    os.environ.update(_env(domain))
    return domain


_LOGS: list[str] = []  # this bench process's folder of node logs (made on first use)


def _start(module: str, domain: int, *args: str) -> subprocess.Popen:
    """A node started with its stdout and stderr in a log file of its own (`p.log_path`),
    so that a node that fails to start is named with its last lines (`_failures`)."""
    if not _LOGS:
        _LOGS.append(tempfile.mkdtemp(prefix="cmaml-bench-ros-logs-"))
    log_path = os.path.join(
        _LOGS[0], f"{module.rsplit('.', 1)[-1]}-{len(os.listdir(_LOGS[0]))}.log"
    )
    with open(log_path, "wb") as log:
        p = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            env=_env(domain),
            stdin=subprocess.DEVNULL,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
    p.log_path, p.node = log_path, module.rsplit(".", 1)[-1]
    return p


def _tail(path: str, lines: int = 8, limit: int = 64 << 10) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(max(0, os.path.getsize(path) - limit))
            text = f.read().decode("utf-8", "replace")
    except OSError:
        return "(no log)"
    return "\n".join("    " + x for x in text.splitlines()[-lines:]) or "    (empty log)"


def _failures(procs) -> str:
    """Each node of `procs`: its state (exited with its code, or still running) and the last
    lines of its log, as text for an error message."""
    out = []
    for p in procs:
        code = p.poll()
        state = "still running" if code is None else f"exited with code {code}"
        out.append(f"  {p.node} ({state}), last lines of {p.log_path}:\n{_tail(p.log_path)}")
    return "\n".join(out)


@contextlib.contextmanager
def _naming_nodes(procs):
    """A wait on the nodes that fails (a timeout, a node gone) says which node and why."""
    try:
        yield
    except (TimeoutError, RuntimeError, ConnectionError, OSError) as e:
        raise TimeoutError(f"{e}\nthe nodes of this case:\n{_failures(procs)}") from e


def _sim(
    domain: int,
    suite: str,
    b: int,
    task: int,
    mode: str = "lockstep",
    priority: int = 0,
    ns: str = "",
    trace: str = "",
    slice_us: int | None = None,
) -> subprocess.Popen:
    return _start(
        "cmaml_ros.sim_node", domain, "--ros-args", "-p", f"suite:={suite}",
        "-p", f"task:={task}", "-p", f"num_envs:={b}", "-p", f"mode:={mode}",
        "-p", f"realtime_priority:={priority}", *(("-r", f"__ns:={ns}") if ns else ()),
        *(("-p", f"time_slice_us:={slice_us}") if slice_us is not None else ()),
        *(("-p", f"trace:={trace}") if trace else ()),
    )  # fmt: skip


def _sims(domain: int, suite: str, b: int, task: int, n: int) -> tuple[list, list[str]]:
    """n lockstep sims of b / n robots each (one: the root namespace, else /s0, /s1, ...)."""
    names = [""] if n == 1 else [f"/s{k}" for k in range(n)]
    return [_sim(domain, suite, b // n, task, ns=ns) for ns in names], names


def _lockstep(suite: str, b: int, env_steps: int, domain: int, sims: int = 1) -> dict:
    """Env steps/s of B robots: `sims` batched sims (B / sims robots each, stepping side by
    side) through RosVectorEnv, and the in-process VectorEnv (in this process), the same
    steps with the same actions. The two alternate in blocks (ROS, in process, ROS, ...), so
    a drift in the machine's speed during the run (here, in-process rates of the same setup
    have differed by 15% a few seconds apart) weighs on both alike."""
    from cmaml_ros.env import VectorEnv, task_suite
    from cmaml_ros.learner.vector_env import RosVectorEnv
    from cmaml_ros.ros.session import ros_session

    task = task_suite(suite).heldout[0]
    blocks = 10
    per_block = max(10, env_steps // b // blocks)
    acts = np.random.default_rng(0).uniform(-1, 1, (blocks, per_block, b, 2))
    warm = np.random.default_rng(1).uniform(-1, 1, (50, b, 2))

    def block(env, a) -> float:
        t0 = time.perf_counter()
        for x in a:
            env.step(x)
        return time.perf_counter() - t0

    procs, names = _sims(domain, suite, b, task, sims)
    ref = VectorEnv(suite, b, tasks=[task])
    try:
        with ros_session([]), _naming_nodes(procs):
            env = RosVectorEnv(names, suite=suite, timeout_s=30.0, node_name="bench_env")
            for e in (env, ref):
                e.reset()
                block(e, warm)
            ros_s = inproc_s = 0.0
            for a in acts:
                ros_s += block(env, a)
                inproc_s += block(ref, a)
            env.close()
    finally:
        ref.close()
        for p in procs:
            _stop(p)
    steps = blocks * per_block * b
    ros, inproc = steps / ros_s, steps / inproc_s
    return {
        "suite": suite,
        "B": b,
        "sims": sims,
        "ros_steps_per_s": round(ros, 1),
        "inprocess_steps_per_s": round(inproc, 1),
        "ratio": round(ros / inproc, 3),
    }


def _filter(domain: int, rule: str, env_steps: int, critic: str = "") -> dict:
    """What the safety filter node costs a lockstep loop: env steps/s of one robot with its
    commands straight to the sim (cmd_vel) and through the filter (cmd_vel_raw -> filter ->
    cmd_vel), one env swapping its publisher block by block (direct, filtered, direct, ...) so
    that a drift in the machine's speed weighs on both alike; the latency it adds per step is
    the difference of the two step times, and the filter's own status says what it measured
    (mean and max, from a command's arrival to its going out)."""
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped

    from cmaml_ros.env import task_suite
    from cmaml_ros.learner.vector_env import RosVectorEnv
    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.ros.session import Inbox, ros_session

    task = task_suite("env2").heldout[0]
    blocks, per_block = 10, max(10, env_steps // 10)
    acts = np.random.default_rng(0).uniform(-1, 1, (blocks, per_block, 1, 2))
    args = ("-p", f"rule:={rule}", *(("-p", f"critic:={critic}") if critic else ()))
    procs = [
        _sim(domain, "env2", 1, task),
        _start("cmaml_ros.safety_filter", domain, "--ros-args", *args),
    ]
    try:
        with ros_session([]), _naming_nodes(procs):
            env = RosVectorEnv([""], suite="env2", timeout_s=30.0, node_name="bench_filter")
            direct = env.cmd_pubs[0]
            raw = env.node.create_publisher(TwistStamped, "/" + C.CMD_VEL_RAW, C.CMD_QOS)
            inbox = Inbox(env.node)
            inbox.subscribe("status", DiagnosticArray, "/" + C.SAFETY_FILTER, C.STATUS_QOS)
            deadline = time.monotonic() + 30.0
            while raw.get_subscription_count() < 1:  # the filter is listening
                if time.monotonic() > deadline:
                    raise RuntimeError(
                        "bench ros: the safety filter never subscribed to cmd_vel_raw"
                    )
                time.sleep(0.01)
            env.reset()
            took = {"direct": 0.0, "filtered": 0.0}
            for a in acts:
                for name, pub in (("direct", direct), ("filtered", raw)):
                    env.cmd_pubs[0] = pub
                    t0 = time.perf_counter()
                    for x in a:
                        env.step(x)
                    took[name] += time.perf_counter() - t0
            status: dict = {}
            deadline = time.monotonic() + 10.0
            while (
                int(status.get("commands", 0)) < blocks * per_block and time.monotonic() < deadline
            ):
                for _k, m in inbox.poll():
                    status = {kv.key: kv.value for kv in m.status[0].values}
                time.sleep(0.02)
            env.cmd_pubs[0] = direct
            env.close()
    finally:
        for p in procs:
            _stop(p)
    steps = blocks * per_block
    d, f = steps / took["direct"], steps / took["filtered"]
    return {
        "rule": rule,
        "direct_steps_per_s": round(d, 1),
        "filtered_steps_per_s": round(f, 1),
        "ratio": round(f / d, 3),
        "added_ms_per_step": round((1 / f - 1 / d) * 1e3, 3),
        "filter_latency_us_mean": float(status.get("latency_us_mean") or "nan"),
        "filter_latency_us_max": float(status.get("latency_us_max") or "nan"),
        "filter_commands": int(status.get("commands", 0)),
        "interventions": int(status.get("interventions", 0)),
    }


def _meta_iteration(domain: int, profile_name: str, tmp: str) -> dict:
    """One C-MAML meta-iteration of the profile: through ROS (a batched sim of the profile's
    num_envs robots, RosTaskPool, as learner_node's meta-train) and in process (one worker).
    In process the tasks run in lockstep (MetaTrainer's default); through ROS each task has
    the whole fleet, one task after another, so `ratio_per_task` also sets ROS beside the
    in-process per-task path (lockstep=False), like for like."""
    from cmaml_ros.env import task_suite
    from cmaml_ros.learner.task_pool import RosTaskPool
    from cmaml_ros.meta.cmaml import MetaTrainer
    from cmaml_ros.meta.profiles import load_profile
    from cmaml_ros.ros.session import ros_session

    prof = load_profile(profile_name, meta_iterations=1, workers=1)

    def timed(where: str, pool=None, workers: int = 1, lockstep: bool = True) -> float:
        (Path(tmp) / where).mkdir(parents=True)
        trainer = MetaTrainer(
            "cmaml-trpo-lag", prof, Path(tmp) / where, workers=workers, lockstep=lockstep
        )
        t0 = time.perf_counter()
        trainer.train(progress=False, pool=pool)
        return round(time.perf_counter() - t0, 2)

    def through_ros(where: str, n: int) -> float:
        procs, names = _sims(
            domain, prof.suite, prof.num_envs, task_suite(prof.suite).heldout[0], n
        )
        try:
            with ros_session([]), _naming_nodes(procs):
                pool = RosTaskPool(names, prof.suite, prof.goal_lidar, timeout_s=30.0)
                try:
                    return timed(where, pool)
                finally:
                    pool.close()
        finally:
            for p in procs:
                _stop(p)

    out = {"inprocess_s": timed("inprocess"), "ros_s": through_ros("ros", 1)}
    out["ratio"] = round(out["ros_s"] / out["inprocess_s"], 3)
    out["inprocess_per_task_s"] = timed("inprocess-per-task", lockstep=False)
    out["ratio_per_task"] = round(out["ros_s"] / out["inprocess_per_task_s"], 3)
    # Two cores each: two sims of half the robots (a task's frames stepped side by side)
    # against two in-process workers (two tasks side by side).
    out["inprocess_two_workers_s"] = timed("inprocess2", workers=2)
    out["ros_two_sims_s"] = through_ros("ros2", 2)
    out["ratio_two"] = round(out["ros_two_sims_s"] / out["inprocess_two_workers_s"], 3)
    out["profile"] = profile_name
    return out


def _burners(n: int) -> list[subprocess.Popen]:
    """n CPU-bound processes (a busy machine)."""
    return [
        subprocess.Popen([sys.executable, "-c", "while True: pass"], stdin=subprocess.DEVNULL)
        for _ in range(n)
    ]


def _realtime(
    domain: int,
    b: int,
    seconds: float,
    loaded: bool,
    tmp: str,
    priority: int = 0,
    trace_dir: str = "",
    slice_us: int | None = None,
) -> dict:
    """The sim at 50 Hz on its own clock with B robots, driven by learner_node fine-tuning
    (an update every 1,000 frames) for `seconds`, the machine idle or with one CPU-bound
    process per core, the sim's and the learner's loops at a SCHED_FIFO `priority` (0: the
    normal scheduler): ticks, ticks without a fresh command (missed), command latency.
    trace_dir: both nodes write their per-tick trace there (sim.csv, learner.csv)."""
    traces = (
        (os.path.join(trace_dir, "sim.csv"), os.path.join(trace_dir, "learner.csv"))
        if trace_dir
        else ("", "")
    )
    from cmaml_ros.env import task_suite
    from cmaml_ros.models import SHIPPED as MODEL
    from cmaml_ros.ros.calls import sim_stats
    from cmaml_ros.ros.session import ros_session

    task = task_suite("env2").heldout[0]
    sim = _sim(
        domain, "env2", b, task, mode="realtime", priority=priority, trace=traces[0],
        slice_us=slice_us,
    )  # fmt: skip
    learner = _start(
        "cmaml_ros.learner_node", domain, "--ros-args", "-p", "mode:=finetune",
        # a run directory per case (the learner refuses an existing run without resume)
        "-p", f"init:={MODEL}", "-p", f"out:={tempfile.mkdtemp(prefix='rt', dir=tmp)}",
        "-p", "suite:=env2", "-p", "steps_per_update:=1000", "-p", "updates:=1000",
        "-p", "finetune_profile:=safe-quick", "-p", "timeout_s:=20.0",
        "-p", f"realtime_priority:={priority}",
        *(("-p", f"trace:={traces[1]}") if trace_dir else ()),
        *(("-p", f"time_slice_us:={slice_us}") if slice_us is not None else ()),
    )  # fmt: skip
    burners = _burners(os.cpu_count() or 1) if loaded else []
    try:
        with ros_session([]), _naming_nodes([sim, learner]):
            # Measure once the learner drives the robots: fresh commands arrive every tick.
            # A sim still starting (its imports take tens of seconds on a busy machine)
            # publishes no stats yet: that is waited for too, within the same deadline.
            end = time.monotonic() + 120

            def stats():
                try:
                    return sim_stats(10.0)
                except TimeoutError:
                    return None

            while True:
                a = stats()
                time.sleep(1.0)  # (stats are published at 1 Hz: two readings a tick apart)
                b2 = stats()
                if (
                    a is not None
                    and b2 is not None
                    and int(b2["steps"]) - int(a["steps"]) > 0
                    and int(b2["late"]) == int(a["late"])
                ):
                    break
                if sim.poll() is not None:
                    raise TimeoutError(f"the realtime sim exited ({sim.returncode})")
                if time.monotonic() > end or learner.poll() is not None:
                    raise TimeoutError(
                        "the learner never drove the realtime sim"
                        if b2 is not None
                        else "no sim/stats from the realtime sim in 120 s"
                    )
            before = b2
            t_from, steal_from = time.perf_counter(), steal_ms()
            time.sleep(seconds)
            after = sim_stats(10.0)
            t_to, steal_to = time.perf_counter(), steal_ms()
    finally:
        for p in burners:
            p.kill()
            p.wait()
        _stop(learner)
        _stop(sim)
    return {
        # the measured window on the machine's monotonic clock (that of the traces' rows)
        **({"window_t": [t_from, t_to]} if trace_dir else {}),
        "B": b,
        "load": "busy" if loaded else "idle",
        "priority": priority,
        **({"time_slice_us": slice_us} if slice_us is not None else {}),
        "ticks": int(after["steps"]) - int(before["steps"]),
        "missed": int(after["late"]) - int(before["late"]),
        # slots the sim skipped because its own step ran past the period (not the learner's)
        "overruns": int(after.get("overruns", 0)) - int(before.get("overruns", 0)),
        "p99_ms": float(after["latency_ms_p99"]),
        "p50_ms": float(after["latency_ms_p50"]),
        # time the hypervisor kept this machine's CPUs during the window (None: not reported)
        "steal_ms": None if steal_from is None or steal_to is None else steal_to - steal_from,
        "seconds": seconds,
    }


RT_PRIORITY = 50  # the busy machine once more, with the sim's and learner's loops at SCHED_FIFO


def bench_ros(
    quick: bool = False,
    parts: tuple[str, ...] = ("lockstep", "meta_iteration", "realtime", "filter"),
    realtime_s: float | None = None,
    smoke: bool = False,
) -> dict:
    """`cmaml-ros bench ros`: every figure of docs/ros.md's realtime study in one run (see the
    module doc). smoke: one setup of each kind at the smallest sizes, to check that every part
    runs (the figures mean nothing)."""
    import tempfile

    from cmaml_ros.ros.session import ros_session

    domain = own_domain()
    result: dict = {"quick": quick}
    pong = _start("cmaml_ros.bench.ros", domain, "--pong")
    try:
        with ros_session([]):
            steps = 100 if smoke else 1000 if quick else 3000
            result["pingpong_steps_per_s"] = round(_pingpong(steps), 1)
    finally:
        _stop(pong)

    def say(text: str) -> None:  # progress on stderr (the JSON goes to stdout)
        print(f"bench ros: {text}", file=sys.stderr, flush=True)

    with tempfile.TemporaryDirectory(prefix="cmaml-bench-ros-") as tmp:
        if "lockstep" in parts:
            suites, sizes = (("env2",), (16,)) if smoke else (("env1", "env2"), (16, 64))
            say(f"lockstep, {' and '.join(suites)} at B = 1, {', '.join(map(str, sizes))}")
            n = 320 if smoke else 5_000 if quick else 20_000
            result["lockstep"] = [
                _lockstep(suite, b, n, domain) for suite in suites for b in (1, *sizes)
            ]
            say(f"lockstep, two sims of B / 2 robots, B = {', '.join(map(str, sizes))}")
            result["lockstep"] += [
                _lockstep(suite, b, n, domain, sims=2) for suite in suites for b in sizes
            ]
        if "meta_iteration" in parts:
            say("a meta-iteration through ROS and in process")
            result["meta_iteration"] = _meta_iteration(
                domain, "smoke" if quick or smoke else "repro", tmp
            )
        if "realtime" in parts:
            secs = realtime_s or (3.0 if smoke else 10.0 if quick else 120.0)
            # every case at every size (smoke: B = 1 alone): a case the suite never runs
            # is a case that can break unseen
            setups = [
                (b, loaded, prio)
                for b in ((1,) if smoke else (1, 16))
                for loaded, prio in ((False, 0), (True, 0), (True, RT_PRIORITY))
            ]
            say(f"realtime at 50 Hz, {len(setups)} runs of {secs:.0f} s")
            result["realtime"] = [
                _realtime(domain, b, secs, loaded, tmp, prio) for b, loaded, prio in setups
            ]
        if "filter" in parts:
            n = 200 if smoke else 2_000 if quick else 10_000
            say("the safety filter node in a lockstep loop: the lidar rule and the risk critic")
            result["filter"] = [_filter(domain, "lidar", n)]
            if FILTER_CRITIC.with_suffix(".safetensors").is_file():  # the committed one
                result["filter"].append(_filter(domain, "critic", n, str(FILTER_CRITIC)))
    return result


# The risk critic trained from the stack's own bags (results/critic-filter-validation/), the
# one the critic rule is measured with (found from the package in a checkout)
FILTER_CRITIC = (
    Path(__file__).resolve().parents[2] / "results" / "critic-filter-validation" / "critic"
)


def format_ros_table(r: dict) -> str:
    lines = [f"ping-pong ceiling (1 robot): {r['pingpong_steps_per_s']:,.0f} steps/s"]
    if "lockstep" in r:
        lines.append("suite   B  sims  through ROS   in process   ratio  (env steps/s)")
        for x in r["lockstep"]:
            lines.append(
                f"{x['suite']:5} {x['B']:3} {x.get('sims', 1):5} {x['ros_steps_per_s']:12,.0f} "
                f"{x['inprocess_steps_per_s']:12,.0f} {x['ratio']:7.2f}"
            )
    if "meta_iteration" in r:
        m = r["meta_iteration"]
        lines.append(
            f"meta-iteration ({m['profile']}): ROS {m['ros_s']:.1f} s, in process "
            f"{m['inprocess_s']:.1f} s, ratio {m['ratio']:.2f} (against tasks one by one in "
            f"process, {m['inprocess_per_task_s']:.1f} s: {m['ratio_per_task']:.2f})"
        )
        if "ros_two_sims_s" in m:
            lines.append(
                f"  on two cores: two sims {m['ros_two_sims_s']:.1f} s, two in-process workers "
                f"{m['inprocess_two_workers_s']:.1f} s, ratio {m['ratio_two']:.2f}"
            )
    for x in r.get("realtime", []):
        lines.append(
            f"realtime 50 Hz, B = {x['B']:2}, {x['load']:4}, priority {x['priority']:2}: "
            f"{x['missed']} of {x['ticks']} ticks missed, {x.get('overruns', 0)} slots "
            f"skipped (the sim's step overran), p99 {x['p99_ms']:.2f} ms"
        )
    for x in r.get("filter", []):
        lines.append(
            f"safety filter ({x['rule']:6}), lockstep, 1 robot: {x['filtered_steps_per_s']:,.0f} "
            f"against {x['direct_steps_per_s']:,.0f} steps/s direct (ratio {x['ratio']:.2f}, "
            f"+{x['added_ms_per_step']:.2f} ms a step); its own latency mean "
            f"{x['filter_latency_us_mean']:.0f} us, max {x['filter_latency_us_max']:.0f} us"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    if "--pong" in sys.argv:
        sys.exit(pong_main())
    print(json.dumps(bench_ros()))
