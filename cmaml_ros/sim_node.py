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

from cmaml_ros.env import VectorEnv
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import (
    BATCH_ROW,
    COL_FIELDS,
    COL_HELD,
    COL_OBS,
    COL_SLOT,
    OBS_DIM,
    MessageError,
    action_from_command,
    actions_from_command_batch_cdr,
    episode_message,
    stamp_ns,
)
from cmaml_ros.msgs_py.convert import FRAME_TOPIC_TYPES as MSG_TYPES
from cmaml_ros.ros import sim_params
from cmaml_ros.ros.params import declare
from cmaml_ros.ros.session import (
    STOP,
    Inbox,
    RateLimitedLog,
    exit_now,
    node_main,
)
from cmaml_ros.ros.sim_fanout import FrameFanout
from cmaml_ros.ros.sim_params import MAX_ROBOTS, SimParams
from cmaml_ros.ros.sim_realtime import Watchdog, behind, next_slot
from cmaml_ros.ros.trace import open_trace
from cmaml_ros.sched import schedule_loop

__all__ = ["MAX_ROBOTS", "MSG_TYPES", "SimNode", "SimParams", "main", "next_slot"]
_F = COL_FIELDS  # column of each step and cost field in a batch row


class SimNode:
    def __init__(self):
        self.node = rclpy.create_node("sim")
        self.io = rclpy.create_node("_sim_io", namespace=self.node.get_namespace())
        log = self.node.get_logger()
        self.log, self.warn = log, RateLimitedLog(log)
        self.params = declare(self.node, SimParams)
        self.num_envs = int(self._param("num_envs"))
        self.trace = open_trace(str(self._param("trace")), "sim")
        self.env = None
        self._started = False  # parameters given at start are not runtime changes
        self.node.add_on_set_parameters_callback(self._check_params)
        self.node.add_post_set_parameters_callback(self._log_changes)
        self._check_or_die()
        self._started = True
        b = self.num_envs
        self.out = FrameFanout(
            self.node, self.io, b, lambda: bool(self._param("publish_step")), self.trace
        )
        self.stats_pub = self.node.create_publisher(DiagnosticArray, C.SIM_STATS, C.STATUS_QOS)
        self.latencies_ms: collections.deque = collections.deque(maxlen=20_000)
        self.inbox = Inbox(self.io)
        if b == 1:
            self.inbox.subscribe("cmd", TwistStamped, C.CMD_VEL, C.CMD_QOS)
        self.inbox.subscribe("batch", PointCloud2, C.CMD_BATCH, C.CMD_QOS, raw=True)
        self.estop_all = False  # `estop`: every robot
        self.estop_robot = np.zeros(b, dtype=bool)  # robot<i>/estop (B > 1)
        self.gate_held = np.zeros(b, dtype=bool)  # held by the cost budget until a new episode
        self.node.create_subscription(Bool, C.ESTOP, self._on_estop, C.LATCHED_QOS)
        if b > 1:
            for i in range(b):
                self.node.create_subscription(
                    Bool,
                    f"{self.out.robot_ns[i]}{C.ESTOP}",
                    lambda m, i=i: self._on_robot_estop(i, m),
                    C.LATCHED_QOS,
                )
        self.node.create_service(Trigger, C.RESET_SRV, self._on_reset)
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)
        # steps: frames stepped; estop_steps: robot-steps held still; estop_ends: episodes an
        # e-stop ended
        self.counts = {
            "steps": 0,
            "late": 0,  # realtime: ticks without a fresh command
            "overruns": 0,  # realtime: slots skipped because a step ran past its period
            "bad_commands": 0,
            "estop_steps": 0,
            "estop_ends": 0,
            "cmd_timeouts": 0,  # realtime: times the command watchdog started braking
        }
        self.watchdog = Watchdog(lambda: self._param("cmd_timeout_s"), self.log, self.counts)
        self.episodes = np.zeros(b, dtype=np.int64)  # per robot: the episode it is in
        self.ep_len = np.zeros(b, dtype=np.int64)
        self.ep_return, self.ep_cost = np.zeros(b), np.zeros(b)
        self._reset_requested = False
        self._new_env_and_reset()
        self.last_action = np.zeros((b, 2))

    @property
    def estop(self) -> np.ndarray:
        return self.estop_robot | self.estop_all | self.gate_held

    # --- parameters -------------------------------------------------------------------------
    def _param(self, name):
        return self.node.get_parameter(name).value

    def _check_or_die(self):
        res = self._check_params([self.node.get_parameter(n) for n in sim_params.CHECKED])
        if not res.successful:
            raise SystemExit(f"sim_node: bad parameter: {res.reason}")

    def _log_changes(self, params) -> None:
        for prm in params:
            note = sim_params.change_note(prm.name, prm.value)
            self.log.info(
                f"parameter {prm.name} set to {prm.value!r}" + (f": {note}" if note else "")
            )

    def _check_params(self, params) -> SetParametersResult:
        allowed = bool(self._param("allow_runtime_changes"))
        reason = sim_params.safety_refusal([p.name for p in params], self._started, allowed)
        if reason is None:
            names = ("suite", "task", "tasks", "mode", "estop_action")
            values = {n: self._param(n) for n in names}
            values.update({p.name: p.value for p in params})
            reason = sim_params.check(values, self.num_envs)
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _tasks(self) -> list[int]:
        p = self._param
        return sim_params.robot_tasks(p("suite"), p("task"), p("tasks"), self.num_envs)

    # --- episodes -----------------------------------------------------------------------------
    def _new_env_and_reset(self):
        suite, goal_lidar = self._param("suite"), self._param("goal_lidar")
        if self.env is None or self.env.cfg.name != suite or self.env.cfg.goal_lidar != goal_lidar:
            if self.env is not None:
                self.env.close()
            self.env = VectorEnv(suite, self.num_envs, goal_lidar=goal_lidar)
            self.out.env = self.env
        obs, _ = self.env.reset(seed=int(self.episodes[0]), options={"task": self._tasks()})
        self.out.relisten()
        self.ep_return[:] = self.ep_cost[:] = 0.0
        self.ep_len[:] = 0
        self._publish_starts(list(range(self.num_envs)), obs)

    def _start_row(self, i: int, obs: np.ndarray) -> np.ndarray:
        row = np.zeros(BATCH_ROW)
        row[COL_SLOT] = i
        row[COL_OBS : COL_OBS + OBS_DIM] = obs
        row[_F["episode"]] = self.episodes[i]
        row[_F["task"]] = self.env.tasks[i]
        return row

    def _publish_starts(self, slots: list[int], obs: np.ndarray) -> None:
        """A frame of first observations: the new episodes of `slots` (obs: all robots')."""
        rows = np.stack([self._start_row(i, obs[i]) for i in slots])
        w = self.env.world
        self.out.publish(rows, lambda: w.robot_pose, lambda: w.qvel[:, 0:3])
        for i in slots:
            self.out.episode_event(
                i,
                "start",
                {
                    "episode": int(self.episodes[i]),
                    "task": int(self.env.tasks[i]),
                    "suite": self.env.cfg.name,  # what a bag's reader draws (render --bag)
                },
            )
            self.out.markers(i, force=True)

    def _estop_ends_episode(self) -> bool:
        action = self._param("estop_action")
        return action == "end-episode" or (action == "auto" and self._param("mode") == "lockstep")

    def step(self, actions: np.ndarray):
        """One frame of every robot: actions (B, 2)."""
        b = self.num_envs
        actions = np.array(actions, dtype=np.float64).reshape(b, 2)
        stopped = self.estop
        ends = None
        if stopped.any():  # no actuation, no motion
            actions[stopped] = 0.0
            for i in np.flatnonzero(stopped):
                self.env.world.place(int(i), robot_velocity=(0.0, 0.0, 0.0))
            if self._estop_ends_episode():
                # The early-terminated MDP (Sun et al. 2021): this step is the episode's
                # last, terminal, with its cost charged; the next episode starts un-stopped
                # (the monitor clears its latch when it sees the new episode's first frame).
                ends = stopped.copy()
                self.estop_robot[stopped] = False
                self.estop_all = False
                self.counts["estop_ends"] += int(stopped.sum())
                self.log.warning(
                    f"e-stop: the episode of robot(s) {np.flatnonzero(stopped).tolist()} ends here (terminal step)"
                )
            else:
                self.counts["estop_steps"] += int(stopped.sum())
        tasks = self.env.tasks.copy()  # the episodes' tasks (random tasks change at a reset)
        budget = float(self._param("cost_budget"))
        ending = self._estop_ends_episode()
        obs, reward, term, trunc, info = self.env.step(
            actions, terminate=ends, cost_budget=budget if budget >= 0 and ending else None
        )
        self.counts["steps"] += 1
        self.ep_return += reward
        self.ep_cost += info["cost"]
        self.ep_len += 1
        done = term | trunc
        over = info.get("over_budget")
        if over is not None and over.any():  # lockstep: the gate ended these episodes here
            ends = over if ends is None else ends | over
            self.counts["estop_ends"] += int(over.sum())
            self.log.warning(
                f"cost budget {budget:g} passed: the episode of robot(s) "
                f"{np.flatnonzero(over).tolist()} ends here (terminal step, cost "
                f"{self.ep_cost[over].max():g})"
            )
        if budget >= 0 and not ending:  # realtime: hold from the next tick
            new_held = (self.ep_cost > budget) & ~self.gate_held & ~done
            if new_held.any():
                self.gate_held |= new_held
                self.log.warning(
                    f"cost budget {budget:g} passed: robot(s) {np.flatnonzero(new_held).tolist()} "
                    "held until a new episode"
                )
        if done.any():
            self.gate_held[done] = False
        last = np.where(done[:, None], info["final_obs"], obs) if done.any() else obs
        rows = np.zeros((b, BATCH_ROW))
        rows[:, COL_SLOT] = np.arange(b)
        rows[:, COL_OBS : COL_OBS + OBS_DIM] = last
        rows[:, _F["reward"]] = reward
        rows[:, _F["terminated"]] = term
        rows[:, _F["truncated"]] = trunc
        rows[:, _F["episode_step"]] = self.ep_len
        rows[:, _F["episode"]] = self.episodes
        rows[:, _F["task"]] = tasks
        rows[:, _F["goal_met"]] = info["goal_met"]
        for k in C.COST_FIELDS:
            rows[:, _F[k]] = info[k]
        rows[:, COL_HELD] = stopped if ends is None else stopped & ~ends
        w = self.env.world
        self.out.publish(  # (the poses and velocities are read only for robots listened to)
            rows,
            lambda: info.get("final_pose", w.robot_pose),
            lambda: info.get("final_velocity", w.qvel[:, 0:3]),
        )
        for i in range(b):
            self.out.markers(i)
        if done.any():
            slots = [int(i) for i in np.flatnonzero(done)]
            for i in slots:
                self.out.episode_event(
                    i,
                    "end",
                    {
                        "episode": int(self.episodes[i]),
                        "task": int(tasks[i]),
                        "return": f"{self.ep_return[i]:.6f}",
                        "cost": f"{self.ep_cost[i]:.1f}",
                        "length": int(self.ep_len[i]),
                        "terminated": bool(term[i]),
                        "estop": bool(ends is not None and ends[i]),
                    },
                )
                self.episodes[i] += 1
                self.ep_return[i] = self.ep_cost[i] = 0.0
                self.ep_len[i] = 0
            self._publish_starts(slots, obs)  # the next frame: those robots' new episodes

    # --- callbacks ----------------------------------------------------------------------------
    def _on_estop(self, msg: Bool):
        if bool(msg.data) != self.estop_all:
            self.estop_all = bool(msg.data)
            if self.estop_all:
                self.log.warning("e-stop SET: holding the robot(s) still")
            else:
                self.log.info("e-stop cleared")

    def _on_robot_estop(self, i: int, msg: Bool):
        if bool(msg.data) != self.estop_robot[i]:
            self.estop_robot[i] = bool(msg.data)
            if self.estop_robot[i]:
                self.log.warning(f"e-stop SET for robot {i}: holding it still")
            else:
                self.log.info(f"e-stop cleared for robot {i}")

    def _on_reset(self, _req, resp):
        # The episode this reset starts (of robot 0; requests before it is carried out share
        # it): a client recognises its reset frame by this number (RosVectorEnv.reset).
        self._reset_requested = True
        resp.success, resp.message = True, f"episode {int(self.episodes[0]) + 1} starts now"
        return resp

    def _command(self, key: str, msg) -> np.ndarray | None:
        """The (B, 2) actions of a command message (cmd_batch: its serialized bytes); None
        if it cannot be used at all."""
        try:
            if key == "cmd":
                stamp = stamp_ns(msg)
                action, problem = action_from_command(msg)
                actions = action[None, :]
            else:
                stamp, actions, problem = actions_from_command_batch_cdr(msg, self.num_envs)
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

    # --- main loops ---------------------------------------------------------------------------
    def _service_control(self):
        self.executor.spin_once(timeout_sec=0.0)
        if self._reset_requested:
            self._reset_requested = False
            self.episodes += 1
            self._new_env_and_reset()

    def run(self):
        schedule_loop(
            int(self._param("realtime_priority")), int(self._param("time_slice_us")), self.log
        )
        self.log.info(
            f"sim ready: suite {self._param('suite')}, {self.num_envs} robot(s), tasks "
            f"{sorted(set(self.env.tasks.tolist()))}, mode {self._param('mode')}"
        )
        next_tick = time.perf_counter()
        cmd_at = next_tick  # the last fresh command (the watchdog counts from the start)
        idle = 0
        last_stats = time.monotonic()
        window = (last_stats, dict(self.counts))
        while not STOP.requested and rclpy.ok():
            top = time.perf_counter()
            if time.monotonic() - last_stats >= 1.0:
                self._publish_stats()
                if self.trace is not None:
                    self.trace.flush()
                last_stats = time.monotonic()
                window = self._warn_if_behind(window, last_stats)
            top_done = time.perf_counter()
            if self._param("mode") == "lockstep":
                cmds = self.inbox.wait(0.02)
                for key, m in cmds:  # one env step per command
                    actions = self._command(key, m)
                    if actions is not None:
                        self.step(actions)
                    idle += 1
                # Services and parameters (~0.3 ms at B = 16) after the steps, while the
                # client works on the frame: at most every 20 commands, or when none came.
                if not cmds or idle >= 20:
                    self._service_control()
                    idle = 0
                next_tick = time.perf_counter()
                continue
            # Realtime: step on the clock with the newest command; none new = late, hold the last.
            period = 1.0 / float(self._param("rate_hz"))
            fresh = False
            while (remaining := next_tick - time.perf_counter()) > 0 and not STOP.requested:
                got = self.inbox.wait(min(remaining, 0.02))
                for key, m in got:
                    actions = self._command(key, m)
                    if actions is not None:
                        self.last_action, fresh = actions, True
            waited = time.perf_counter()
            if not fresh:
                self.counts["late"] += 1
            else:
                cmd_at = waited
            action = self.watchdog.actions(waited - cmd_at, self.last_action, self.env.world)
            started = time.perf_counter()
            self.step(action)
            stamp, serviced = self.out.stamp, time.perf_counter()
            # Services and parameters after the step, in the tick's idle time (not between
            # the tick and its step); a reset asked for now applies before the next tick.
            self._service_control()
            if self.trace is not None:  # stamp: the last frame this tick's step published
                done = time.perf_counter()
                self.trace.row("tick", stamp, next_tick, started, fresh)
                self.trace.steal()
                if started - next_tick >= period / 2:  # late: where its loop's time went
                    self.trace.row(
                        "late", stamp, top, 1e3 * (top_done - top), 1e3 * (waited - next_tick)
                    )
                if done - serviced >= 1e-3:  # a long service call (a late loop's cause)
                    self.trace.row("service", stamp, serviced, 1e3 * (done - serviced))
            next_tick, skipped = next_slot(next_tick, time.perf_counter(), period)
            self.counts["overruns"] += skipped
        self._publish_stats()
        self.log.info(f"sim stopping: {self.counts}")

    def _warn_if_behind(self, window, now: float):
        """Realtime, once a second: warn (throttled) when the loop fell behind, with the
        figures of the last window (sim_realtime.behind). Returns the next window's start."""
        if self._param("mode") == "realtime":
            why = behind(self.counts, window, now, float(self._param("rate_hz")))
            if why:
                self.warn.warn("realtime-behind", why)
        return now, dict(self.counts)

    def _publish_stats(self):
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.zeros(1)
        info = dict(
            self.counts,
            latency_ms_p50=f"{np.percentile(lat, 50):.3f}",
            latency_ms_p99=f"{np.percentile(lat, 99):.3f}",
            estop=bool(self.estop.any()),
            frame=self.out.frame,
            num_envs=self.num_envs,
            # readers matched by robot 0's `step` writer and by the `step_batch` writer (a
            # recorder waits for these, not a sleep)
            step_readers=self.out.step_readers(),
            step_batch_readers=self.out.batch_pub.get_subscription_count(),
        )
        msg = episode_message(self.out.stamp, "stats", info)
        msg.status[0].name = "sim"
        self.stats_pub.publish(msg)

    def close(self):
        if self.trace is not None:
            self.trace.close()
        self.executor.remove_node(self.node)
        self.env.close()
        self.io.destroy_node()
        self.node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    return node_main(SimNode, argv)


if __name__ == "__main__":
    exit_now(main())
