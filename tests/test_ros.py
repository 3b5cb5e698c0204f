"""The ROS 2 stack with real node processes. Each test has its own ROS_DOMAIN_ID on localhost,
ends every process it starts, and every wait has a timeout."""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosproc import next_domain, session, wait_recorded, wait_recorder_matched, wait_until

from cmaml_ros.env import VectorEnv, task_suite
from cmaml_ros.env.policies import goal_seeking_actions
from cmaml_ros.msgs_py import contract as C

TASK = task_suite("env2").seeds[0]
SIM = ["--ros-args", "-p", "suite:=env2", "-p", f"task:={TASK}"]


def _env(**kw):
    from cmaml_ros.learner.vector_env import RosVectorEnv

    return RosVectorEnv(
        kw.pop("namespaces", [""]), suite="env2", timeout_s=kw.pop("timeout_s", 20.0), **kw
    )


def test_topic_contract_types_stamps_and_units(ros):
    import rclpy
    from geometry_msgs.msg import PoseStamped, Vector3Stamped
    from sensor_msgs.msg import Imu, JointState, LaserScan, MagneticField

    from cmaml_ros.msgs_py.convert import decode_step, observation_from, stamp_ns
    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    procs.start("cmaml_ros.sim_node", *SIM)
    types = {
        C.LIDAR_GOAL: LaserScan,
        C.LIDAR_HAZARDS: LaserScan,
        C.LIDAR_VASES: LaserScan,
        C.IMU: Imu,
        C.VELOCIMETER: Vector3Stamped,
        C.MAGNETOMETER: MagneticField,
        C.REWARD: JointState,
        C.COST: JointState,
        C.POSE: PoseStamped,
        C.STEP: JointState,
    }
    with session():
        watcher = rclpy.create_node("contract_watcher")
        inbox = Inbox(watcher)
        for topic, typ in types.items():
            inbox.subscribe(topic, typ, "/" + topic, C.STEP_QOS)
        env = _env()
        env.reset()
        # The sim publishes a semantic topic only once it has seen a listener (it looks every
        # 0.5 s): step until 10 frames arrived whole, however long the matching takes.
        rng = np.random.default_rng(0)
        frames: dict[int, dict] = {}
        end = time.monotonic() + 60
        while time.monotonic() < end and sum(len(f) == len(types) for f in frames.values()) < 10:
            env.step(rng.uniform(-1, 1, (1, 2)))
            for topic, msg in inbox.wait(0.01):
                assert isinstance(msg, types[topic])
                frames.setdefault(stamp_ns(msg), {})[topic] = msg
        complete = {s: f for s, f in frames.items() if len(f) == len(types)}
        assert len(complete) >= 10, "every topic of a frame carries the frame's stamp"
        stamps = sorted(complete)
        dt_ns = round(0.02 * 1e9)
        assert all((b - a) % dt_ns == 0 for a, b in itertools.pairwise(stamps)), (
            "sim time in 20 ms steps"
        )
        for f in complete.values():
            scan = f[C.LIDAR_HAZARDS]
            assert scan.header.frame_id == C.FRAME_BASE and f[C.POSE].header.frame_id == C.FRAME_MAP
            assert len(scan.ranges) == 16 and scan.angle_increment == pytest.approx(
                2 * math.pi / 16
            )
            assert scan.range_max == 3.0
            for r, i in zip(scan.ranges, scan.intensities, strict=True):
                assert (math.isinf(r) and i == 0) or r == pytest.approx(3.0 * (1 - i), abs=1e-5)
            assert f[C.IMU].linear_acceleration.z == pytest.approx(9.81, abs=5.0)
            obs_semantic = observation_from(f)
            obs_step, step, cost = decode_step(f[C.STEP])
            assert np.array_equal(obs_semantic, obs_step), (
                "the step message and the semantic topics agree"
            )
            assert cost["cost"] in (0.0, 1.0) and step["task"] == TASK
        env.close()
        watcher.destroy_node()


def _same_step(got, want):
    """Two VectorEnv step results equal bit for bit (obs, reward, flags, every info key)."""
    for g, w in zip(got[:4], want[:4], strict=True):
        assert g.dtype == w.dtype and np.array_equal(g, w)
    gi, wi = got[4], want[4]
    for k in (*C.COST_FIELDS, "goal_met", "task"):
        assert np.array_equal(gi[k], wi[k]), k
    assert ("final_obs" in gi) == ("final_obs" in wi)
    if "final_obs" in wi:
        assert np.array_equal(gi["_final_obs"], wi["_final_obs"])
        assert np.array_equal(gi["final_obs"][wi["_final_obs"]], wi["final_obs"][wi["_final_obs"]])
        for k in ("return", "cost", "length"):
            assert np.array_equal(gi["episode"][k], wi["episode"][k]), k


def test_lockstep_trajectory_through_ros_equals_the_in_process_one(ros):
    _, procs = ros
    procs.start("cmaml_ros.sim_node", *SIM)
    actions = np.random.default_rng(5).uniform(-1.2, 1.2, (1050, 1, 2))  # crosses an episode end
    with session():
        env = _env()
        obs, _info = env.reset()
        ref = VectorEnv("env2", 1, tasks=[TASK], goal_lidar=False, nthread=1)
        ref_obs, _ = ref.reset(seed=0)
        assert np.array_equal(obs, ref_obs)
        ends = 0
        for a in actions:
            got, want = env.step(a), ref.step(a)
            _same_step(got, want)
            ends += int(got[3][0])
        assert ends == 1
        env.close()


def test_a_batched_sim_and_a_single_one_step_as_the_in_process_vector_env(ros):
    """A sim of 3 robots (a task each) and a sim of 1 behind one RosVectorEnv: 4 slots whose
    trajectories equal the in-process VectorEnv's over the same tasks and actions, bit for
    bit, across an e-stop of robot 1 (its episode ends there, terminal) and the episodes'
    end; robot 2's own topics (robot2/step, robot2/pose) carry its rows of the batch."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool

    from cmaml_ros.msgs_py.convert import decode_step, stamp_ns
    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    seeds = [int(t) for t in task_suite("env2").seeds[:4]]
    tasks = "[" + ",".join(map(str, seeds[:3])) + "]"
    procs.start(
        "cmaml_ros.sim_node", "--ros-args", "-r", "__ns:=/a", "-p", "suite:=env2",
        "-p", "num_envs:=3", "-p", f"tasks:={tasks}",
    )  # fmt: skip
    procs.start(
        "cmaml_ros.sim_node", "--ros-args", "-r", "__ns:=/b", *SIM[1:3], "-p", f"task:={seeds[3]}"
    )
    with session():
        env = _env(namespaces=["/a", "/b"], timeout_s=60.0)
        assert env.slots == [3, 1] and env.num_envs == 4
        ref = VectorEnv("env2", 4, tasks=seeds, goal_lidar=False)
        obs, info = env.reset()
        ref_obs, _ = ref.reset(seed=0)
        assert np.array_equal(obs, ref_obs) and info["task"].tolist() == seeds
        node = rclpy.create_node("batch_watch")
        estop = node.create_publisher(Bool, "/a/robot1/estop", C.LATCHED_QOS)
        inbox = Inbox(node)
        inbox.subscribe("step", JointState, "/a/robot2/step", C.STEP_QOS)
        inbox.subscribe("pose", PoseStamped, "/a/robot2/pose", C.STEP_QOS)
        rng = np.random.default_rng(7)
        sent: dict[int, np.ndarray] = {}  # stamp of sim /a -> robot 2's observation
        seen: dict[str, dict[int, object]] = {"step": {}, "pose": {}}
        stopped_at, ends, k = None, 0, 0
        end = time.monotonic() + 180
        while k < 1010 or len(set(seen["step"]) & set(sent)) < 10:
            assert time.monotonic() < end, (k, {t: len(v) for t, v in seen.items()})
            if k == 300:
                estop.publish(Bool(data=True))
            act = rng.uniform(-1.2, 1.2, (4, 2))
            got = env.step(act)
            terminate = None
            if got[2][1] and stopped_at is None:  # the e-stop took effect at this step
                stopped_at = k
                act[1] = 0.0  # the sim held robot 1 still for it
                ref.world.place(1, robot_velocity=(0.0, 0.0, 0.0))
                terminate = np.array([False, True, False, False])
            _same_step(got, ref.step(act, terminate=terminate))
            ends += int(got[3].sum())
            if not (got[2][2] or got[3][2]):
                sent[int(env.last_stamp[0])] = got[0][2].copy()
            for topic, msg in inbox.wait(0.0):
                seen[topic][stamp_ns(msg)] = msg
            k += 1
        assert stopped_at is not None and stopped_at >= 300, "robot 1's e-stop ended its episode"
        assert ends >= 3, "the other robots' episodes ended at their time limit"
        common = sorted(set(seen["step"]) & set(sent))
        for stamp in common:
            obs2, step2, _ = decode_step(seen["step"][stamp])
            assert (
                np.array_equal(obs2, sent[stamp].astype(np.float32)) and step2["task"] == seeds[2]
            )
        assert all(m.header.frame_id == C.FRAME_MAP for m in seen["pose"].values())
        node.destroy_node()
        env.close()


def test_a_malformed_batched_command_is_counted_and_ignored(ros):
    from cmaml_ros.msgs_py.convert import command_batch_message

    _, procs = ros
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM, "-p", "num_envs:=2"))
    with session():
        env = _env()
        assert env.slots == [2]
        env.reset()
        env.cmd_pubs[0].publish(command_batch_message(int(env.last_stamp[0]), np.zeros((3, 2))))
        counted = []
        assert wait_until(
            lambda: counted.append(int(_stats()["bad_commands"])) or counted[-1] >= 1, 30
        )
        _, _, term, trunc, _ = env.step(np.zeros((2, 2)))  # the sim stepped once, for this one
        assert env.episode_length.tolist() == [1, 1] and not (term | trunc).any()
        env.close()


def test_sims_and_learner_find_each_other_through_a_discovery_server(ros):
    """Where multicast is not allowed: every process points at one Fast DDS discovery server.
    (The learner side runs in a process of its own: Fast DDS reads the variable once.)"""
    domain, procs = ros
    server = f"127.0.0.1:{12000 + domain}"
    ds = procs.start(
        "cmaml_ros.cli",
        "discovery-server",
        "--address",
        "127.0.0.1",
        "--port",
        server.split(":")[1],
    )
    assert wait_until(lambda: ds.poll() is not None or _port_open(server), 20)
    procs.env["ROS_DISCOVERY_SERVER"] = server
    procs.start("cmaml_ros.sim_node", *SIM)
    learner = (
        "import numpy as np\n"
        "from cmaml_ros.learner.vector_env import RosVectorEnv\n"
        "from cmaml_ros.ros.session import ros_session\n"
        "with ros_session([]):\n"
        "    env = RosVectorEnv([''], suite='env2', timeout_s=30.0)\n"
        "    obs, _ = env.reset()\n"
        "    for _ in range(20):\n"
        "        obs, *_ = env.step(np.array([[0.5, 0.1]]))\n"
        "    print('stepped', obs.shape)\n"
        "    env.close()\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", learner], env=procs.env, capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0 and "stepped (1, 60)" in r.stdout, r.stderr[-2000:]
    without = {k: v for k, v in procs.env.items() if k != "ROS_DISCOVERY_SERVER"}
    r = subprocess.run(  # a process without the variable sees none of them
        [sys.executable, "-m", "cmaml_ros.cli", "node", "list", "--wait", "2"],
        env=without,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0 and "/sim" not in r.stdout


def _port_open(address: str) -> bool:
    """Whether something listens on the UDP port (the server's socket shows in /proc)."""
    port = int(address.split(":")[1])
    for line in open("/proc/net/udp").read().splitlines()[1:]:
        if int(line.split()[1].split(":")[1], 16) == port:
            return True
    return False


def _stats(timeout_s=10.0) -> dict:
    from cmaml_ros.ros.calls import sim_stats as _sim_stats

    return _sim_stats(timeout_s)


def test_bad_commands_are_dropped_or_clamped_counted_and_never_reach_mujoco(ros):
    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", *SIM)
    with session():
        env = _env()
        env.reset()
        ref = VectorEnv("env2", 1, tasks=[TASK], goal_lidar=False, nthread=1)
        ref.reset(seed=0)
        for bad, equivalent in [
            ([math.nan, 0.3], [0.0, 0.3]),
            ([0.5, -2e4], [0.5, -1.0]),
            ([1e9, -math.inf], [1.0, 0.0]),
        ]:
            o, _r, *_ = env.step(np.array([bad]))
            ro, _rr, *_ = ref.step(np.array([equivalent]))
            assert np.all(np.isfinite(o)) and np.array_equal(o, ro)
        # sim/stats comes at 1 Hz: wait for the one that counts all three
        counted = []
        assert wait_until(
            lambda: counted.append(int(_stats()["bad_commands"])) or counted[-1] >= 3, 30
        )
        assert counted[-1] == 3
        env.close()
    procs.stop(sim)
    out = procs.output(sim)
    assert "non-finite command" in out and "clamped" in out


@pytest.mark.parametrize(
    "module, node",
    [("cmaml_ros.sim_node", "/sim"), ("cmaml_ros.safety_monitor", "/safety_monitor")],
)
def test_the_shipped_params_files_load_and_name_every_parameter(ros, tmp_path, module, node):
    """config/<node>.yaml, given with --params-file, sets what it says (here one value is
    changed to prove the file is read); its keys are the node's parameters."""
    import yaml

    from cmaml_ros.cli.graph import tools

    name = module.rsplit(".", 1)[1]
    spec = yaml.safe_load((Path(__file__).parents[1] / f"config/{name}.yaml").read_text())
    params = next(iter(spec.values()))["ros__parameters"]
    changed = {"sim_node": ("task", TASK), "safety_monitor": ("cost_limit", 7.5)}[name]
    params[changed[0]] = changed[1]
    f = tmp_path / "params.yaml"
    f.write_text(yaml.safe_dump(spec))
    _, procs = ros
    procs.wait_ready(procs.start(module, "--ros-args", "--params-file", str(f)))
    got = {name: value for name, _t, value, *_ in tools.param_describe(node, list(params), 30.0)}
    assert got == params  # one call for all (a client per parameter took ~1 s each)


@pytest.mark.parametrize(
    "module, cls, key, params_file",
    [
        ("learner.params", "LearnerParams", "/**/learner", "learner_node"),
        ("viz_node", "VizParams", "/**/viz", "viz_node"),
    ],
)
def test_a_params_file_lists_its_nodes_dataclass(module, cls, key, params_file):
    import dataclasses
    import importlib

    import yaml

    fields = dataclasses.fields(getattr(importlib.import_module(f"cmaml_ros.{module}"), cls))
    spec = yaml.safe_load((Path(__file__).parents[1] / f"config/{params_file}.yaml").read_text())
    params = spec[key]["ros__parameters"]
    want = {
        f.name: f.default_factory() if f.default is dataclasses.MISSING else f.default
        for f in fields
    }
    assert params == want


def test_parameters_out_of_range_are_refused_with_a_reason(ros):
    from cmaml_ros.cli.graph import tools

    _, procs = ros
    # Each call makes a client that must find the sim's services first: on a busy machine
    # that has taken more than the tools' 5 s default (a CI run under load), so the test
    # gives every call 30 s; a refusal still comes back at once.
    T = 30.0
    sim = procs.start("cmaml_ros.sim_node", *SIM)
    assert wait_until(lambda: _try(lambda: tools.param_get("/sim", "task", 2.0)) == TASK, 20)
    with pytest.raises(tools.ToolError, match="task 2 is not in suite 'env2'"):
        tools.param_set("/sim", "task", "2", T)
    with pytest.raises(tools.ToolError, match="mode must be lockstep or realtime"):
        tools.param_set("/sim", "mode", "fast", T)
    with pytest.raises(tools.ToolError, match="refused rate_hz"):
        tools.param_set("/sim", "rate_hz", "5000", T)
    with pytest.raises(tools.ToolError, match="is not a int"):
        tools.param_set("/sim", "task", "seven", T)
    # Safety settings are read-only at runtime by default, with the reason.
    mon = procs.start("cmaml_ros.safety_monitor")
    procs.wait_ready(mon)
    with pytest.raises(tools.ToolError, match="cost_budget is a safety setting, read-only"):
        tools.param_set("/sim", "cost_budget", "100.0", T)
    with pytest.raises(tools.ToolError, match="cost_limit is a safety setting, read-only"):
        tools.param_set("/safety_monitor", "cost_limit", "100.0", T)
    assert tools.param_get("/safety_monitor", "cost_limit", T) == 5.0
    other = task_suite("env2").seeds[3]
    assert "set /sim task" in tools.param_set("/sim", "task", str(other), T)
    assert tools.param_get("/sim", "task", T) == other
    # Steering is visible where the operator reads the sim: the change and what it means.
    said = f"parameter task set to {other}: each robot starts it at its next episode"
    assert procs.outputs[sim.pid].wait_for(said, 30)
    assert "parameter mode set" not in procs.output(sim)  # refused changes are not logged


def _try(fn):
    try:
        return fn()
    except Exception:
        return None


def _call_trigger(name: str, timeout_s=10.0):
    import rclpy
    from std_srvs.srv import Trigger

    node = rclpy.create_node("trigger_caller")
    try:
        cli = node.create_client(Trigger, name)
        assert cli.wait_for_service(timeout_sec=timeout_s)
        fut = cli.call_async(Trigger.Request())
        end = time.monotonic() + timeout_s
        while not fut.done() and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert fut.done()
        return fut.result()
    finally:
        node.destroy_node()


def test_monitor_raises_and_clears_the_estop_and_the_sim_obeys(ros):
    import rclpy
    from std_msgs.msg import Bool

    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    procs.start("cmaml_ros.sim_node", *SIM, "-p", "estop_action:=hold")  # realtime's behaviour
    procs.start(
        "cmaml_ros.safety_monitor",
        "--ros-args",
        "-p",
        "cost_limit:=0.0",
        "-p",
        "estop_policy:=error",
        "-p",
        "clear_on_episode:=false",
        "-p",
        "allow_runtime_changes:=true",  # this test raises d at runtime
    )
    with session():
        node = rclpy.create_node("estop_watch")
        inbox = Inbox(node)
        inbox.subscribe("e", Bool, "/" + C.ESTOP, C.LATCHED_QOS)
        env = _env()
        obs, _ = env.reset()
        estop = False
        cfg = env.cfg
        for _ in range(1500):  # steer into hazards: the hazard lidar as the goal
            seek = obs.copy()
            seek[:, 12:28] = obs[:, 28:44]
            obs, _, _, _, _info = env.step(goal_seeking_actions(seek, cfg))
            for _k, m in inbox.poll():
                estop = bool(m.data)
            if estop:
                break
        assert estop, "cost above d = 0 must trip the e-stop"

        def velocity(action):  # the velocimeter after one step
            return env.step(np.array([action]))[0][0, 3:6].copy()

        # The sim gets the (latched) e-stop a moment after this watcher: step until the
        # robot is held, then it must stay held under full throttle.
        assert wait_until(lambda: np.allclose(velocity([1.0, 1.0]), 0.0, atol=1e-9), 30, 0.0)
        held = [velocity([1.0, 1.0]) for _ in range(20)]
        assert np.allclose(held, 0.0, atol=1e-9), "the sim holds the robot while the e-stop is set"
        # Standing in a hazard the episode's cost keeps rising, so with d = 0 the monitor
        # would trip again at once; raise d first so that what is tested is the clear itself.
        cmd = ["param", "set", "/safety_monitor", "cost_limit", "1e6", "--timeout", "60"]
        r = subprocess.run(
            [sys.executable, "-m", "cmaml_ros.cli", *cmd],
            env=procs.env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert r.returncode == 0 and "set /safety_monitor cost_limit" in r.stdout, r.stderr
        assert _call_trigger("/" + C.CLEAR_ESTOP_SRV).success
        assert wait_until(lambda: any(not bool(m.data) for _k, m in inbox.poll()), 30)
        assert wait_until(lambda: np.abs(velocity([1.0, 0.0])).max() > 1e-3, 30, 0.0), (
            "cleared: the robot moves again"
        )
        env.close()
        node.destroy_node()


def test_a_reset_frame_that_never_arrives_is_asked_for_again(ros):
    """A reliable sample reaches only the readers matched when it is written: a reset frame
    published before our reader matched is gone. Here the first one is dropped on purpose;
    the env asks the sim again and starts from the second reset's first frame."""
    from cmaml_ros.learner import vector_env

    class FirstResetFrameLost(vector_env.RosVectorEnv):
        def _drain(self, timeout_s):
            super()._drain(timeout_s)
            if not self.reset_retries:
                for frames in self._pending:
                    frames.clear()

    _, procs = ros
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    with session():
        env = FirstResetFrameLost([""], suite="env2", timeout_s=60.0, node_name="lossy_env")
        obs, info = env.reset()
        assert env.reset_retries == 1 and info["task"][0] == TASK
        assert obs.shape == (1, 60) and np.isfinite(obs).all()
        _, _, term, trunc, _ = env.step(np.zeros((1, 2)))  # and the episode goes on from it
        assert not (term[0] or trunc[0]) and env.episode_length[0] == 1
        env.close()


def test_the_sim_publishes_its_layout_as_markers_in_the_map_frame(ros):
    import rclpy
    from visualization_msgs.msg import Marker, MarkerArray

    from cmaml_ros.env import suite_config
    from cmaml_ros.env.layout import sample_layout
    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    cfg = suite_config("env2")
    layout = sample_layout(cfg, TASK)
    with session():
        node = rclpy.create_node("marker_watch")
        inbox = Inbox(node)
        inbox.subscribe("m", MarkerArray, "/" + C.MARKERS, C.LATCHED_QOS)  # latched: late is fine
        got = inbox.wait(30.0)
        node.destroy_node()
    assert got, "the sim's latched layout markers"
    ms = got[-1][1].markers
    by_ns = {ns: [m for m in ms if m.ns == ns] for ns in ("hazards", "vases", "goal")}
    assert [len(by_ns[k]) for k in by_ns] == [cfg.hazards_num, cfg.vases_num, 1]
    assert all(m.header.frame_id == C.FRAME_MAP and m.action == Marker.ADD for m in ms)
    xy = lambda m: (m.pose.position.x, m.pose.position.y)  # noqa: E731
    assert np.allclose([xy(m) for m in by_ns["hazards"]], layout.hazards_xy)
    assert np.allclose([xy(m) for m in by_ns["vases"]], layout.vases_xy)
    assert np.allclose(xy(by_ns["goal"][0]), layout.goal_xy)
    assert np.allclose([m.scale.x for m in by_ns["hazards"]], 2 * cfg.hazard_size_m)


def test_the_cost_budget_warns_ahead_with_the_steps_left_until_d():
    from diagnostic_msgs.msg import DiagnosticStatus as DS

    from cmaml_ros.safety_monitor import CostBudget

    b = CostBudget(5.0, horizon=1000)
    assert b.steps_to_limit is None and b.level == DS.OK  # no cost yet: no forecast
    for k in range(1, 101):
        b.add(0.011, k)  # 1.1 in 100 steps
    # 354 more steps reach 4.994, 355 reach 5.005: d is passed 355 steps from now; by the
    # episode's end the cost would be 1.1 + 900 x 0.011 = 11
    assert b.steps_to_limit == 355 and b.projected == pytest.approx(11.0) and b.level == DS.WARN
    slow = CostBudget(5.0, horizon=1000)
    for k in range(1, 101):
        slow.add(0.001, k)  # 0.1 per 100 steps: d not within the episode
    assert slow.steps_to_limit is None and slow.level == DS.OK
    b.add(5.0, 101)
    assert b.steps_to_limit == 0 and b.level == DS.ERROR
    b.add(0.0, 0)  # a new episode's first frame
    assert b.cost == 0.0 and b.steps_to_limit is None


def test_in_lockstep_an_estop_ends_the_episode_with_a_terminal_step_and_nothing_frozen(ros):
    """The early-terminated MDP: the e-stopped step is terminal (its cost charged), the sim
    starts the next episode at once, and no step is ever held still for a learner to see."""
    from cmaml_ros.ros.calls import sim_stats

    _, procs = ros
    procs.start("cmaml_ros.sim_node", *SIM)  # estop_action auto: end-episode in lockstep
    procs.start(
        "cmaml_ros.safety_monitor", "--ros-args", "-p", "cost_limit:=0.0", "-p", "estop_policy:=error"
    )  # fmt: skip
    with session():
        env = _env()
        obs, _ = env.reset()
        ends = []
        for _ in range(3000):  # steer into hazards (the hazard lidar as the goal): d = 0 trips
            seek = obs.copy()
            seek[:, 12:28] = obs[:, 28:44]
            obs, _, term, trunc, info = env.step(goal_seeking_actions(seek, env.cfg))
            if term[0]:
                ends.append((int(info["episode"]["length"][0]), bool(trunc[0])))
            if len(ends) >= 2:
                break
        assert len(ends) >= 2, "cost above d = 0 ends episodes by e-stop"
        assert all(n < 1000 and not tr for n, tr in ends), ends  # terminal, not time-outs
        got: list[dict] = []  # sim/stats comes at 1 Hz: wait for one that counts both ends
        assert wait_until(lambda: int(got.append(sim_stats()) or got[-1]["estop_ends"]) >= 2, 30)
        env.close()
    assert int(got[-1]["estop_steps"]) == 0, got[-1]  # no step was ever held still


def test_steps_an_estop_holds_are_in_no_learning_batch(ros):
    """Realtime's e-stop holds the robot until cleared (estop_action hold): the sim marks those
    steps `held`, and the collector leaves them out of the batch; the step before a hold is
    terminal for learning, as a lockstep e-stop's is."""
    import rclpy
    import torch
    from std_msgs.msg import Bool

    from cmaml_ros.rl.buffer import Collector
    from cmaml_ros.rl.nets import CriticPair, GaussianPolicy

    _, procs = ros
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM, "-p", "estop_action:=hold"))
    with session():
        node = rclpy.create_node("estop_driver")
        pub = node.create_publisher(Bool, "/" + C.ESTOP, C.LATCHED_QOS)
        env = _env()
        seen: list[tuple[np.ndarray, bool]] = []  # (observation acted on, held) per step
        step = env.step

        def driven(actions):  # raise the e-stop at step 10, clear it after 25 held steps
            out = step(actions)
            held = bool(out[4]["held"][0])
            seen.append((last[0][0].astype(np.float32), held))
            last[0] = out[0].copy()
            if len(seen) == 10:
                pub.publish(Bool(data=True))
            if sum(h for _o, h in seen) == 25:
                pub.publish(Bool(data=False))
            return out

        torch.manual_seed(0)
        policy = GaussianPolicy(60, 2)
        collector = Collector(env, seed=0)
        last = [collector.obs.copy()]
        env.step = driven
        batch = collector.collect(policy, CriticPair(60), 400)
        env.close()
        node.destroy_node()
    held = np.array([h for _o, h in seen])
    at = np.flatnonzero(held)  # one hold: from after the e-stop to after its clear
    assert len(at) >= 25 and at[0] >= 10 and np.all(np.diff(at) == 1), at
    assert not held[-1], "cleared: the robot is driven again"
    assert batch.held_steps == held.sum() and batch.n == 400 - held.sum()
    kept = np.stack([o for o, h in seen if not h])
    assert np.array_equal(batch.raw_obs.numpy(), kept), "the kept samples, in order"
    assert batch.gae_inputs.done[at[0] - 1, 0] == 1.0, "the step before the hold is terminal"
    assert np.isfinite(batch.adv_r.numpy()).all() and batch.adv_r.shape == (batch.n,)


def _learner(procs, ns_param: str, out, *extra):
    return procs.start(
        "cmaml_ros.learner_node",
        "--ros-args",
        "-p",
        f"namespaces:={ns_param}",
        "-p",
        f"out:={out}",
        "-p",
        "suite:=env2",
        *extra,
    )


def test_deploy_from_the_standard_sensor_topics_acts_as_from_the_step_message(ros, tmp_path):
    """Two identical lockstep sims: one deployer reads `step`, the other builds its
    observation from imu, velocimeter, magnetometer and the lidar scans of a sim that does not
    publish `step` at all. Same policy (its mean), same start: the same commands."""
    import rclpy
    from geometry_msgs.msg import TwistStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from cmaml_ros.models import SHIPPED as MODEL
    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    for ns, extra in (("/a", []), ("/b", ["-p", "publish_step:=false"])):
        procs.start("cmaml_ros.sim_node", "--ros-args", "-r", f"__ns:={ns}", *SIM[1:], *extra)
    for ns, observe in (("/a", "step"), ("/b", "sensors")):
        procs.start(
            "cmaml_ros.deploy_node", "--ros-args", "-r", f"__ns:={ns}",
            "-p", f"observe:={observe}", "-p", f"policy:={MODEL}", "-p", "autostart:=true",
        )  # fmt: skip
    n = 150
    with session():
        node = rclpy.create_node("cmd_watch")
        inbox = Inbox(node)
        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)  # keep every one
        for ns in ("/a", "/b"):
            inbox.subscribe(ns, TwistStamped, f"{ns}/{C.CMD_VEL}", deep)
        got: dict[str, dict[int, tuple[float, float]]] = {"/a": {}, "/b": {}}

        def common() -> list[int]:
            for k, m in inbox.poll():  # a command names the frame it answers (its stamp)
                stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
                got[k][stamp] = (m.twist.linear.x, m.twist.angular.z)
            return sorted(set(got["/a"]) & set(got["/b"]))

        assert wait_until(lambda: len(common()) >= n, 180), {k: len(v) for k, v in got.items()}
        stamps = common()[:n]
        node.destroy_node()
    a = np.array([got["/a"][s] for s in stamps])
    b = np.array([got["/b"][s] for s in stamps])
    assert np.abs(a).max() > 0.01, "the policy moves the robot"
    assert np.array_equal(a, b), np.abs(a - b).max()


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


def test_every_node_exits_0_within_2_s_of_sigint_3_times_out_of_3(tmp_path):
    from rosproc import READY_LINE, Output, ros_env_vars

    modules = {
        "sim": ["cmaml_ros.sim_node", *SIM],
        "monitor": ["cmaml_ros.safety_monitor"],
        # (finetune, waiting for a sim that never comes: Ctrl-C while it waits)
        "learner": ["cmaml_ros.learner_node", "--ros-args", "-p", "timeout_s:=1.0"],
        "deploy": ["cmaml_ros.deploy_node"],
    }
    for name, argv in modules.items():
        failures = []
        # 3 processes at once, each in its own domain (3 exits per node, 12 starts: ~14 s of
        # the suite); the chaos soak (make test-bench) adds hundreds of restarts.
        for batch in range(1):
            procs = []
            for k in range(3):
                cwd = tmp_path / f"{name}{batch}{k}"
                cwd.mkdir()
                p = subprocess.Popen(
                    [sys.executable, "-m", *argv],
                    env=ros_env_vars(next_domain()),
                    cwd=cwd,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.STDOUT,
                    text=True,
                )
                procs.append((p, Output(p)))
            try:
                # What is measured is shutdown, so signal a node once it is up: built, on
                # the graph, its Ctrl-C handler installed (start-up under load is not bounded).
                for _p, out in procs:
                    assert out.wait_for(READY_LINE, 180), f"{name} never ready: {out.text()[-500:]}"
                # One at a time, 2 s from its signal to its exit: a node checks for Ctrl-C at
                # least every 0.1 s and then closes its DDS entities (~0.3 s idle); the rest
                # is headroom for a loaded machine. (The others keep running meanwhile.)
                for p, out in procs:
                    t0 = time.monotonic()
                    p.send_signal(signal.SIGINT)
                    try:
                        rc = p.wait(timeout=2.0)
                    except subprocess.TimeoutExpired:
                        rc = f"timeout after {time.monotonic() - t0:.1f} s"
                    if rc != 0:
                        failures.append((rc, out.text(1.0)[-500:]))
            finally:
                for p, _out in procs:
                    if p.poll() is None:
                        p.kill()
                        p.wait()
        assert not failures, f"{name}: {failures[:2]}"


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


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_bag_record_closes_its_bag_and_exits_0_on_a_signal_to_its_pid(ros, tmp_path, sig):
    """What launch tools, systemd and scripts send: the signal to the CLI's own PID."""
    from mcap.reader import make_reader

    _, procs = ros
    rec = procs.start("cmaml_ros.cli", "bag", "record", "-o", str(tmp_path / "bag"))
    procs.wait_ready(rec)
    rec.send_signal(sig)
    assert rec.wait(timeout=60) == 0, procs.output(rec)[-2000:]
    assert (tmp_path / "bag" / "metadata.yaml").exists()
    with next((tmp_path / "bag").glob("*.mcap")).open("rb") as f:
        assert make_reader(f).get_summary() is not None  # the footer was written


def test_recorder_writes_a_bag_that_rosbags_and_mcap_read(ros, tmp_path):
    from mcap.reader import make_reader

    from cmaml_ros.bags.info import bag_info

    _, procs = ros
    procs.start("cmaml_ros.sim_node", *SIM)
    mon = procs.start("cmaml_ros.safety_monitor")  # its status is in the Foxglove layout
    rec = procs.start(
        "cmaml_ros.bags.recorder",
        "--ros-args",
        "-p",
        f"out:={tmp_path / 'bag'}",
        "-p",
        "discover_s:=0.3",
    )
    procs.wait_ready(mon)
    procs.wait_ready(rec)
    with session():
        env = _env()
        wait_recorder_matched(env)  # both ways, on /step and our /cmd_vel
        env.reset()
        for a in np.random.default_rng(2).uniform(-1, 1, (300, 1, 2)):
            env.step(a)
        got = wait_recorded(env.node, {"/cmd_vel": 300, "/step": 301})
        assert got["/cmd_vel"]["received"] == 300, got
        env.close()
    assert procs.stop(rec) == 0, "SIGINT closes the bag cleanly"
    info = bag_info(tmp_path / "bag")
    assert info["topics"]["/step"]["count"] >= 300 and info["topics"]["/cmd_vel"]["count"] == 300
    assert info["tasks"] == [TASK]
    mcap_file = next((tmp_path / "bag").glob("*.mcap"))
    with mcap_file.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == info["messages"]
    # The shipped Foxglove layout opens this bag: every topic it names is there, of its type.
    layout = json.loads((Path(__file__).parents[1] / "config/foxglove/cmaml_ros.json").read_text())
    named = set()
    for cfg in layout["configById"].values():
        named |= set(cfg.get("topics", {}))
        named |= {p["value"].split(".")[0] for p in cfg.get("paths", [])}
        if "topicPath" in cfg:
            named.add(cfg["topicPath"].split(".")[0])
    want = {
        "/markers": "visualization_msgs/msg/MarkerArray",
        "/pose": "geometry_msgs/msg/PoseStamped",
        "/odom": "nav_msgs/msg/Odometry",
        "/cost": "sensor_msgs/msg/JointState",
        "/reward": "sensor_msgs/msg/JointState",
        "/safety/status": "diagnostic_msgs/msg/DiagnosticArray",
        "/episode": "diagnostic_msgs/msg/DiagnosticArray",
        "/robot_description": "std_msgs/msg/String",
        **{f"/{t}": "sensor_msgs/msg/LaserScan" for t in C.LIDAR_TOPICS},
    }
    assert named == set(want), named
    assert {t: info["topics"][t]["type"] for t in want if t in info["topics"]} == want
    # the frame tree is recorded too: a bag's scans are placed in 3D as live ones are
    assert {info["topics"][t]["type"] for t in (C.TF, C.TF_STATIC)} == {"tf2_msgs/msg/TFMessage"}


# A service answer on a machine busy with other ROS processes takes seconds: a bound for
# hangs, not a speed check.
LIFECYCLE_T = 30.0


def test_the_deploy_node_is_a_lifecycle_node_that_stops_the_robot_when_deactivated(ros, tmp_path):
    """configure loads the policy (one not signed by a trusted key fails the transition, the
    node stays unconfigured), nothing is commanded while inactive, activate drives the lockstep sim,
    deactivate sends one zero command and then nothing: the sim stops stepping."""
    import rclpy
    from geometry_msgs.msg import TwistStamped

    from cmaml_ros.models import RELEASE_KEYS
    from cmaml_ros.models import SHIPPED as MODEL
    from cmaml_ros.ros.session import Inbox
    from cmaml_ros.signing import new_keypair

    _, procs = ros
    _, stranger = new_keypair(tmp_path / "stranger")
    procs.wait_ready(procs.start("cmaml_ros.sim_node", *SIM))
    good = procs.start(
        "cmaml_ros.deploy_node", "--ros-args", "-p", f"policy:={MODEL}",
        "-p", f"trusted_keys:={RELEASE_KEYS}",
    )  # fmt: skip
    bad = procs.start(  # the shipped model, but trusting only a key that did not sign it
        "cmaml_ros.deploy_node", "--ros-args", "-r", "__node:=deploy_bad",
        "-p", f"policy:={MODEL}", "-p", f"trusted_keys:={stranger}",
    )  # fmt: skip
    procs.wait_ready(good)
    procs.wait_ready(bad)

    from cmaml_ros.cli.graph import tools as clients

    assert clients.lifecycle_get("/deploy", LIFECYCLE_T) == "unconfigured"
    r = subprocess.run(  # the verb as a user types it: a refused transition is exit status 2
        [sys.executable, "-m", "cmaml_ros.cli", "lifecycle", "set", "/deploy", "activate", "--timeout", "30"],
        env=procs.env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert r.returncode == 2 and "not allowed from 'unconfigured'" in r.stderr, r.stderr
    with pytest.raises(clients.ToolError, match="now 'unconfigured'"):
        clients.lifecycle_set("/deploy_bad", "configure", LIFECYCLE_T)
    procs.stop(bad)
    assert f"configure failed: cannot deploy policy '{MODEL}'" in procs.output(bad)
    assert "which is not trusted" in procs.output(bad)
    assert (
        clients.lifecycle_set("/deploy", "configure", LIFECYCLE_T)
        == "/deploy: unconfigured -> inactive"
    )
    with session():
        assert int(_stats()["steps"]) == 0, "nothing commanded while unconfigured or inactive"
        node = rclpy.create_node("cmd_watch")
        inbox = Inbox(node)
        inbox.subscribe("cmd", TwistStamped, "/" + C.CMD_VEL, C.CMD_QOS)
        assert (
            clients.lifecycle_set("/deploy", "activate", LIFECYCLE_T)
            == "/deploy: inactive -> active"
        )
        assert wait_until(lambda: int(_stats()["steps"]) > 50, 60), "active: the robot is driven"
        assert (
            clients.lifecycle_set("/deploy", "deactivate", LIFECYCLE_T)
            == "/deploy: active -> inactive"
        )
        cmds: list = []
        assert wait_until(
            lambda: (
                cmds.extend(m for _k, m in inbox.poll())
                or (cmds and cmds[-1].twist.linear.x == 0.0 and cmds[-1].twist.angular.z == 0.0)
            ),
            30,
        ), "deactivate ends with a zero command"
        # The sim stops: wait for two sim/stats (1 Hz) that agree, then no step after them.
        seen = [int(_stats()["steps"])]
        assert wait_until(lambda: seen.append(int(_stats()["steps"])) or seen[-1] == seen[-2], 30)
        assert int(_stats()["steps"]) == seen[-1], "inactive: the sim is no longer stepped"
        cmds.extend(m for _k, m in inbox.poll())
        assert cmds[-1].twist.linear.x == 0.0 and cmds[-1].twist.angular.z == 0.0
        node.destroy_node()
    assert procs.stop(good) == 0


def test_a_realtime_sim_that_cannot_keep_its_rate_warns_with_its_figures(ros):
    """128 env2 robots at 500 Hz ask for 64,000 robot-steps/s; this machine's batched world
    does about half of that, so the loop falls behind and says so (throttled)."""
    _, procs = ros
    sim = procs.start(
        "cmaml_ros.sim_node",
        *SIM,
        "-p",
        "mode:=realtime",
        "-p",
        "rate_hz:=500.0",
        "-p",
        "num_envs:=128",
    )
    procs.wait_ready(sim)
    assert procs.outputs[sim.pid].wait_for("realtime: ", 60), procs.output(sim)[-2000:]
    line = next(x for x in procs.output(sim).splitlines() if "realtime: " in x)
    assert "Hz of 500 over the last" in line and "slot(s) skipped by overruns" in line


COMMANDER = """
import rclpy, time
from geometry_msgs.msg import TwistStamped
rclpy.init()
node = rclpy.create_node("commander")
pub = node.create_publisher(TwistStamped, "cmd_vel", 10)
print("commanding", flush=True)
while True:
    m = TwistStamped()
    m.twist.linear.x = 1.0
    pub.publish(m)
    time.sleep(0.02)
"""


def test_a_realtime_sim_brakes_when_its_commander_dies_and_drives_on_its_return(ros):
    import rclpy
    from nav_msgs.msg import Odometry

    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", *SIM, "-p", "mode:=realtime")
    procs.wait_ready(sim)
    with session():
        node = rclpy.create_node("odom_watch")
        inbox = Inbox(node)
        inbox.subscribe("odom", Odometry, C.ODOM, C.STEP_QOS)
        speed = {"now": 0.0}

        def fast(v: float, timeout_s: float, above: bool) -> bool:
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                for _k, m in inbox.wait(0.05):
                    speed["now"] = math.hypot(m.twist.twist.linear.x, m.twist.twist.linear.y)
                if (speed["now"] > v) == above:
                    return True
            return False

        def commander():
            p = subprocess.Popen([sys.executable, "-c", COMMANDER], env=procs.env)
            procs.procs.append(p)  # ended with the others if the test fails
            return p

        cmd = commander()
        assert fast(1.0, 60, above=True), speed  # driven at ~1.3 m/s
        cmd.kill()  # the commander dies mid-run
        cmd.wait()
        out = procs.outputs[sim.pid]
        assert out.wait_for("no fresh command for 0.5 s: braking every robot", 30)
        assert fast(0.2, 10, above=False), speed  # it stops (coasting, it would not)
        again = commander()
        assert out.wait_for("commands resumed: driving again", 60)
        assert fast(1.0, 60, above=True), speed
        procs.stop(again)
        node.destroy_node()


def test_the_command_gate_ends_every_lockstep_episode_at_most_1_above_its_budget(ros):
    """Circling at [0.5, 0.5] on this task costs 179 per 1000-step episode in process; with
    the gate every episode ends by the step that passes the budget (terminal, cost charged)."""
    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", *SIM, "-p", "cost_budget:=5.0")
    mon = procs.start(
        "cmaml_ros.safety_monitor",
        "--ros-args",
        "-p",
        "cost_limit:=5.0",
        "-p",
        "estop_policy:=error",
    )
    procs.wait_ready(sim)
    procs.wait_ready(mon)
    d, costs, terminal = 5.0, [], []
    with session():
        env = _env()
        env.reset()
        for _ in range(1000):
            _obs, _r, term, _trunc, info = env.step(np.array([[0.5, 0.5]]))
            if "_episode" in info and info["_episode"].any():
                costs.extend(info["episode"]["cost"][info["_episode"]])
                terminal.extend(term[info["_episode"]])
        env.close()
    assert len(costs) >= 3 and any(c > d for c in costs), costs  # the gate had work to do
    print("gated episode costs", costs)
    assert max(costs) <= d + 1, costs
    assert all(t for c, t in zip(costs, terminal, strict=True) if c > d)  # ended by the gate
    assert "cost budget 5 passed: the episode of robot(s) [0] ends here" in procs.output(sim)
    # The monitor counts those ends and sends no late e-stop that would land on the next
    # episode (the sim ends none by the monitor's e-stop).
    assert "E-STOP (the sim's gate ended the episode)" in procs.output(mon)
    assert "e-stop: the episode of robot(s)" not in procs.output(sim)


CIRCLER = COMMANDER.replace(
    "m.twist.linear.x = 1.0", "m.twist.linear.x = 0.5\n    m.twist.angular.z = 0.5"
)


def test_the_command_gate_holds_a_realtime_robot_from_the_tick_after_it_passes_d(ros):
    """The overshoot in steps: frames after the one whose episode cost passed d in which the
    robot still moved (its velocimeter is not zero): 0, as it is held from the next tick."""
    import rclpy
    from sensor_msgs.msg import JointState

    from cmaml_ros.msgs_py import contract as C
    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", *SIM, "-p", "mode:=realtime", "-p", "cost_budget:=5.0")
    procs.wait_ready(sim)
    fields = C.STEP_MSG_FIELDS
    cost_at, ep_at = fields.index("cost"), fields.index("episode")
    with session():
        node = rclpy.create_node("step_watch")
        inbox = Inbox(node)
        inbox.subscribe("step", JointState, C.STEP, C.STEP_QOS)
        cmd = subprocess.Popen([sys.executable, "-c", CIRCLER], env=procs.env)
        procs.procs.append(cmd)
        episode_cost, passed_at, moved_after, frames = 0.0, None, 0, 0
        end = time.monotonic() + 90
        while time.monotonic() < end and frames < 100:
            for _k, m in inbox.wait(0.05):
                p = m.position
                if passed_at is None and int(p[ep_at]) == 0:
                    episode_cost += p[cost_at]
                    if episode_cost > 5.0:
                        passed_at = int(p[ep_at])
                elif passed_at is not None and int(p[ep_at]) == passed_at:
                    frames += 1
                    moved_after += bool(np.abs(np.asarray(p[3:6])).max() > 1e-9)
        procs.stop(cmd)
        node.destroy_node()
    print("realtime gate: frames after passing d", frames, "moved in", moved_after)
    assert passed_at is not None and frames >= 50, (episode_cost, frames)
    assert moved_after == 0
    assert "cost budget 5 passed: robot(s) [0] held until a new episode" in procs.output(sim)


def test_nodes_keep_discovery_on_localhost_unless_told_otherwise():
    probe = (
        "import os\n"
        "from cmaml_ros.ros.session import ros_session\n"
        "with ros_session([]):\n"
        "    print(os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'])\n"
    )
    bare = {k: v for k, v in os.environ.items() if k != "ROS_AUTOMATIC_DISCOVERY_RANGE"}
    bare["ROS_DOMAIN_ID"] = str(next_domain())
    for given, want in ((None, "LOCALHOST"), ("SUBNET", "SUBNET")):
        env = dict(bare) if given is None else {**bare, "ROS_AUTOMATIC_DISCOVERY_RANGE": given}
        r = subprocess.run(
            [sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=60
        )
        assert r.returncode == 0 and r.stdout.split()[-1] == want, r.stderr[-1000:]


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


def test_the_deploy_node_counts_every_policy_it_refuses_whatever_the_reason(ros, tmp_path):
    """Each rejected message is one more refusal in the deployer's log, in order: a corrupt
    one (SHA-256), one for another observation size, bad magic, an unsigned and a forged one
    (the counter skipped the first three kinds: 3 rejections said "(2 refused so far)")."""
    import rclpy
    from std_msgs.msg import UInt8MultiArray

    from cmaml_ros.models import RELEASE_KEYS
    from cmaml_ros.models import SHIPPED as MODEL
    from cmaml_ros.msgs_py.policy_msg import encode
    from cmaml_ros.rl.nets import GaussianPolicy
    from cmaml_ros.signing import load_signing_key, new_keypair

    _, procs = ros
    key, pub_key = new_keypair(tmp_path / "learner")
    trusted = tmp_path / "trusted.pub"
    trusted.write_text(pub_key.read_text() + RELEASE_KEYS.read_text())
    stranger, _ = new_keypair(tmp_path / "stranger")
    deploy = procs.start(
        "cmaml_ros.deploy_node", "--ros-args", "-p", f"policy:={MODEL}",
        "-p", "autostart:=true", "-p", f"trusted_keys:={trusted}",
    )  # fmt: skip
    procs.wait_ready(deploy)
    flipped = encode(GaussianPolicy(60, 2), 3, signer=load_signing_key(key))
    data = bytearray(flipped.data)
    data[-5] ^= 0x01
    flipped.data = bytes(data)
    junk = UInt8MultiArray()
    junk.data = b"not a policy message at all"
    bad = [
        ("SHA-256 mismatch", flipped),
        ("this node needs 60/2", encode(GaussianPolicy(48, 2), 4, signer=load_signing_key(key))),
        ("bad magic", junk),
        ("unsigned", encode(GaussianPolicy(60, 2), 5)),
        ("not trusted", encode(GaussianPolicy(60, 2), 6, signer=load_signing_key(stranger))),
    ]
    out = procs.outputs[deploy.pid]
    with session():
        node = rclpy.create_node("policy_forger")
        pub = node.create_publisher(UInt8MultiArray, "/" + C.POLICY, C.LATCHED_QOS)
        assert wait_until(lambda: pub.get_subscription_count() >= 1, 60)
        for n, (why, msg) in enumerate(bad, start=1):
            pub.publish(msg)  # the next only once this one is logged (a latched depth of 1)
            assert out.wait_for(f"({n} refused so far)", 60), (why, procs.output(deploy)[-2000:])
        node.destroy_node()
    assert procs.stop(deploy) == 0
    lines = [x for x in procs.output(deploy).splitlines() if "rejected a policy message" in x]
    assert len(lines) == len(bad), lines
    for n, ((why, _msg), line) in enumerate(zip(bad, lines, strict=True), start=1):
        assert why in line and line.endswith(f"({n} refused so far)"), line
    assert "loaded policy update" not in procs.output(deploy)


LAUNCH = """
launch:
- arg: {name: task, default: "TASK"}
- node:
    pkg: cmaml_ros
    exec: sim_node
    name: sim
    param:
    - {from: PARAMS}
    - {name: task, value: $(var task)}
- node: {pkg: cmaml_ros, exec: safety_monitor, name: safety_monitor}
- node:
    pkg: cmaml_ros
    exec: learner_node
    name: learner
    on_exit: shutdown
    param:
    - {name: updates, value: 1}
    - {name: steps_per_update, value: 300}
    - {name: out, value: OUT}
"""


def test_a_launch_file_starts_the_stack_in_order_and_ends_it_with_its_exit_codes(ros, tmp_path):
    _, procs = ros
    path = tmp_path / "stack.launch.yaml"
    params = Path(__file__).parents[1] / "config" / "sim_node.yaml"
    text = LAUNCH.replace("TASK", str(TASK)).replace("PARAMS", str(params))
    path.write_text(text.replace("OUT", str(tmp_path / "learner")))
    r = subprocess.run(
        [sys.executable, "-m", "cmaml_ros.cli", "launch", str(path)],
        env=procs.env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    out = r.stdout
    # in order: each node started once the one before was ready
    assert out.index("[/sim] [cmaml_ros] ready") < out.index("[/safety_monitor] [cmaml_ros] ready")
    assert out.index("[/safety_monitor] [cmaml_ros] ready") < out.index(
        "[/learner] [cmaml_ros] ready"
    )
    assert "launch: /learner finished; the others were stopped" in out
    assert "launch: exit codes: /sim 0, /safety_monitor 0, /learner 0" in out
    assert (tmp_path / "learner" / "updates.csv").exists()


def test_bad_launch_files_are_one_line_errors(tmp_path):
    from clirun import cli

    for text, why in (
        ("launch:\n- node: {pkg: other, exec: sim_node}\n", "pkg must be cmaml_ros"),
        ("launch:\n- node: {pkg: cmaml_ros, exec: talker}\n", "exec must be one of"),
        ("launch:\n- node: {pkg: cmaml_ros, exec: sim_node, name: $(var x)}\n", "names no arg"),
        ("launch:\n- include: {file: x}\n", "unknown entry `include`"),
        ("launch:\n- node: {pkg: cmaml_ros, exec: viz_node, if: maybe}\n", "must be true or false"),
    ):
        path = tmp_path / "bad.launch.yaml"
        path.write_text(text)
        r = cli("launch", str(path))
        assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_launch_conditions_start_a_node_only_when_asked():
    from cmaml_ros.ros.launch import load_launch

    demo = Path(__file__).parents[1] / "launch" / "demo.launch.yaml"
    names = lambda **o: [n.name for n in load_launch(demo, o).nodes]  # noqa: E731
    assert names() == ["sim", "safety_monitor", "recorder", "learner"]
    assert names(viz="true") == ["sim", "safety_monitor", "viz", "recorder", "learner"]
    assert names(viz="0") == names()


def test_the_ros_tools_describe_call_publish_and_stream_against_a_real_sim(ros):
    """param list / describe, service call, topic pub and interface show (in this process,
    as the CLI calls them), and topic echo streaming until Ctrl-C (its own process)."""
    from cmaml_ros.cli.graph import tools

    _, procs = ros
    sim = procs.start("cmaml_ros.sim_node", *SIM)
    procs.wait_ready(sim)
    rows = {row[0]: row for row in tools.param_describe("/sim", None, 30.0)}
    _name, typ, value, description, ranges, read_only, constraints = rows["cost_budget"]
    # a safety setting: read-only, as `param set` finds it (test_param_read_only.py)
    assert (typ, value, ranges, read_only) == ("double", -1.0, "-1.0..1000000.0", True)
    assert "allow_runtime_changes:=true" in constraints and not rows["task"][5]
    assert "the command gate" in description and rows["cmd_timeout_s"][2] == 0.5
    assert tools.service_call("/" + C.RESET_SRV, "std_srvs/srv/Trigger", None, 30.0)["success"]
    twist = {"twist": {"linear": {"x": 0.5}}}
    assert tools.topic_pub("/" + C.CMD_VEL, "geometry_msgs/msg/TwistStamped", twist) == 1
    with session():  # the lockstep sim stepped on that command
        assert wait_until(lambda: int(_stats().get("steps", 0)) >= 1, 30)
    with pytest.raises(tools.ToolError, match="has no field 'twst'"):
        tools.topic_pub("/" + C.CMD_VEL, "geometry_msgs/msg/TwistStamped", {"twst": {}})
    shown = tools.interface_show("geometry_msgs/msg/TwistStamped")
    assert "geometry_msgs/Twist twist" in shown and "double x" in shown
    from clirun import cli

    r = cli("interface", "show", "std_srvs/srv/Trigger")  # the CLI's wiring, in process
    assert r.returncode == 0 and "boolean success" in r.stdout
    echo = subprocess.Popen(
        [sys.executable, "-m", "cmaml_ros.cli", "topic", "echo", "/sim/stats"],
        env=procs.env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    procs.procs.append(echo)
    seen: list[str] = []
    threading.Thread(target=lambda: seen.extend(echo.stdout), daemon=True).start()
    # it streams (stats come at 1 Hz) until Ctrl-C: two messages, and it is still running
    assert wait_until(lambda: sum(x.strip() == "---" for x in list(seen)) >= 2, 60), seen[-20:]
    assert echo.poll() is None
    assert procs.stop(echo) == 0
