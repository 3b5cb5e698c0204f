"""ROS 2 node around one point-goal env: `python -m cmaml_ros.sim_node [--ros-args ...]`.

Parameters (declared, typed, validated; settable at run time):
  suite (env1|env2), task (a task id of the suite; applies at the next reset), mode
  (lockstep|realtime), rate_hz (realtime rate, 1..500), goal_lidar (bool, next reset).
Publishes every frame, all with the same stamp: lidar/{goal,hazards,vases}, imu,
velocimeter, magnetometer, reward, cost, pose, odom, episode events, /clock.
Subscribes cmd_vel (TwistStamped) and estop (Bool, latched); serves `reset` (Trigger).
Lockstep: one env step per command. Realtime: one step per tick, holding the last command
when none arrived (counted as late). Episodes restart by themselves: the frame after an
episode's last is the next episode's first.
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C during the imports below still exits cleanly
    from cmaml_ros.ros import boot as _boot

    _boot.install()

import collections
import time

import numpy as np
import rclpy
import rclpy.executors
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from nav_msgs.msg import Odometry
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Imu, JointState, LaserScan, MagneticField
from std_msgs.msg import Bool
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from cmaml_ros.env import SUITES, PointGoalEnv, task_suite
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import (
    Frame,
    action_from_command,
    clock_message,
    episode_message,
    frame_messages,
    layout_markers,
    stamp_ns,
)
from cmaml_ros.ros.session import STOP, Inbox, RateLimitedLog, exit_now, node_main

MSG_TYPES = {
    C.STEP: JointState,
    C.LIDAR_GOAL: LaserScan,
    C.LIDAR_HAZARDS: LaserScan,
    C.LIDAR_VASES: LaserScan,
    C.IMU: Imu,
    C.VELOCIMETER: Vector3Stamped,
    C.MAGNETOMETER: MagneticField,
    C.REWARD: JointState,
    C.COST: JointState,
    C.POSE: PoseStamped,
    C.ODOM: Odometry,
}


class SimNode:
    def __init__(self):
        self.node = rclpy.create_node("sim")
        self.io = rclpy.create_node("sim_io", namespace=self.node.get_namespace())
        log = self.node.get_logger()
        self.log, self.warn = log, RateLimitedLog(log)
        p = self.node.declare_parameter
        p("suite", "env2", ParameterDescriptor(description="task suite: env1 | env2"))
        p(
            "task",
            -1,
            ParameterDescriptor(
                description="task id (layout seed); -1: the suite's first held-out task",
                integer_range=[IntegerRange(from_value=-1, to_value=10_000, step=1)],
            ),
        )
        p("mode", "lockstep", ParameterDescriptor(description="lockstep | realtime"))
        p(
            "rate_hz",
            50.0,
            ParameterDescriptor(
                description="realtime step rate",
                floating_point_range=[FloatingPointRange(from_value=1.0, to_value=500.0)],
            ),
        )
        p(
            "goal_lidar",
            False,
            ParameterDescriptor(description="publish the goal lidar (False: latent goal)"),
        )
        p(
            "publish_step",
            True,
            ParameterDescriptor(
                description="publish the `step` message (False: only the standard topics, as a "
                "robot without our message would)"
            ),
        )
        p(
            "estop_action",
            "auto",
            ParameterDescriptor(
                description="what an e-stop does: end-episode (the step is terminal, its cost "
                "charged, the next episode starts; the early-terminated MDP), hold (the robot "
                "stands still until cleared), auto (end-episode in lockstep, hold in realtime)"
            ),
        )
        self.node.add_on_set_parameters_callback(self._check_params)
        self._check_or_die()
        self.pubs = {
            t: self.io.create_publisher(MSG_TYPES[t], t, C.STEP_PUB_QOS) for t in MSG_TYPES
        }
        self.clock_pub = self.io.create_publisher(Clock, C.CLOCK, C.STEP_PUB_QOS)
        self.episode_pub = self.io.create_publisher(DiagnosticArray, C.EPISODE, C.STATUS_QOS)
        self.markers_pub = self.io.create_publisher(MarkerArray, C.MARKERS, C.LATCHED_QOS)
        self._markers_at: tuple[np.ndarray, np.ndarray] | None = None  # goal, vases published
        self.stats_pub = self.node.create_publisher(DiagnosticArray, C.SIM_STATS, C.STATUS_QOS)
        self.published_at: dict[int, float] = {}
        self._listened_at, self._listened_topics, self._clock_listened = -1.0, [], False
        self.latencies_ms: collections.deque = collections.deque(maxlen=20_000)
        self.inbox = Inbox(self.io)
        self.inbox.subscribe("cmd", TwistStamped, C.CMD_VEL, C.CMD_QOS)
        self.node.create_subscription(Bool, C.ESTOP, self._on_estop, C.LATCHED_QOS)
        self.node.create_service(Trigger, C.RESET_SRV, self._on_reset)
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.estop = False
        # estop_steps: steps held still; estop_ends: episodes an e-stop ended
        self.counts = {"steps": 0, "late": 0, "bad_commands": 0, "estop_steps": 0, "estop_ends": 0}
        self.frame = 0
        self.episode = 0
        self.env = None
        self._reset_requested = False
        self._new_env_and_reset()
        self.last_action = np.zeros(2)

    # --- parameters -------------------------------------------------------------------------
    def _param(self, name):
        return self.node.get_parameter(name).value

    def _check_or_die(self):
        res = self._check_params(
            [
                self.node.get_parameter(n)
                for n in ("suite", "task", "mode", "rate_hz", "goal_lidar", "estop_action")
            ]
        )
        if not res.successful:
            raise SystemExit(f"sim_node: bad parameter: {res.reason}")

    def _check_params(self, params) -> SetParametersResult:
        values = {n: self._param(n) for n in ("suite", "task", "mode")}
        values.update({p.name: p.value for p in params})
        if values["suite"] not in SUITES:
            return SetParametersResult(
                successful=False, reason=f"suite must be one of {sorted(SUITES)}"
            )
        if values["mode"] not in ("lockstep", "realtime"):
            return SetParametersResult(successful=False, reason="mode must be lockstep or realtime")
        action = values.get("estop_action", self._param("estop_action"))
        if action not in ("auto", "end-episode", "hold"):
            return SetParametersResult(
                successful=False, reason="estop_action must be auto, end-episode or hold"
            )
        task = values["task"]
        if task != -1:
            try:
                task_suite(values["suite"]).check(task)
            except ValueError as e:
                return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def _task(self) -> int:
        t = self._param("task")
        return task_suite(self._param("suite")).heldout[0] if t == -1 else t

    # --- episodes -----------------------------------------------------------------------------
    def _new_env_and_reset(self):
        suite, goal_lidar = self._param("suite"), self._param("goal_lidar")
        if self.env is None or self.env.cfg.name != suite or self.env.cfg.goal_lidar != goal_lidar:
            if self.env is not None:
                self.env.close()
            self.env = PointGoalEnv(suite, goal_lidar=goal_lidar)
        obs, _ = self.env.reset(seed=self.episode, options={"task": self._task()})
        self._listened_at = -1.0  # an episode's first frame goes to every reader there is now
        self.ep_return = self.ep_cost = 0.0
        self.ep_len = 0
        zero_cost = dict.fromkeys(C.COST_FIELDS, 0.0)
        self._publish(
            Frame(
                obs,
                0.0,
                zero_cost,
                False,
                False,
                0,
                self.episode,
                self.env.task,
                False,
                self._pose(),
                self._velocity(),
            )
        )
        self.episode_pub.publish(
            episode_message(
                self._stamp(), "start", {"episode": self.episode, "task": self.env.task}
            )
        )
        self._publish_markers(force=True)

    def _vases(self) -> np.ndarray:
        w = self.env.world
        qp = w.index.vase_qpos
        return w.qpos[0][qp[:, :3]] if len(qp) else np.zeros((0, 3))  # x, y, yaw

    def _publish_markers(self, force: bool = False) -> None:
        """The layout on `markers` (latched): at every reset, and when the goal respawns or a
        vase has moved more than 1 cm since the last message."""
        w, cfg = self.env.world, self.env.cfg
        goal, vases = w.goal_xy[0].copy(), self._vases()
        if not force and self._markers_at is not None:
            g0, v0 = self._markers_at
            if np.array_equal(goal, g0) and (
                not len(vases) or np.abs(vases[:, :2] - v0[:, :2]).max() <= 0.01
            ):
                return
        self._markers_at = (goal, vases)
        self.markers_pub.publish(
            layout_markers(
                self._stamp(),
                w.hazards_xy[0],
                cfg.hazard_size_m,
                vases,
                cfg.vase_half_size_m,
                goal,
                cfg.goal_size_m,
            )
        )

    def _pose(self):
        return tuple(float(v) for v in self.env.world.robot_pose[0])

    def _velocity(self):
        return tuple(float(v) for v in self.env.world.qvel[0, 0:3])

    def _stamp(self) -> int:
        return round(self.frame * self.env.cfg.dt_s * 1e9)

    def _listened(self) -> list[str]:
        """Topics with subscribers (refreshed every 0.5 s): nobody listening, nothing built."""
        now = time.monotonic()
        if now - self._listened_at > 0.5:
            self._listened_topics = [
                t
                for t, p in self.pubs.items()
                if p.get_subscription_count() > 0 and (t != C.STEP or self._param("publish_step"))
            ]
            self._clock_listened = self.clock_pub.get_subscription_count() > 0
            self._listened_at = now
        return self._listened_topics

    def _publish(self, f: Frame):
        self.frame += 1
        stamp = self._stamp()
        topics = self._listened()
        for topic, msg in frame_messages(f, stamp, self.env.cfg.lidar_max_dist_m, topics).items():
            self.pubs[topic].publish(msg)
        if self._clock_listened:
            self.clock_pub.publish(clock_message(stamp))
        self.published_at[stamp] = time.perf_counter()
        if len(self.published_at) > 256:
            self.published_at.pop(next(iter(self.published_at)))

    def _estop_ends_episode(self) -> bool:
        action = self._param("estop_action")
        return action == "end-episode" or (action == "auto" and self._param("mode") == "lockstep")

    def step(self, action: np.ndarray):
        ends = False
        if self.estop:  # no actuation, no motion
            action = np.zeros(2)
            self.env.world.place(0, robot_velocity=(0.0, 0.0, 0.0))
            if self._estop_ends_episode():
                # The early-terminated MDP (Sun et al. 2021): this step is the episode's
                # last, terminal, with its cost charged; the next episode starts un-stopped
                # (the monitor clears its latch when it sees the new episode's first frame).
                ends, self.estop = True, False
                self.counts["estop_ends"] += 1
                self.log.warning("e-stop: the episode ends here (terminal step)")
            else:
                self.counts["estop_steps"] += 1
        obs, reward, term, trunc, info = self.env.step(action)
        term = term or ends
        self._publish_markers()
        self.counts["steps"] += 1
        self.ep_return += reward
        self.ep_cost += info["cost"]
        self.ep_len += 1
        cost = {k: float(info[k]) for k in C.COST_FIELDS}
        self._publish(
            Frame(
                obs,
                reward,
                cost,
                term,
                trunc,
                self.ep_len,
                self.episode,
                self.env.task,
                bool(info["goal_met"]),
                self._pose(),
                self._velocity(),
            )
        )
        if term or trunc:
            self.episode_pub.publish(
                episode_message(
                    self._stamp(),
                    "end",
                    {
                        "episode": self.episode,
                        "task": self.env.task,
                        "return": f"{self.ep_return:.6f}",
                        "cost": f"{self.ep_cost:.1f}",
                        "length": self.ep_len,
                        "terminated": term,
                        "estop": ends,
                    },
                )
            )
            self.episode += 1
            self._new_env_and_reset()

    # --- callbacks ----------------------------------------------------------------------------
    def _on_estop(self, msg: Bool):
        if bool(msg.data) != self.estop:
            self.estop = bool(msg.data)
            if self.estop:
                self.log.warning("e-stop SET: holding the robot still")
            else:
                self.log.info("e-stop cleared")

    def _on_reset(self, _req, resp):
        # The episode this reset starts (requests before it is carried out share it): a client
        # recognises its reset frame by this number (RosVectorEnv.reset).
        self._reset_requested = True
        resp.success, resp.message = True, f"episode {self.episode + 1} starts now"
        return resp

    def _command(self, msg: TwistStamped) -> np.ndarray:
        sent = self.published_at.get(stamp_ns(msg))
        if sent is not None:  # command latency: frame published -> its command received
            self.latencies_ms.append((time.perf_counter() - sent) * 1e3)
        action, problem = action_from_command(msg)
        if problem:
            self.counts["bad_commands"] += 1
            self.warn.warn(problem.split()[0], f"cmd_vel: {problem}")  # one rate limit per kind
        return action

    # --- main loops ---------------------------------------------------------------------------
    def _service_control(self):
        self.executor.spin_once(timeout_sec=0.0)
        if self._reset_requested:
            self._reset_requested = False
            self.episode += 1
            self._new_env_and_reset()

    def run(self):
        self.log.info(
            f"sim ready: suite {self._param('suite')}, task {self.env.task}, mode {self._param('mode')}"
        )
        next_tick = time.perf_counter()
        idle = 0
        last_stats = time.monotonic()
        while not STOP.requested and rclpy.ok():
            if time.monotonic() - last_stats >= 1.0:
                self._publish_stats()
                last_stats = time.monotonic()
            if self._param("mode") == "lockstep":
                cmds = [m for _k, m in self.inbox.wait(0.02)]
                if not cmds or idle >= 20:
                    self._service_control()
                    idle = 0
                for m in cmds:  # one env step per command
                    self.step(self._command(m))
                    idle += 1
                next_tick = time.perf_counter()
                continue
            # Realtime: step on the clock with the newest command; none new = late, hold the last.
            period = 1.0 / float(self._param("rate_hz"))
            fresh = False
            while (remaining := next_tick - time.perf_counter()) > 0 and not STOP.requested:
                got = self.inbox.wait(min(remaining, 0.02))
                if got:
                    self.last_action, fresh = self._command(got[-1][1]), True
            self._service_control()
            if not fresh:
                self.counts["late"] += 1
            self.step(self.last_action)
            next_tick += period
            if time.perf_counter() - next_tick > 5 * period:  # far behind: resynchronise, no burst
                next_tick = time.perf_counter() + period
        self._publish_stats()
        self.log.info(f"sim stopping: {self.counts}")

    def _publish_stats(self):
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.zeros(1)
        info = dict(
            self.counts,
            latency_ms_p50=f"{np.percentile(lat, 50):.3f}",
            latency_ms_p99=f"{np.percentile(lat, 99):.3f}",
            estop=self.estop,
            frame=self.frame,
            # readers matched by the step writer (DDS delivers a reliable sample only to
            # readers matched when it is written: a recorder waits for this, not a sleep)
            step_readers=self.pubs[C.STEP].get_subscription_count(),
        )
        msg = episode_message(self._stamp(), "stats", info)
        msg.status[0].name = "sim"
        self.stats_pub.publish(msg)

    def close(self):
        self.executor.remove_node(self.node)
        self.env.close()
        self.io.destroy_node()
        self.node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    return node_main(SimNode, argv)


if __name__ == "__main__":
    exit_now(main())
