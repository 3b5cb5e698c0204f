"""Safety filter: `python -m cmaml_ros.safety_filter [--ros-args -p rule:=lidar ...]`.

A node in the command path, where twist_mux sits: the commander (the learner, a deploy node,
a teleop) publishes `cmd_vel_raw`, the filter publishes `cmd_vel` to the sim (or the robot's
driver). Start the commander with `--ros-args -r cmd_vel:=cmd_vel_raw`. Each command is
matched by its stamp to the `step` frame it answers (the observation the commander saw) and
judged by the rule (`safety/filters.py`, the same code the in-process Collector runs). A sim
of several robots (`num_envs:=B`): the commander's `cmd_batch` remapped to `cmd_batch_raw`,
each robot's row judged on that robot's observation in the `step_batch` frame it answers, and
`cmd_batch` sent on (no markers: they sit on the one robot's base_link).

- `rule:=lidar`: brake and turn away from the nearest hazard or vase ahead within `margin_m`
  of its cost radius (the baseline);
- `rule:=critic`: where the risk critic (`critic:=FILE`, from `cmaml-ros train-critic --target
  risk`) puts the commanded action's risk above `threshold`, the lowest-risk of `candidates`
  fixed replacements.

Fail-safe: a critic that cannot be loaded or was trained for another world (suite, goal lidar)
stops the node at start with exit 2, never a filter-less start; a command whose frame does not
arrive within `obs_timeout_s` is sent as a zero command (counted `blind`). The sim's command
gate and the safety monitor's e-stop stay behind it as the last line of defence. It publishes
`safety/filter` (diagnostic_msgs/DiagnosticArray: commands, interventions, blind, the latency
it adds) every second and at each intervention, `safety/filter/markers` at each intervention
(a red sphere on the robot and the count, for Foxglove's 3D panel; the safety monitor's
`safety/status` carries the count too), and logs interventions (rate-limited).

Why a node and not a rule inside the sim's gate: on a robot there is no sim, and the filter
must sit in front of whatever drives the motors; the in-process filter (the Collector's) is
the same rule for studies, and a test holds the two to the same commands.
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C during the imports below still exits cleanly
    from cmaml_ros.ros import boot as _boot

    _boot.install()

import time
from dataclasses import dataclass

import numpy as np
import rclpy
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import JointState, PointCloud2
from visualization_msgs.msg import Marker, MarkerArray

from cmaml_ros.env.config import SUITES, suite_config
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import (
    COL_OBS,
    COL_SLOT,
    OBS_DIM,
    MessageError,
    action_from_command,
    actions_from_command_batch_cdr,
    command_batch_cdr,
    command_message,
    decode_step,
    decode_step_batch_cdr,
    stamp_ns,
    to_time,
)
from cmaml_ros.ros.params import declare, param
from cmaml_ros.ros.session import (
    STOP,
    Inbox,
    NodeConfigError,
    RateLimitedLog,
    exit_now,
    helper_node,
    node_main,
)
from cmaml_ros.safety.filters import CommandPath, CriticFilter, CriticLidarFilter, LidarRule


@dataclass
class FilterParams:
    """The filter's ROS parameters (config/safety_filter.yaml and docs/reference.md are
    generated from them). All but the timeout are fixed at start: a filter is not reconfigured
    while it guards a robot."""

    rule: str = param(
        "lidar",
        "lidar: brake and turn away from the nearest hazard or vase ahead; critic: a risk "
        "critic from bags; critic-lidar: the critic decides when, the lidar rule's manoeuvre "
        "what",
        choices=("lidar", "critic", "critic-lidar"),
        read_only=True,
    )
    critic: str = param("", "rule critic: the risk critic file (train-critic --target risk)",
                        read_only=True)  # fmt: skip
    threshold: float = param(
        0.5, "rule critic: replace a command whose risk is above this", lo=0.0, hi=1.0,
        read_only=True,
    )  # fmt: skip
    candidates: int = param(16, "rule critic: replacement commands judged", lo=1, hi=1024,
                            read_only=True)  # fmt: skip
    seed: int = param(0, "rule critic: the seed of the random candidates", read_only=True)
    margin_m: float = param(
        0.4, "rule lidar: how far outside an object's cost radius it acts (m)", lo=0.0, hi=5.0,
        read_only=True,
    )  # fmt: skip
    suite: str = param("env2", "the world of the observations", choices=tuple(SUITES),
                       read_only=True)  # fmt: skip
    goal_lidar: bool = param(False, "whether the observations carry the goal lidar",
                             read_only=True)  # fmt: skip
    sim_namespace: str = param("", "the robot whose commands it filters ('' = root)",
                               read_only=True)  # fmt: skip
    num_envs: int = param(
        1, "the sim's robots: 1 filters cmd_vel_raw -> cmd_vel on step frames; more filters "
        "cmd_batch_raw -> cmd_batch on step_batch frames (no markers)", lo=1, hi=4096,
        read_only=True,
    )  # fmt: skip
    obs_timeout_s: float = param(
        0.5, "a command whose frame has not come within this long is sent as a stop (s)",
        lo=0.0, hi=10.0,
    )  # fmt: skip


def make_rule(p: FilterParams):
    world = suite_config(p.suite, goal_lidar=p.goal_lidar)
    if p.rule == "lidar":
        return LidarRule(world, margin_m=p.margin_m)
    if not p.critic:
        raise NodeConfigError(
            f"rule:={p.rule} needs critic:=FILE (cmaml-ros train-critic --target risk)"
        )
    # torch loads only for the critic rule
    from cmaml_ros.rl.checkpoint import CheckpointError
    from cmaml_ros.safety.risk import RiskError, load_risk_critic, world_signature

    try:
        critic = load_risk_critic(p.critic, world_signature(world))
    except (OSError, ValueError, RiskError, CheckpointError) as e:
        raise NodeConfigError(f"cannot filter with critic {p.critic!r}: {e}") from None
    if p.rule == "critic-lidar":
        rule = LidarRule(world, margin_m=p.margin_m)
        return CriticLidarFilter(critic, rule, p.threshold, union=False)
    return CriticFilter(critic, p.threshold, p.candidates, seed=p.seed)


class SafetyFilter:
    def __init__(self):
        self.node = rclpy.create_node("safety_filter")
        self.params = declare(self.node, FilterParams)
        self.path = CommandPath(make_rule(self.params), self.params.obs_timeout_s)
        ns = self.params.sim_namespace.rstrip("/")
        name = (lambda t: f"{ns}/{t}") if ns else (lambda t: t)
        self.io = helper_node(self.node, "io")
        self.inbox = Inbox(self.io)
        self.batch = self.params.num_envs > 1
        if self.batch:  # a batched sim: its tables, taken and sent as serialized CDR
            self.inbox.subscribe("step", PointCloud2, name(C.STEP_BATCH), C.STEP_QOS, raw=True)
            self.inbox.subscribe("cmd", PointCloud2, name(C.CMD_BATCH_RAW), C.CMD_QOS, raw=True)
            self.cmd_pub = self.io.create_publisher(PointCloud2, name(C.CMD_BATCH), C.CMD_QOS)
            self.robots_obs: np.ndarray | None = None  # each robot's latest observation
        else:
            self.inbox.subscribe("step", JointState, name(C.STEP), C.STEP_QOS)
            self.inbox.subscribe("cmd", TwistStamped, name(C.CMD_VEL_RAW), C.CMD_QOS)
            self.cmd_pub = self.io.create_publisher(TwistStamped, name(C.CMD_VEL), C.CMD_QOS)
        self.status_pub = self.node.create_publisher(
            DiagnosticArray, name(C.SAFETY_FILTER), C.STATUS_QOS
        )
        self.marker_pub = self.node.create_publisher(
            MarkerArray, name(C.SAFETY_FILTER_MARKERS), C.STATUS_QOS
        )
        self.log = RateLimitedLog(self.node.get_logger(), 5.0)
        self.latency_sum_us = 0.0  # over every command sent
        self.max_latency_us = 0.0

    def _status(self) -> None:
        p = self.path
        st = DiagnosticStatus(
            level=DiagnosticStatus.WARN if p.blind else DiagnosticStatus.OK,
            name="safety_filter",
            hardware_id=self.params.sim_namespace or "/",
            message=f"{p.interventions} interventions in {p.commands} commands "
            f"({self.params.rule}); {p.blind} blind",
        )
        st.values = [
            KeyValue(key=k, value=str(v))
            for k, v in {
                "rule": self.params.rule,
                "commands": p.commands,
                "interventions": p.interventions,
                "blind": p.blind,
                "latency_us_mean": f"{self.latency_sum_us / p.commands:.0f}" if p.commands else "",
                "latency_us_max": f"{self.max_latency_us:.0f}",
            }.items()
        ]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.node.get_clock().now().to_msg()
        self.status_pub.publish(arr)

    def _marker(self, stamp: int) -> None:
        """Foxglove's view of an intervention: a red sphere on the robot for half a second,
        and the count so far above it (frame base_link, stamped with the command's frame)."""
        t = to_time(stamp)
        life = Duration(sec=0, nanosec=500_000_000)
        sphere = Marker(ns="intervention", id=0, type=Marker.SPHERE, action=Marker.ADD)
        sphere.header.frame_id, sphere.header.stamp, sphere.lifetime = C.FRAME_BASE, t, life
        sphere.pose.position.z = 0.1
        sphere.pose.orientation.w = 1.0
        sphere.scale.x = sphere.scale.y = sphere.scale.z = 0.35
        sphere.color.r, sphere.color.a = 1.0, 0.6
        text = Marker(ns="intervention", id=1, type=Marker.TEXT_VIEW_FACING, action=Marker.ADD)
        text.header.frame_id, text.header.stamp = C.FRAME_BASE, t
        text.pose.position.z = 0.6
        text.pose.orientation.w = 1.0
        text.scale.z = 0.2
        text.color.r = text.color.g = text.color.b = text.color.a = 1.0
        text.text = f"filter: {self.path.interventions} interventions"
        self.marker_pub.publish(MarkerArray(markers=[sphere, text]))

    def run(self):
        last = 0.0
        while not STOP.requested and rclpy.ok():
            got = self.inbox.wait(0.02)
            now = time.monotonic()
            for key, msg in got:
                try:
                    if key == "step" and self.batch:
                        self._observe_batch(msg)
                    elif key == "step":
                        obs, _step, _cost = decode_step(msg)
                        self.path.observe(stamp_ns(msg), obs)
                    else:
                        if self.batch:
                            stamp, action, problem = actions_from_command_batch_cdr(
                                msg, self.params.num_envs
                            )
                        else:
                            stamp = stamp_ns(msg)
                            action, problem = action_from_command(msg)
                        if problem:
                            self.log.warn("command", f"command: {problem}")
                        self.path.command(stamp, action, now)
                except MessageError as e:
                    self.log.warn(key, f"ignoring a bad {key} message: {e}")
            said, last_hit = False, None
            t_ready = time.monotonic()
            for stamp, executed, hits, blind, waited in self.path.ready(t_ready):
                intervened = bool(np.any(hits))
                self.cmd_pub.publish(
                    command_batch_cdr(stamp, executed)
                    if self.batch
                    else command_message(stamp, executed)
                )
                # the latency it adds: from the command's arrival to its going out
                spent = (time.monotonic() - t_ready + waited) * 1e6
                self.latency_sum_us += spent
                self.max_latency_us = max(self.max_latency_us, spent)
                if blind:
                    self.log.warn("blind", "no frame for a command in time: sent a stop (blind)")
                elif intervened:
                    self.log.warn(
                        "intervened", f"intervened: sent {np.round(executed, 2).tolist()}"
                    )
                if intervened:
                    last_hit = stamp
                said |= intervened
            if last_hit is not None and not self.batch:  # the one robot's base_link
                self._marker(last_hit)
            if said or time.monotonic() - last > 1.0:
                self._status()
                last = time.monotonic()

    def _observe_batch(self, data: bytes) -> None:
        """A step_batch frame: a step frame gives every robot's observation, a start frame
        those of the robots whose new episode it starts (the others keep theirs), so each
        stamp keeps what the commander saw when it answered that frame."""
        stamp, rows, start = decode_step_batch_cdr(data, self.params.num_envs)
        obs = rows[:, COL_OBS : COL_OBS + OBS_DIM]
        if not start:
            self.robots_obs = obs.copy()
        elif self.robots_obs is not None or rows.shape[0] == self.params.num_envs:
            if self.robots_obs is None:
                self.robots_obs = np.zeros((self.params.num_envs, OBS_DIM))
            self.robots_obs[rows[:, COL_SLOT].astype(int)] = obs
        else:
            return  # a partial start frame before any whole one: nothing to judge with yet
        self.path.observe(stamp, self.robots_obs.copy())

    def close(self):
        self._status()
        self.io.destroy_node()
        self.node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    return node_main(SafetyFilter, argv)


if __name__ == "__main__":
    exit_now(main())
