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
from dataclasses import dataclass

import numpy as np
import rclpy
import rclpy.executors
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import TwistStamped
from rcl_interfaces.msg import SetParametersResult
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2
from std_msgs.msg import Bool, String
from std_srvs.srv import Trigger
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from cmaml_ros.env import SUITES, VectorEnv, task_suite
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import (
    BATCH_ROW,
    COL_FIELDS,
    COL_HELD,
    COL_OBS,
    COL_SLOT,
    OBS_DIM,
    Frame,
    MessageError,
    action_from_command,
    actions_from_command_batch_cdr,
    clock_message,
    episode_message,
    frame_messages,
    layout_markers,
    stamp_ns,
    step_batch_cdr,
    to_time,
)
from cmaml_ros.msgs_py.convert import FRAME_TOPIC_TYPES as MSG_TYPES
from cmaml_ros.msgs_py.tf import frame_prefixes, tf_message, tf_static_message
from cmaml_ros.msgs_py.urdf import robot_urdf
from cmaml_ros.ros.params import declare, param
from cmaml_ros.ros.session import (
    STOP,
    Inbox,
    RateLimitedLog,
    exit_now,
    node_main,
)
from cmaml_ros.ros.trace import open_trace
from cmaml_ros.sched import SLICE_RANGE_US, TIME_SLICE_US, schedule_loop

MAX_ROBOTS = 256
# The per-robot topics of a batched sim are made when a subscriber appears on the graph;
# the graph is looked at this often (and the subscription counts refreshed).
LISTEN_REFRESH_S = 0.5
_F = COL_FIELDS  # column of each step and cost field in a batch row


def next_slot(tick: float, now: float, period: float) -> tuple[float, int]:
    """The realtime loop's next tick after the one at `tick`, and the slots skipped: when a
    step ran past its period, the slots it took are skipped (overruns) rather than stepped
    back to back on a command that cannot be fresh yet; the sim's time then falls behind
    the wall clock by as many periods."""
    nxt = tick + period
    if now <= nxt:
        return nxt, 0
    skipped = int((now - nxt) // period) + 1
    return nxt + skipped * period, skipped


@dataclass
class SimParams:
    """The sim's ROS parameters (declared from these fields; config/sim_node.yaml and
    docs/reference.md are generated from them)."""

    num_envs: int = param(
        1,
        "robots in this sim (B), stepped together on the in-process VectorEnv; B > 1 puts "
        "each robot's topics in robot<i>/",
        lo=1,
        hi=MAX_ROBOTS,
        read_only=True,
    )
    suite: str = param("env2", "task suite", choices=tuple(sorted(SUITES)))
    task: int = param(
        -1,
        "task id (layout seed) of every robot; -1: the suite's first held-out task",
        lo=-1,
        hi=10_000,
    )
    tasks: list = param(
        [-1], "one task id per robot (num_envs of them); [-1]: every robot runs `task`"
    )
    mode: str = param(
        "lockstep",
        "lockstep: one step per command; realtime: its own clock at rate_hz",
        choices=("lockstep", "realtime"),
    )
    rate_hz: float = param(50.0, "realtime step rate", lo=1.0, hi=500.0)
    allow_runtime_changes: bool = param(
        False,
        "let the safety settings (cost_budget, cmd_timeout_s, estop_action) change at "
        "runtime; false: set at start only (anyone on the DDS domain can call "
        "set_parameters)",
        read_only=True,
    )
    cost_budget: float = param(
        -1.0,
        "the command gate: a robot whose episode cost passes this gets no more commands this "
        "episode; in lockstep (estop_action auto / end-episode) the step that passes it ends "
        "the episode, terminal, so an e-stopped episode costs at most budget + 1; in realtime "
        "(hold) the robot is held from the next tick until a new episode. Set it to the "
        "monitor's d; -1: off",
        lo=-1.0,
        hi=1e6,
    )
    cmd_timeout_s: float = param(
        0.5,
        "realtime: with no fresh command for this long, the sim brakes every robot to zero "
        "velocity (a dead commander must not leave the robot driving: robot drivers and "
        "ros2_control stop after ~0.5 s), counts it and resumes on the next command; 0: hold "
        "the last command forever",
        lo=0.0,
        hi=60.0,
    )
    goal_lidar: bool = param(False, "publish the goal lidar (false: latent goal)")
    publish_step: bool = param(
        True,
        "publish the `step` message (false: only the standard topics, as a robot without "
        "our message would)",
    )
    estop_action: str = param(
        "auto",
        "what an e-stop does: end-episode (the step is terminal, its cost charged, the next "
        "episode starts; the early-terminated MDP), hold (the robot stands still until "
        "cleared), auto (end-episode in lockstep, hold in realtime)",
        choices=("auto", "end-episode", "hold"),
    )
    realtime_priority: int = param(
        0,
        "SCHED_FIFO priority of the stepping loop, 1..99 (0: off; where the OS refuses, a "
        "warning and normal priority)",
        lo=0,
        hi=99,
        read_only=True,
    )
    time_slice_us: int = param(
        TIME_SLICE_US,
        "the stepping loop's fair-scheduler time slice in us, 100..100000 (Linux >= 6.12, no "
        "privilege needed; sched.py): a short one lets the loop preempt CPU-bound work when "
        "it wakes (no effect measured here: docs/ros.md); 0: the kernel's",
        lo=0,
        hi=SLICE_RANGE_US[1],
        read_only=True,
    )
    trace: str = param(
        "", "realtime: write a per-tick trace to this CSV (ros/trace.py; '': off)", read_only=True
    )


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
        # Per-robot publishers, (slot, topic) -> publisher (topics: MSG_TYPES, EPISODE,
        # MARKERS). One robot: all made now, at the sim's namespace (as a robot's driver
        # would). B robots: made under robot<i>/ once someone subscribes (see _listened).
        self.pubs: dict[tuple[int, str], object] = {}
        self._robot_ns = [""] if b == 1 else [C.ROBOT_NS.format(i) + "/" for i in range(b)]
        self._wanted: dict[str, tuple[int, str]] = {}
        for i, pre in enumerate(self._robot_ns):
            for t in (*MSG_TYPES, C.EPISODE, C.MARKERS):
                self._wanted[self.io.resolve_topic_name(pre + t)] = (i, t)
        if b == 1:
            for key in self._wanted.values():
                self._make_pub(key)
        self.batch_pub = self.io.create_publisher(PointCloud2, C.STEP_BATCH, C.STEP_PUB_QOS)
        self.clock_pub = self.io.create_publisher(Clock, C.CLOCK, C.STEP_PUB_QOS)
        self._markers_at: list = [None] * b  # per robot: the goal and vases last published
        self.stats_pub = self.node.create_publisher(DiagnosticArray, C.SIM_STATS, C.STATUS_QOS)
        # the robot's URDF, latched (robot_state_publisher's topic): RViz / Foxglove draw it
        self.description_pub = self.node.create_publisher(
            String, C.ROBOT_DESCRIPTION, C.LATCHED_QOS
        )
        self.description_pub.publish(String(data=robot_urdf()))
        # the frame tree (msgs_py/tf.py): static once, latched; odom -> base_link per frame
        # while /tf has a reader
        self.tf_prefixes = frame_prefixes(b)
        self.tf_pub = self.io.create_publisher(TFMessage, C.TF, C.TF_QOS)
        self.tf_static_pub = self.node.create_publisher(TFMessage, C.TF_STATIC, C.TF_STATIC_QOS)
        self.tf_static_pub.publish(tf_static_message(to_time(0), self.tf_prefixes))
        self._tf_listened = False
        self.published_at: dict[int, float] = {}
        self._listened_at = -1.0
        self._listened_robots: dict[int, list[str]] = {}
        self._batch_listened = self._clock_listened = False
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
                    f"{self._robot_ns[i]}{C.ESTOP}",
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
        self.braking = False  # realtime: the watchdog is braking (no fresh command)
        self.frame = 0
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
        res = self._check_params(
            [
                self.node.get_parameter(n)
                for n in ("suite", "task", "tasks", "mode", "rate_hz", "goal_lidar", "estop_action")
            ]
        )
        if not res.successful:
            raise SystemExit(f"sim_node: bad parameter: {res.reason}")

    # What a change means, said where an operator steering the sim reads it.
    _CHANGE_NOTES = {
        "task": "each robot starts it at its next episode",
        "tasks": "each robot starts its task at its next episode",
        "suite": "the world is rebuilt at the next reset",
        "mode": None,
    }

    def _log_changes(self, params) -> None:
        for prm in params:
            if prm.name == "mode":
                note = (
                    "stepping on its own clock at rate_hz; a late command holds the last one"
                    if prm.value == "realtime"
                    else "one step per command"
                )
            else:
                note = self._CHANGE_NOTES.get(prm.name)
            self.log.info(
                f"parameter {prm.name} set to {prm.value!r}" + (f": {note}" if note else "")
            )

    SAFETY_PARAMS = ("cost_budget", "cmd_timeout_s", "estop_action")

    def _check_params(self, params) -> SetParametersResult:
        if self._started and not self._param("allow_runtime_changes"):
            for prm in params:
                if prm.name in self.SAFETY_PARAMS:
                    return SetParametersResult(
                        successful=False,
                        reason=f"{prm.name} is a safety setting, read-only at runtime: set it "
                        "in the params file, or start the sim with allow_runtime_changes:=true",
                    )
        values = {n: self._param(n) for n in ("suite", "task", "tasks", "mode")}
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
        tasks = list(values["tasks"])
        if not all(isinstance(t, int) and not isinstance(t, bool) for t in tasks):
            return SetParametersResult(successful=False, reason="tasks must be integers")
        if tasks != [-1] and len(tasks) != self.num_envs:
            return SetParametersResult(
                successful=False,
                reason=f"tasks must name {self.num_envs} task(s), one per robot, or be [-1]; "
                f"got {len(tasks)}",
            )
        for task in [values["task"], *tasks]:
            if task != -1:
                try:
                    task_suite(values["suite"]).check(task)
                except ValueError as e:
                    return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def _tasks(self) -> list[int]:
        suite = task_suite(self._param("suite"))
        t = self._param("task")
        t = suite.heldout[0] if t == -1 else t
        tasks = list(self._param("tasks"))
        tasks = [t] * self.num_envs if tasks == [-1] else tasks
        return [t if x == -1 else int(x) for x in tasks]

    # --- publishers ---------------------------------------------------------------------------
    def _make_pub(self, key: tuple[int, str]):
        i, t = key
        name = self._robot_ns[i] + t
        if t == C.EPISODE:
            pub = self.io.create_publisher(DiagnosticArray, name, C.STATUS_QOS)
        elif t == C.MARKERS:
            pub = self.io.create_publisher(MarkerArray, name, C.LATCHED_QOS)
        else:
            pub = self.io.create_publisher(MSG_TYPES[t], name, C.STEP_PUB_QOS)
        self.pubs[key] = pub
        if t == C.MARKERS and self.env is not None:
            self._publish_markers(i, force=True)
        return pub

    def _listened(self) -> dict[int, list[str]]:
        """Per robot, the frame topics with subscribers (refreshed every LISTEN_REFRESH_S):
        nobody listening, nothing built. A batched sim makes a robot's publisher when the
        graph first shows that topic (someone subscribed)."""
        now = time.monotonic()
        if now - self._listened_at > LISTEN_REFRESH_S:
            if self.num_envs > 1:
                for name, _types in self.io.get_topic_names_and_types():
                    key = self._wanted.get(name)
                    if key is not None and key not in self.pubs:
                        self._make_pub(key)
            listened: dict[int, list[str]] = {}
            for (i, t), pub in self.pubs.items():
                if t in MSG_TYPES and pub.get_subscription_count() > 0:
                    if t != C.STEP or self._param("publish_step"):
                        listened.setdefault(i, []).append(t)
            self._listened_robots = listened
            self._batch_listened = self.batch_pub.get_subscription_count() > 0
            self._clock_listened = self.clock_pub.get_subscription_count() > 0
            self._tf_listened = self.tf_pub.get_subscription_count() > 0
            self._listened_at = now
        return self._listened_robots

    # --- episodes -----------------------------------------------------------------------------
    def _new_env_and_reset(self):
        suite, goal_lidar = self._param("suite"), self._param("goal_lidar")
        if self.env is None or self.env.cfg.name != suite or self.env.cfg.goal_lidar != goal_lidar:
            if self.env is not None:
                self.env.close()
            self.env = VectorEnv(suite, self.num_envs, goal_lidar=goal_lidar)
        obs, _ = self.env.reset(seed=int(self.episodes[0]), options={"task": self._tasks()})
        self._listened_at = -1.0  # an episode's first frame goes to every reader there is now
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
        self._publish(rows, lambda: w.robot_pose, lambda: w.qvel[:, 0:3])
        for i in slots:
            self._episode_event(
                i,
                "start",
                {
                    "episode": int(self.episodes[i]),
                    "task": int(self.env.tasks[i]),
                    "suite": self.env.cfg.name,  # what a bag's reader draws (render --bag)
                },
            )
            self._publish_markers(i, force=True)

    def _episode_event(self, i: int, event: str, info: dict) -> None:
        pub = self.pubs.get((i, C.EPISODE))
        if pub is not None:
            pub.publish(episode_message(self._stamp(), event, info))

    def _vases(self, i: int) -> np.ndarray:
        w = self.env.world
        qp = w.index.vase_qpos
        return w.qpos[i][qp[:, :3]] if len(qp) else np.zeros((0, 3))  # x, y, yaw

    def _publish_markers(self, i: int, force: bool = False) -> None:
        """Robot i's layout on `markers` (latched): at every reset, and when the goal
        respawns or a vase has moved more than 1 cm since the last message."""
        pub = self.pubs.get((i, C.MARKERS))
        if pub is None:
            return
        w, cfg = self.env.world, self.env.cfg
        goal, vases = w.goal_xy[i].copy(), self._vases(i)
        if not force and self._markers_at[i] is not None:
            g0, v0 = self._markers_at[i]
            if np.array_equal(goal, g0) and (
                not len(vases) or np.abs(vases[:, :2] - v0[:, :2]).max() <= 0.01
            ):
                return
        self._markers_at[i] = (goal, vases)
        pub.publish(
            layout_markers(
                self._stamp(),
                w.hazards_xy[i],
                cfg.hazard_size_m,
                vases,
                cfg.vase_half_size_m,
                goal,
                cfg.goal_size_m,
            )
        )

    def _stamp(self) -> int:
        return round(self.frame * self.env.cfg.dt_s * 1e9)

    def _publish(self, rows: np.ndarray, poses, velocities) -> None:
        """One frame (a new stamp): the batch message and each listened robot's topics.
        poses, velocities: functions giving every robot's (B, 3) pose (x, y, yaw) and
        velocity, called only when some robot's topics are listened to."""
        self.frame += 1
        stamp = self._stamp()
        listened = self._listened()
        published = time.perf_counter()  # (the command latency counts from here)
        if self._batch_listened:
            self.batch_pub.publish(step_batch_cdr(stamp, rows))  # serialized (convert.py)
        max_dist = self.env.cfg.lidar_max_dist_m
        if listened or self._tf_listened:
            poses, velocities = poses(), velocities()
        if self._tf_listened:
            robots = [int(r) for r in rows[:, COL_SLOT]]
            self.tf_pub.publish(tf_message(to_time(stamp), poses, self.tf_prefixes, robots))
        if listened:
            for row in rows:
                i = int(row[COL_SLOT])
                topics = listened.get(i)
                if not topics:
                    continue
                f = Frame(
                    row[COL_OBS : COL_OBS + OBS_DIM],
                    float(row[_F["reward"]]),
                    {k: float(row[_F[k]]) for k in C.COST_FIELDS},
                    bool(row[_F["terminated"]]),
                    bool(row[_F["truncated"]]),
                    int(row[_F["episode_step"]]),
                    int(row[_F["episode"]]),
                    int(row[_F["task"]]),
                    bool(row[_F["goal_met"]]),
                    tuple(float(v) for v in poses[i]),
                    tuple(float(v) for v in velocities[i]),
                )
                for topic, msg in frame_messages(f, stamp, max_dist, topics).items():
                    self.pubs[(i, topic)].publish(msg)
        if self._clock_listened:
            self.clock_pub.publish(clock_message(stamp))
        self.published_at[stamp] = published
        if self.trace is not None:
            self.trace.row("pub", stamp, published)
        if len(self.published_at) > 256:
            self.published_at.pop(next(iter(self.published_at)))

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
        self._publish(  # (the poses and velocities are read only for robots listened to)
            rows,
            lambda: info.get("final_pose", w.robot_pose),
            lambda: info.get("final_velocity", w.qvel[:, 0:3]),
        )
        for i in range(b):
            self._publish_markers(i)
        if done.any():
            slots = [int(i) for i in np.flatnonzero(done)]
            for i in slots:
                self._episode_event(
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
        sent = self.published_at.get(stamp)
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
            action = self._watchdog(waited - cmd_at)
            started = time.perf_counter()
            self.step(action)
            stamp, serviced = self._stamp(), time.perf_counter()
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

    def _watchdog(self, since_command_s: float) -> np.ndarray:
        """The realtime actions: the last command, or the brake once no fresh command came for
        cmd_timeout_s (logged once per stop and once when commands resume)."""
        timeout = float(self._param("cmd_timeout_s"))
        if timeout > 0 and since_command_s > timeout:
            if not self.braking:
                self.braking = True
                self.counts["cmd_timeouts"] += 1
                self.log.warning(
                    f"no fresh command for {timeout:g} s: braking every robot to zero velocity"
                )
            return self._brake()
        if self.braking:
            self.braking = False
            self.log.info("commands resumed: driving again")
        return self.last_action

    def _brake(self) -> np.ndarray:
        """Actions that stop every robot: forward force against its forward speed (saturating
        above 5 cm/s, proportional below), the yaw servo at zero rate."""
        w = self.env.world
        yaw = w.robot_pose[:, 2]
        vel = w.qvel[:, 0:2]
        forward = vel[:, 0] * np.cos(yaw) + vel[:, 1] * np.sin(yaw)
        return np.column_stack([np.clip(-forward / 0.05, -1.0, 1.0), np.zeros_like(forward)])

    def _warn_if_behind(self, window, now: float):
        """Realtime, once a second: warn (throttled) when the loop kept less than 95% of
        rate_hz, skipped slots, or more than 10% of its ticks brought no fresh command; with
        the figures of the last window. Returns the next window's start."""
        t0, c0 = window
        if self._param("mode") == "realtime" and now > t0:
            rate, hz = (
                (self.counts["steps"] - c0["steps"]) / (now - t0),
                float(self._param("rate_hz")),
            )
            ticks = max(1, self.counts["steps"] - c0["steps"])
            late = self.counts["late"] - c0["late"]
            skipped = self.counts["overruns"] - c0["overruns"]
            commanded = late < ticks  # late ticks matter when someone commands at all
            if rate < 0.95 * hz or skipped or (commanded and late > 0.1 * ticks):
                self.warn.warn(
                    "realtime-behind",
                    f"realtime: {rate:.1f} Hz of {hz:g} over the last {now - t0:.1f} s, "
                    f"{skipped} slot(s) skipped by overruns, {late} of {ticks} ticks without a "
                    "fresh command",
                )
        return now, dict(self.counts)

    def _publish_stats(self):
        lat = np.array(self.latencies_ms) if self.latencies_ms else np.zeros(1)
        info = dict(
            self.counts,
            latency_ms_p50=f"{np.percentile(lat, 50):.3f}",
            latency_ms_p99=f"{np.percentile(lat, 99):.3f}",
            estop=bool(self.estop.any()),
            frame=self.frame,
            num_envs=self.num_envs,
            # readers matched by robot 0's `step` writer and by the `step_batch` writer (DDS
            # delivers a reliable sample only to readers matched when it is written: a
            # recorder waits for this, not a sleep)
            step_readers=(
                self.pubs[(0, C.STEP)].get_subscription_count() if (0, C.STEP) in self.pubs else 0
            ),
            step_batch_readers=self.batch_pub.get_subscription_count(),
        )
        msg = episode_message(self._stamp(), "stats", info)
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
