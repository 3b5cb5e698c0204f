"""ROS 2 node around B point-goal robots: `python -m cmaml_ros.sim_node [--ros-args ...]`.

Parameters (declared, typed, validated; settable at run time unless noted):
  num_envs (B robots in this process, on the in-process VectorEnv; read-only), suite
  (env1|env2), task (a task id for every robot; applies at the next reset), tasks (one id
  per robot, overrides task; [] = use task), mode (lockstep|realtime), rate_hz (realtime
  rate, 1..500), goal_lidar (bool, next reset), publish_step, estop_action, realtime_priority,
  time_slice_us, trace (realtime: a per-tick CSV, ros/trace.py; read-only).
Publishes every frame, all with the same stamp: step_batch (every robot in one message),
and per robot while someone listens: step, lidar/{goal,hazards,vases}, imu, velocimeter,
magnetometer, reward, cost, pose, odom, episode events, markers (in `robot<i>/` when
B > 1); /clock. Subscribes cmd_batch (all robots) and, with one robot, cmd_vel
(TwistStamped); estop (Bool, latched: every robot) and, when B > 1, robot<i>/estop; serves
`reset` (Trigger: every robot starts a new episode). Lockstep: one env step per command
message. Realtime: one step per tick, holding the last command when none arrived (counted
as late) up to `cmd_timeout_s`, then braking every robot to zero velocity until a command
comes (counted as cmd_timeouts); a step that runs past its period skips the slots it took
(counted as overruns).
Episodes restart by themselves in the same step (the VectorEnv's auto-reset).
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
from geometry_msgs.msg import TwistStamped
from rcl_interfaces.msg import SetParametersResult
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import FRAME_TOPIC_TYPES as MSG_TYPES
from cmaml_ros.msgs_py.convert import (
    MessageError,
    decode_command,
    sim_stats_message,
)
from cmaml_ros.ros.params import declare
from cmaml_ros.ros.sched import schedule_loop
from cmaml_ros.ros.session import (
    STOP,
    Inbox,
    RateLimitedLog,
    exit_now,
    helper_node,
    node_main,
)
from cmaml_ros.ros.trace import open_trace
from cmaml_ros.sim import params as sim_params
from cmaml_ros.sim.fanout import FrameFanout
from cmaml_ros.sim.fleet import Fleet, Frame, new_counts
from cmaml_ros.sim.loop import LoopPorts, run_loop
from cmaml_ros.sim.params import MAX_ROBOTS, SimParams
from cmaml_ros.sim.realtime import Watchdog, behind, next_slot

__all__ = ["MAX_ROBOTS", "MSG_TYPES", "SimNode", "SimParams", "main", "next_slot"]


class SimNode:
    def __init__(self):
        self.node = rclpy.create_node("sim")
        self.io = helper_node(self.node, "io")  # /_sim_io, or /_sim2_io for -r __node:=sim2
        log = self.node.get_logger()
        self.log, self.warn = log, RateLimitedLog(log)
        self.params = declare(self.node, SimParams)
        self.num_envs = b = int(self._param("num_envs"))
        self.trace = open_trace(str(self._param("trace")), "sim")
        self._started = False  # parameters given at start are not runtime changes
        self.node.add_on_set_parameters_callback(self._check_params)
        self.node.add_post_set_parameters_callback(self._log_changes)
        res = self._check_params([self.node.get_parameter(n) for n in sim_params.CHECKED])
        if not res.successful:
            raise SystemExit(f"sim_node: bad parameter: {res.reason}")
        self._started = True
        self.out = FrameFanout(
            self.node, self.io, b, lambda: bool(self._param("publish_step")), self.trace
        )
        self.stats_pub = self.node.create_publisher(DiagnosticArray, C.SIM_STATS, C.STATUS_QOS)
        self.latencies_ms: collections.deque = collections.deque(maxlen=20_000)
        self.inbox = Inbox(self.io)
        if b == 1:
            self.inbox.subscribe("cmd", TwistStamped, C.CMD_VEL, C.CMD_QOS)
        self.inbox.subscribe("batch", PointCloud2, C.CMD_BATCH, C.CMD_QOS, raw=True)
        self.counts = new_counts()
        self.fleet = Fleet(b, self.log, self.counts)
        self.node.create_subscription(
            Bool, C.ESTOP, lambda m: self.fleet.set_estop(m.data), C.LATCHED_QOS
        )
        for i in range(b if b > 1 else 0):
            topic = f"{self.out.robot_ns[i]}{C.ESTOP}"
            cb = lambda m, i=i: self.fleet.set_estop(m.data, robot=i)  # noqa: E731
            self.node.create_subscription(Bool, topic, cb, C.LATCHED_QOS)
        self.node.create_service(Trigger, C.RESET_SRV, self._on_reset)
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.watchdog = Watchdog(lambda: self._param("cmd_timeout_s"), self.log, self.counts)
        self._reset_requested = False
        self._new_env_and_reset()

    @property
    def env(self):
        return self.fleet.env

    # --- parameters -------------------------------------------------------------------------
    def _param(self, name):
        return self.node.get_parameter(name).value

    def mode(self) -> str:
        return self._param("mode")

    def rate_hz(self) -> float:
        return float(self._param("rate_hz"))

    def _log_changes(self, params) -> None:
        for prm in params:
            note = sim_params.change_note(prm.name, prm.value)
            self.log.info(
                f"parameter {prm.name} set to {prm.value!r}" + (f": {note}" if note else "")
            )

    def _check_params(self, params) -> SetParametersResult:
        reason = sim_params.check_update(
            {p.name: p.value for p in params}, self._param, self._started, self.num_envs
        )
        return SetParametersResult(successful=reason is None, reason=reason or "")

    # --- frames -------------------------------------------------------------------------------
    def _new_env_and_reset(self):
        p = self._param
        tasks = sim_params.robot_tasks(p("suite"), p("task"), p("tasks"), self.num_envs)
        frame = self.fleet.reset(p("suite"), p("goal_lidar"), tasks)
        self.out.env = self.fleet.env
        self.out.relisten()
        self._publish(frame)

    def _publish(self, frame: Frame) -> None:
        """A frame out: its rows, then its episode ends and the next frame of new starts."""
        self.out.publish(frame.rows, frame.poses, frame.velocities)
        for i in range(self.num_envs) if frame.obs is not None else ():
            self.out.markers(i)
        for i, info in frame.ended:
            self.out.episode_event(i, "end", info)
        if frame.obs is not None and frame.started:  # the next frame: those robots' new episodes
            frame = self.fleet.starts(frame.started, frame.obs)
            self.out.publish(frame.rows, frame.poses, frame.velocities)
        for i in frame.started:
            self.out.episode_event(i, "start", self.fleet.start_info(i))
            self.out.markers(i, force=True)

    def step(self, actions: np.ndarray) -> None:
        """One frame of every robot: actions (B, 2)."""
        action = self._param("estop_action")
        ends = action == "end-episode" or (action == "auto" and self.mode() == "lockstep")
        self._publish(self.fleet.step(actions, ends, float(self._param("cost_budget"))))

    def world(self):
        return self.fleet.env.world

    def stamp(self) -> int:
        return self.out.stamp

    # --- commands and services ----------------------------------------------------------------
    def _on_reset(self, _req, resp):
        # The episode this reset starts (of robot 0; requests before it is carried out share
        # it): a client recognises its reset frame by this number (RosVectorEnv.reset).
        self._reset_requested = True
        resp.success, resp.message = True, f"episode {int(self.fleet.episodes[0]) + 1} starts now"
        return resp

    def commands(self, timeout_s: float) -> list:
        """The (B, 2) actions of each command that arrived within timeout_s (None for one
        that cannot be used at all)."""
        return [self._command(key, m) for key, m in self.inbox.wait(timeout_s)]

    def _command(self, key: str, msg) -> np.ndarray | None:
        try:
            stamp, actions, problem = decode_command(key == "batch", msg, self.num_envs)
        except MessageError as e:
            self.counts["bad_commands"] += 1
            self.warn.warn("shape", f"{C.CMD_BATCH}: {e}; ignored")
            return None
        sent = self.out.published_at.get(stamp)
        now = time.perf_counter()
        if sent is not None:  # command latency: frame published -> its command received
            self.latencies_ms.append((now - sent) * 1e3)
        if self.trace is not None:
            self.trace.row("cmd_in", stamp, now, (now - sent) * 1e3 if sent is not None else -1)
        if problem:
            self.counts["bad_commands"] += 1
            self.warn.warn(problem.split()[0], f"{key}: {problem}")  # one rate limit per kind
        return actions

    def service_control(self):
        self.executor.spin_once(timeout_sec=0.0)
        if self._reset_requested:
            self._reset_requested = False
            self.fleet.episodes += 1
            self._new_env_and_reset()

    # --- the loop -----------------------------------------------------------------------------
    def run(self):
        schedule_loop(
            int(self._param("realtime_priority")), int(self._param("time_slice_us")), self.log
        )
        self.log.info(
            f"sim ready: suite {self._param('suite')}, {self.num_envs} robot(s), tasks "
            f"{sorted(set(self.env.tasks.tolist()))}, mode {self.mode()}"
        )
        run_loop(
            LoopPorts(
                num_envs=self.num_envs,
                mode=self.mode,
                rate_hz=self.rate_hz,
                commands=self.commands,
                step=self.step,
                service_control=self.service_control,
                every_second=self.every_second,
                counts=self.counts,
                brake=lambda since, last: self.watchdog.actions(since, last, self.world()),
                stamp=self.stamp,
                running=lambda: not STOP.requested and rclpy.ok(),
                trace=self.trace,
            )
        )
        self._publish_stats()
        self.log.info(f"sim stopping: {self.counts}")

    def every_second(self, window, now: float):
        """Stats out, the trace flushed, and in realtime a warning (throttled) when the loop
        fell behind, with the figures of the last window. Returns the next window's start."""
        self._publish_stats()
        if self.trace is not None:
            self.trace.flush()
        if self.mode() == "realtime" and (why := behind(self.counts, window, now, self.rate_hz())):
            self.warn.warn("realtime-behind", why)
        return now, dict(self.counts)

    def _publish_stats(self):
        msg = sim_stats_message(
            self.out.stamp,
            self.counts,
            self.latencies_ms,
            estop=bool(self.fleet.estop.any()),
            frame=self.out.frame,
            num_envs=self.num_envs,
            # readers matched by robot 0's `step` writer and by the `step_batch` writer (a
            # recorder waits for these, not a sleep)
            step_readers=self.out.step_readers(),
            step_batch_readers=self.out.batch_pub.get_subscription_count(),
        )
        self.stats_pub.publish(msg)

    def close(self):
        if self.trace is not None:
            self.trace.close()
        self.executor.remove_node(self.node)
        self.fleet.close()
        self.io.destroy_node()
        self.node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    return node_main(SimNode, argv)


if __name__ == "__main__":
    exit_now(main())
