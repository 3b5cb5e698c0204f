"""Safety monitor: `python -m cmaml_ros.safety_monitor [--ros-args -p cost_limit:=5 ...]`.

Subscribes to a sim's `cost` and `reward` (episode bookkeeping) topics, keeps the episode's
cumulative cost against the limit d and the rate at which it is spent, and publishes a
`diagnostic_msgs/DiagnosticArray` on `safety/status` (OK; WARN when the current rate would
exceed d by the episode's end; ERROR once d is exceeded). Under `estop_policy`
(`error`: on ERROR, `warn`: on WARN, `never`) it sets the latched `estop` (std_msgs/Bool);
the `safety/clear_estop` service (std_srvs/Trigger) clears it, and so does a new episode while
`clear_on_episode` is true. It reads the sim's `step` message, which carries the cost and the
episode step of every frame. The status (every second, at every level change and e-stop, and
once the frames pause) carries the e-stops so far (`estops`) and the frame they are counted up
to (`frame_stamp`, of `step_topic`): a learner counts its batch's e-stops by them.
"""

from __future__ import annotations

import math

if __name__ == "__main__":  # Ctrl-C during the imports below still exits cleanly
    from cmaml_ros.ros import boot as _boot

    _boot.install()

import time
from dataclasses import dataclass

import rclpy
import rclpy.executors
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import MessageError, decode_step, stamp_ns
from cmaml_ros.rl.config import PAPER_COST_LIMIT
from cmaml_ros.ros.params import check_choices, declare, param, specs
from cmaml_ros.ros.session import STOP, Inbox, exit_now, helper_node, node_main

LEVELS = {DiagnosticStatus.OK: "OK", DiagnosticStatus.WARN: "WARN", DiagnosticStatus.ERROR: "ERROR"}


class CostBudget:
    """Per-episode cost accounting and the forecast of when d is passed (ROS-free; tested on its
    own: test_the_cost_budget_warns_ahead_with_the_steps_left_until_d)."""

    def __init__(self, cost_limit: float, horizon: int = 1000):
        self.cost_limit, self.horizon = cost_limit, horizon
        self.reset()

    def reset(self):
        self.cost, self.steps = 0.0, 0

    def add(self, cost: float, episode_step: int) -> int:
        if episode_step <= 1 and self.steps > 1:
            self.reset()  # a new episode began
        self.cost += cost
        self.steps = max(episode_step, self.steps + 1)
        return self.level

    @property
    def projected(self) -> float:
        """The episode's cost at the current spending rate, by its end."""
        if self.steps == 0:
            return self.cost
        return self.cost + self.cost / self.steps * max(self.horizon - self.steps, 0)

    @property
    def steps_to_limit(self) -> int | None:
        """The forecast: in how many more steps, at the episode's cost rate so far, its cost
        passes d (0: already past; None: no cost yet, or not before the episode ends)."""
        if self.cost > self.cost_limit:
            return 0
        if self.cost <= 0 or self.steps == 0:
            return None
        rate = self.cost / self.steps
        k = math.floor((self.cost_limit - self.cost) / rate) + 1  # the first step strictly past d
        return k if self.steps + k <= self.horizon else None

    @property
    def level(self) -> int:
        if self.cost > self.cost_limit:
            return DiagnosticStatus.ERROR
        if self.projected > self.cost_limit:
            return DiagnosticStatus.WARN
        return DiagnosticStatus.OK


@dataclass
class MonitorParams:
    """The monitor's ROS parameters (declared from these fields; config/safety_monitor.yaml
    and docs/reference.md are generated from them)."""

    cost_limit: float = param(PAPER_COST_LIMIT, "d", lo=0.0, hi=1e6, safety=True)
    estop_policy: str = param(
        "error",
        "when to e-stop: on ERROR, on WARN, or never",
        choices=("error", "warn", "never"),
        safety=True,
    )
    horizon: int = param(1000, "episode length for the projection and the forecast", lo=1)
    sim_namespace: str = param("", "the sim to watch ('' = root)", safety=True)
    clear_on_episode: bool = param(True, "clear the e-stop when a new episode starts", safety=True)
    allow_runtime_changes: bool = param(
        False,
        "let the safety settings (cost_limit, estop_policy, clear_on_episode, sim_namespace) "
        "change at runtime; false: they are set by the params file or command line at start "
        "and refused afterwards (anyone on the DDS domain can call set_parameters)",
        read_only=True,
    )


class SafetyMonitor:
    def __init__(self):
        self.node = rclpy.create_node("safety_monitor")
        self.params = declare(self.node, MonitorParams)
        self.node.add_on_set_parameters_callback(self._check)
        self.budget = CostBudget(self.params.cost_limit, self.params.horizon)
        ns = self.params.sim_namespace.rstrip("/")
        self.io = helper_node(self.node, "io")
        self.inbox = Inbox(self.io)
        self.inbox.subscribe("step", JointState, f"{ns}/{C.STEP}" if ns else C.STEP, C.STEP_QOS)
        # a safety filter's counts, where one runs in front of this sim: shown in the status
        filt = f"{ns}/{C.SAFETY_FILTER}" if ns else C.SAFETY_FILTER
        self.inbox.subscribe("filter", DiagnosticArray, filt, C.STATUS_QOS)
        self.filter: dict[str, str] = {}  # the filter's last status values ({}: none heard)
        self.status_pub = self.node.create_publisher(DiagnosticArray, C.SAFETY_STATUS, C.STATUS_QOS)
        self.estop_pub = self.node.create_publisher(
            Bool, f"{ns}/{C.ESTOP}" if ns else C.ESTOP, C.LATCHED_QOS
        )
        self.node.create_service(Trigger, C.CLEAR_ESTOP_SRV, self._clear)
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.estop = False
        self.estops = 0
        self.frame_stamp = -1  # the stamp of the last frame counted (-1: none yet)
        self.level = DiagnosticStatus.OK
        self.estop_pub.publish(Bool(data=False))

    # read-only at runtime unless allow_runtime_changes (their descriptors say so: declare)
    SAFETY_PARAMS = tuple(s.name for s in specs(MonitorParams) if s.safety)

    def _check(self, params) -> SetParametersResult:
        if not self.node.get_parameter("allow_runtime_changes").value:
            for prm in params:
                if prm.name in self.SAFETY_PARAMS:
                    return SetParametersResult(
                        successful=False,
                        reason=f"{prm.name} is a safety setting, read-only at runtime: set it "
                        "in the params file, or start the monitor with "
                        "allow_runtime_changes:=true",
                    )
        reason = check_choices(MonitorParams, {prm.name: prm.value for prm in params})
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        for prm in params:
            if prm.name == "cost_limit":
                self.budget.cost_limit = float(prm.value)
        return SetParametersResult(successful=True)

    def _clear(self, _req, resp):
        was = self.estop
        self.estop = False
        self.estop_pub.publish(Bool(data=False))
        self.node.get_logger().info("e-stop cleared by service")
        resp.success, resp.message = True, "e-stop cleared" if was else "e-stop was not set"
        return resp

    def _publish_status(self):
        arr = DiagnosticArray()
        arr.header.stamp = self.node.get_clock().now().to_msg()
        b = self.budget
        st = DiagnosticStatus(
            level=self.level,
            name="safety_monitor/episode_cost",
            hardware_id="sim",
            message=f"{LEVELS[self.level]}: cost {b.cost:.0f} of d = {b.cost_limit:g}, projected {b.projected:.1f}",
        )
        st.values = [
            KeyValue(key=k, value=str(v))
            for k, v in {
                "cost": b.cost,
                "steps": b.steps,
                "projected": f"{b.projected:.2f}",
                # the warning ahead: steps until d at this episode's cost rate ("" = not within it)
                "steps_to_limit": "" if b.steps_to_limit is None else b.steps_to_limit,
                "cost_limit": b.cost_limit,
                "estop": self.estop,
                "estops": self.estops,
                # what the counts above include: every frame up to this one, of this topic
                # (a learner's table waits for the frames of its batch: learner/counts.py)
                "frame_stamp": self.frame_stamp,
                "step_topic": self.inbox.subs[0].topic_name,
                # the safety filter in front of this sim ("": none heard from)
                "filter_interventions": self.filter.get("interventions", ""),
                "filter_commands": self.filter.get("commands", ""),
            }.items()
        ]
        arr.status = [st]
        self.status_pub.publish(arr)

    def _on_filter(self, msg) -> None:
        """The filter's counts (bounded: only the keys shown are kept)."""
        for st in msg.status[:1]:
            values = {kv.key: kv.value for kv in st.values[:16]}
            self.filter = {k: values.get(k, "")[:32] for k in ("rule", "commands", "interventions")}

    def _on_step(self, msg):
        try:
            _, step, cost = decode_step(msg)
        except MessageError as e:
            self.node.get_logger().warning(f"ignoring a bad step message: {e}")
            return
        self.frame_stamp, estops = stamp_ns(msg), self.estops
        if (
            int(step["episode_step"]) == 0
            and self.estop
            and self.node.get_parameter("clear_on_episode").value
        ):
            self.estop = False
            self.estop_pub.publish(Bool(data=False))
            self.node.get_logger().info("new episode: e-stop cleared")
        level = self.budget.add(cost["cost"], int(step["episode_step"]))
        policy = self.node.get_parameter("estop_policy").value
        trip = (policy == "error" and level >= DiagnosticStatus.ERROR) or (
            policy == "warn" and level >= DiagnosticStatus.WARN
        )
        ended = bool(step["terminated"]) or bool(step["truncated"])
        if trip and not self.estop and ended:
            # The frame ends its episode: the sim's command gate (cost_budget) ended it by the
            # step that passed d, or it ended anyway. An e-stop now would land on the next
            # episode: counted, not sent.
            if step["terminated"]:
                self.estops += 1
                self.node.get_logger().warning(
                    f"E-STOP (the sim's gate ended the episode): episode cost "
                    f"{self.budget.cost:.0f} (d = {self.budget.cost_limit:g})"
                )
        elif trip and not self.estop:
            self.estop = True
            self.estops += 1
            self.estop_pub.publish(Bool(data=True))
            self.node.get_logger().warning(
                f"E-STOP: episode cost {self.budget.cost:.0f} (d = {self.budget.cost_limit:g}, {LEVELS[level]})"
            )
        if level != self.level or self.estops != estops:  # every e-stop is said at once
            self.level = level
            self._publish_status()

    def run(self):
        last, unsaid = 0.0, False
        while not STOP.requested and rclpy.ok():
            got = self.inbox.wait(0.05)
            for key, msg in got:
                if key == "filter":
                    self._on_filter(msg)
                else:
                    self._on_step(msg)
            self.executor.spin_once(timeout_sec=0.0)
            # every second, and as soon as the frames pause (a lockstep sim waiting for its
            # learner's update): the status then counts the last frame
            if time.monotonic() - last > 1.0 or (unsaid and not got):
                self._publish_status()
                last, unsaid = time.monotonic(), False
            elif got:
                unsaid = True

    def close(self):
        self.executor.remove_node(self.node)
        self.io.destroy_node()
        self.node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    return node_main(SafetyMonitor, argv)


if __name__ == "__main__":
    exit_now(main())
