"""The sim node through real processes: the topic contract, lockstep and batched stepping equal to
the in-process env, bad commands, markers, reset frames, the realtime watchdog and the command
gate.

Each test has its own ROS_DOMAIN_ID on localhost, ends every process it starts, and every
wait has a timeout."""

from __future__ import annotations

import itertools
import math
import os
import subprocess
import sys
import time

import numpy as np
import pytest
from rosnodes import (
    CIRCLER,
    COMMANDER,
    SIM,
    TASK,
    _env,
    _port_open,
    _same_step,
    _stats,
)
from rosproc import next_domain, session, wait_until

from cmaml_ros.env import VectorEnv, task_suite
from cmaml_ros.msgs_py import contract as C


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
