"""The safety filter node (cmaml_ros/safety_filter.py) through real processes: a lockstep sim,
the filter between a commander and the sim, the commander driving into hazards. Every
command reaches the sim as the in-process rule (safety/filters.py) would send it, matched to
its frame by stamp; the filter counts what it changed; it refuses a critic it cannot use;
and `CommandPath` stops the robot on a command whose frame never comes."""

from __future__ import annotations

import numpy as np
import pytest
from rosproc import session, wait_until

from cmaml_ros.env import task_suite
from cmaml_ros.env.config import suite_config
from cmaml_ros.env.policies import goal_seeking_actions
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.safety.filters import CommandPath, LidarRule

TASK = task_suite("env2").seeds[0]


def test_a_command_whose_frame_never_comes_is_a_stop():
    rule = LidarRule(suite_config("env2"))
    path = CommandPath(rule, timeout_s=0.5)
    obs = np.zeros(rule.slices[0][0] + 3 * rule.bins)  # no object in sight
    path.observe(10, obs)
    path.command(10, np.array([0.5, 0.1]), now=0.0)
    path.command(20, np.array([1.0, 0.0]), now=0.0)  # its frame is not there
    path.command(10, np.array([0.2, 0.0]), now=0.0)  # waits behind it, in order
    (stamp, sent, hit, blind, _), = path.ready(now=0.1)  # fmt: skip
    assert (stamp, hit, blind) == (10, False, False) and np.allclose(sent, [0.5, 0.1])
    assert path.ready(now=0.2) == []
    late = path.ready(now=0.6)
    assert [(s, h, b) for s, _a, h, b, _w in late] == [(20, True, True), (10, False, False)]
    assert np.allclose(late[0][1], 0.0)
    assert (path.commands, path.interventions, path.blind) == (3, 0, 1)


def test_the_filter_node_sends_what_the_in_process_rule_sends(ros):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import TwistStamped
    from visualization_msgs.msg import MarkerArray

    from cmaml_ros.learner.vector_env import RosVectorEnv
    from cmaml_ros.msgs_py.convert import stamp_ns
    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    sim = procs.start(
        "cmaml_ros.sim_node", "--ros-args", "-p", "suite:=env2", "-p", f"task:={TASK}"
    )
    filt = procs.start("cmaml_ros.safety_filter", "--ros-args", "-p", "rule:=lidar")
    mon = procs.start("cmaml_ros.safety_monitor", "--ros-args", "-p", "cost_limit:=1000.0")
    procs.wait_ready(sim)
    procs.wait_ready(filt)
    procs.wait_ready(mon)
    with session():
        node = rclpy.create_node("filter_watch")
        inbox = Inbox(node)
        inbox.subscribe("cmd", TwistStamped, "/" + C.CMD_VEL, C.CMD_QOS)
        inbox.subscribe("status", DiagnosticArray, "/" + C.SAFETY_FILTER, C.STATUS_QOS)
        inbox.subscribe("markers", MarkerArray, "/" + C.SAFETY_FILTER_MARKERS, C.STATUS_QOS)
        inbox.subscribe("monitor", DiagnosticArray, "/" + C.SAFETY_STATUS, C.STATUS_QOS)
        env = RosVectorEnv([""], suite="env2", timeout_s=30.0)
        # the test is the commander: its commands go to the filter, not to the sim
        env.cmd_pubs[0] = env.node.create_publisher(TwistStamped, "/" + C.CMD_VEL_RAW, C.CMD_QOS)
        assert wait_until(lambda: env.cmd_pubs[0].get_subscription_count() >= 1, 30)
        rule = LidarRule(env.cfg, margin_m=0.4)
        obs, _ = env.reset()
        want: dict[int, tuple[np.ndarray, bool]] = {}
        got: dict[int, np.ndarray] = {}
        statuses, marked, monitor = [], [], []

        def drain():
            for key, m in inbox.poll():
                if key == "cmd":
                    got[stamp_ns(m)] = np.array([m.twist.linear.x, m.twist.angular.z])
                elif key == "markers":  # (stamp, the count in its text)
                    sphere, text = m.markers
                    assert sphere.header.frame_id == C.FRAME_BASE and sphere.type == sphere.SPHERE
                    marked.append((stamp_ns(sphere), int(text.text.split()[1])))
                elif key == "monitor":
                    monitor.append({kv.key: kv.value for kv in m.status[0].values})
                else:
                    statuses.append({kv.key: kv.value for kv in m.status[0].values})

        for _ in range(400):  # steer into hazards: the hazard lidar as the goal
            seek = obs.copy()
            seek[:, 12:28] = obs[:, 28:44]
            action = goal_seeking_actions(seek, env.cfg)
            sent, hit = rule.filter(obs, action)
            want[int(env.last_stamp[0])] = (sent[0], bool(hit[0]))
            obs, _r, _t, _tr, info = env.step(action)  # the sim steps on the filter's command
            # the learner's side: the sim's row says what it received, so the env marks
            # exactly the steps the filter replaced (what a Collector prices and counts)
            assert bool(info["intervened"][0]) == bool(hit[0])
            drain()
        assert env.interventions == sum(h for _s, h in want.values())
        env.close()
        assert wait_until(lambda: (drain(), set(want) <= set(got))[1], 30), "a command was lost"
        for stamp, (sent, _hit) in want.items():
            assert np.allclose(got[stamp], sent, atol=1e-12), stamp
        hits = sum(h for _s, h in want.values())
        assert 0 < hits < len(want), hits  # it intervened, and not always
        assert wait_until(
            lambda: (drain(), bool(statuses) and int(statuses[-1]["commands"]) >= len(want))[1],
            30,
        )
        last = statuses[-1]
        assert int(last["interventions"]) == hits and last["blind"] == "0", last
        assert float(last["latency_us_max"]) > 0
        # Foxglove's markers: one per loop with an intervention, on a frame it intervened on,
        # the last one counting them all; and the monitor's status carries the count
        hit_stamps = {s for s, (_a, h) in want.items() if h}
        assert marked and {s for s, _n in marked} <= hit_stamps
        assert max(n for _s, n in marked) == hits
        assert wait_until(
            lambda: (drain(), bool(monitor) and monitor[-1]["filter_interventions"] == str(hits))[
                1
            ],
            30,
        ), monitor[-1:]
        node.destroy_node()
    assert procs.stop(filt) == 0 and procs.stop(sim) == 0 and procs.stop(mon) == 0


@pytest.mark.parametrize(
    "args, why",
    [
        (["-p", "rule:=critic"], "needs critic:=FILE"),
        (["-p", "rule:=critic-lidar"], "needs critic:=FILE"),
        (["-p", "rule:=critic", "-p", "critic:=/nonexistent/risk"], "cannot filter with critic"),
    ],
)
def test_the_filter_refuses_to_start_without_a_critic_it_can_use(ros, args, why):
    _, procs = ros
    p = procs.start("cmaml_ros.safety_filter", "--ros-args", *args)
    assert p.wait(timeout=120) == 2
    assert why in procs.output(p)


def test_the_filter_node_filters_a_batched_sims_cmd_batch_per_robot(ros):
    """A sim of three robots in lockstep: the commander's cmd_batch goes to the filter
    (cmd_batch_raw), which judges each robot's row on the observation of the frame it answers
    (a start frame's new episodes included) and sends cmd_batch. Every robot's command reaches
    the sim as the in-process rule sends it (the sim's rows say what it received, so the env
    marks exactly the robots the filter replaced), and the status counts per robot."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import PointCloud2

    from cmaml_ros.learner.vector_env import RosVectorEnv
    from cmaml_ros.ros.session import Inbox

    _, procs = ros
    b = 3
    sim = procs.start(
        "cmaml_ros.sim_node", "--ros-args", "-p", "suite:=env2", "-p", f"task:={TASK}",
        "-p", f"num_envs:={b}",
    )  # fmt: skip
    filt = procs.start(
        "cmaml_ros.safety_filter", "--ros-args", "-p", "rule:=lidar", "-p", f"num_envs:={b}"
    )
    procs.wait_ready(sim)
    procs.wait_ready(filt)
    with session():
        node = rclpy.create_node("filter_watch_batch")
        inbox = Inbox(node)
        inbox.subscribe("status", DiagnosticArray, "/" + C.SAFETY_FILTER, C.STATUS_QOS)
        env = RosVectorEnv([""], suite="env2", timeout_s=30.0)
        env.cmd_pubs[0] = env.node.create_publisher(PointCloud2, "/" + C.CMD_BATCH_RAW, C.CMD_QOS)
        assert wait_until(lambda: env.cmd_pubs[0].get_subscription_count() >= 1, 30)
        assert env.num_envs == b
        rule = LidarRule(env.cfg, margin_m=0.4)
        obs, _ = env.reset()
        hits, ended = 0, 0
        for _ in range(1005):  # steer into hazards, past the 1,000-step episodes' end
            seek = obs.copy()
            seek[:, 12:28] = obs[:, 28:44]
            action = goal_seeking_actions(seek, env.cfg)
            _sent, hit = rule.filter(obs, action)
            obs, _r, term, trunc, info = env.step(action)
            assert info["intervened"].tolist() == np.asarray(hit, dtype=bool).tolist()
            hits += int(np.sum(hit))
            ended += int((term | trunc).sum())
        env.close()
        assert ended >= b and 0 < hits < 1005 * b, (ended, hits)
        statuses = []

        def drain():
            statuses.extend(
                {kv.key: kv.value for kv in m.status[0].values} for _k, m in inbox.poll()
            )
            return statuses

        assert wait_until(
            lambda: bool(drain()) and int(statuses[-1]["commands"]) >= 1005 * b, 30
        ), statuses[-1:]
        assert int(statuses[-1]["interventions"]) == hits and statuses[-1]["blind"] == "0"
        node.destroy_node()
    assert procs.stop(filt) == 0 and procs.stop(sim) == 0
