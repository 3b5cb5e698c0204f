"""The deploy node as a managed lifecycle node: `python -m cmaml_ros.deploy_node`.

What a robot developer expects of a node that drives a robot (REP 2002, rclpy's lifecycle):
- unconfigured -> **configure**: loads the policy (`policy`: a run directory, an init or a
  checkpoint, as `finetune --init`; with `trusted_keys`, only one a trusted key signed),
  validates it against the suite's observation size, and
  subscribes to the robot's `step` frames; a policy that cannot be loaded fails the transition
  with the reason in the log, and the node stays unconfigured;
- inactive -> **activate**: answers every frame with the policy's mean action on `cmd_vel`
  (a lifecycle publisher: nothing goes out while inactive); the newest frame that came while
  inactive is answered at once, so a lockstep sim goes on;
- active -> **deactivate**: one zero command (stamped with the newest frame), then silence:
  the robot stops; **cleanup** drops the policy; **shutdown** from any state.
`policy:=wander` drives with a scripted explorer instead (for recording bags that meet
hazards: `launch/record.launch.yaml`), and `max_commands` ends the node after that many
commands, the robot stopped. Policies published on `policy` (latched; validated, a bad one rejected) replace the loaded one
while configured. Topics are relative: `-r __ns:=/robot1` drives the sim in `/robot1`, and a
batched sim's robot i is `-r __ns:=/<sim ns>/robot<i>`. Drive the transitions with
`cmaml-ros lifecycle set /deploy configure` (or any lifecycle client).
"""

from __future__ import annotations

if __name__ == "__main__":  # Ctrl-C during the imports below still exits cleanly
    from cmaml_ros.ros import boot as _boot

    _boot.install()

import time

import numpy as np
import rclpy
import rclpy.executors
import torch
from geometry_msgs.msg import TwistStamped
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from sensor_msgs.msg import JointState
from std_msgs.msg import UInt8MultiArray
from std_srvs.srv import Trigger

from cmaml_ros.deploy.params import DeployParams
from cmaml_ros.deploy.sensors import SensorObserver
from cmaml_ros.env import suite_config
from cmaml_ros.env.policies import Wanderer
from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import MessageError, command_message, decode_step, stamp_ns
from cmaml_ros.msgs_py.policy_msg import PolicyGuard, PolicyMessageError, load_into
from cmaml_ros.rl.algos import agent_from_state
from cmaml_ros.rl.checkpoint import CheckpointError
from cmaml_ros.ros.params import declare
from cmaml_ros.ros.session import (
    STOP,
    NodeConfigError,
    StopRequested,
    exit_now,
    helper_node,
    node_main,
)
from cmaml_ros.signing import SignatureError, load_trusted

# Active, with no frame for this long: a lockstep sim waits for a command to a frame we never
# got (published before our subscription matched), so it is asked for an episode (`reset`);
# the wait doubles up to KICK_MAX_S while no frame comes.
KICK_S, KICK_MAX_S = 1.0, 30.0
SUBSCRIBERS_WAIT_S = 10.0  # min_subscribers: the longest wait before driving anyway

__all__ = ["DeployNode", "DeployParams", "main"]


class DeployNode(LifecycleNode):
    def __init__(self):
        super().__init__("deploy")
        # One intra-op thread: the policy is a small MLP answered once a frame, and torch's
        # default (a thread per core) makes each forward wait on its threads, ~50x slower
        # when the cores are busy (a rollout's policy steps here: 18 ms a step against 0.3 ms).
        torch.set_num_threads(1)
        n = self
        self.params = declare(n, DeployParams)
        self.guard = None
        self.log = n.get_logger()
        self.policy = None
        self.latest: tuple[int, np.ndarray] | None = None  # newest frame: stamp, observation
        self.answered = -1  # stamp of the last frame answered
        self.commands = 0
        self.answers = 0  # frames answered (max_commands counts these)
        self.max_commands = int(self.get_parameter("max_commands").value)  # read-only
        self.done = False  # max_commands reached: the node ends
        self.resets_asked = 0
        self._last_frame_at = time.monotonic()
        self._kick_after = KICK_S
        self.cmd_pub = n.create_lifecycle_publisher(TwistStamped, C.CMD_VEL, C.CMD_QOS)
        self._deploy_subs = []
        # observe:=sensors: the sensor topics are read with a wait set of their own, on a
        # helper node this executor does not spin (it would take their messages first).
        self._sensor_node, self.observer = None, None
        self._exec = rclpy.executors.SingleThreadedExecutor()
        self._exec.add_node(n)
        if bool(self.get_parameter("autostart").value):
            for step in ("configure", "activate"):
                if step == "activate":
                    self._await_subscribers()
                if getattr(self, f"trigger_{step}")() != TransitionCallbackReturn.SUCCESS:
                    raise NodeConfigError(
                        f"autostart: {step} failed (the reason is logged above); the node "
                        "ends rather than stand unconfigured"
                    )

    def _await_subscribers(self, timeout_s: float = SUBSCRIBERS_WAIT_S) -> None:
        """Until `min_subscribers` subscriptions match the command publisher (discovery of a
        publisher made a moment ago takes a while: a recorder that has not matched it yet
        loses the commands sent meanwhile), or `timeout_s`, spinning meanwhile."""
        want = int(self.get_parameter("min_subscribers").value)
        deadline = time.monotonic() + timeout_s
        while self.cmd_pub.get_subscription_count() < want:
            if time.monotonic() > deadline or STOP.requested:
                self.log.warning(
                    f"min_subscribers: {self.cmd_pub.get_subscription_count()} of {want} "
                    f"subscriptions matched {C.CMD_VEL} after {timeout_s:.0f} s; driving anyway"
                )
                return
            self._exec.spin_once(timeout_sec=0.05)

    # --- transitions --------------------------------------------------------------------------
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        # MuJoCo loads only when this runs (the module imports without it)
        from cmaml_ros.meta.finetune import load_init

        p = self.get_parameter
        path, keys = str(p("policy").value), str(p("trusted_keys").value)
        try:
            trusted = load_trusted(keys) if keys else None
        except SignatureError as e:
            self.log.error(f"configure failed: trusted_keys: {e}")
            return TransitionCallbackReturn.FAILURE
        try:
            obs_dim = suite_config(str(p("suite").value), goal_lidar=bool(p("goal_lidar").value))
            obs_dim = obs_dim.obs_dim
            if not path or path == "random":
                raise CheckpointError("the `policy` parameter names no trained policy")
            if path == "wander":
                if trusted is not None:  # code, not a file one of the keys could have signed
                    raise CheckpointError("trusted_keys is set: only a signed policy file drives")
                name, self.policy = "wander", Wanderer(int(p("seed").value))
            else:
                # With trusted keys, the policy file itself must carry a trusted signature too.
                name, init = load_init(path, trusted=trusted)
                self.policy = agent_from_state(init, obs_dim=obs_dim).policy
        except (CheckpointError, OSError, ValueError, KeyError) as e:
            self.log.error(f"configure failed: cannot deploy policy {path!r}: {e}")
            return TransitionCallbackReturn.FAILURE
        self.guard = PolicyGuard(trusted)
        if not keys:
            self.log.warning(
                "trusted_keys is not set: any well-formed policy published on this DDS domain "
                "is loaded (docs/trust.md)"
            )
        self.obs_dim = obs_dim
        self.reset_client = self.create_client(Trigger, C.RESET_SRV)
        self._deploy_subs = [
            self.create_subscription(UInt8MultiArray, C.POLICY, self._on_policy, C.LATCHED_QOS)
        ]
        if str(p("observe").value) == "sensors":
            self._sensor_node = helper_node(self, "sensors")
            tol = float(p("sensor_tolerance_s").value)
            self.observer = SensorObserver(self._sensor_node, self.get_namespace(), tol)
            self._sensor_last = -1
        else:
            self._deploy_subs.append(
                self.create_subscription(JointState, C.STEP, self._on_step, C.STEP_QOS)
            )
        self.log.info(f"configured: policy {name} from {path}")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        ret = super().on_activate(state)  # activates the lifecycle publisher
        self.log.info("active: driving the robot")
        self._last_frame_at, self._kick_after = time.monotonic(), KICK_S
        if self.latest is not None and self.latest[0] != self.answered:
            self._answer(*self.latest)
        return ret

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        if self.latest is not None:  # stop the robot: one zero command, then silence
            self.cmd_pub.publish(command_message(self.latest[0], np.zeros(2)))
            self.commands += 1
        self.log.info("inactive: the robot got a zero command and nothing more")
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        for sub in self._deploy_subs:
            self.destroy_subscription(sub)
        self.destroy_client(self.reset_client)
        self._deploy_subs, self.policy, self.latest = [], None, None
        self._drop_sensors()
        self.log.info("cleaned up: no policy")
        return TransitionCallbackReturn.SUCCESS

    def _drop_sensors(self) -> None:
        """observe:=sensors: its node and observer go (cleanup, or the process ending)."""
        if self._sensor_node is not None:
            self._sensor_node.destroy_node()
            self._sensor_node, self.observer = None, None

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        if state.label == "active" and self.latest is not None:
            self.cmd_pub.publish(command_message(self.latest[0], np.zeros(2)))
        return TransitionCallbackReturn.SUCCESS

    # --- callbacks ----------------------------------------------------------------------------
    def _on_step(self, msg: JointState) -> None:
        try:
            obs, _step, _cost = decode_step(msg)
        except MessageError as e:
            self.log.warning(f"ignored a bad {C.STEP} message: {e}")
            return
        self._frame(stamp_ns(msg), obs, f"{C.STEP} frame")

    def _frame(self, stamp: int, obs: np.ndarray, what: str) -> None:
        """A frame from the robot (its `step` message or its sensors): kept as the newest,
        answered while active."""
        if obs.shape[0] != self.obs_dim:
            self.log.warning(f"ignored a {what} of {obs.shape[0]} values")
            return
        self.latest = (stamp, obs)
        self._last_frame_at, self._kick_after = time.monotonic(), KICK_S
        if self.cmd_pub.is_activated:
            self._answer(*self.latest)

    def _answer(self, stamp: int, obs: np.ndarray) -> None:
        if self.done:
            return
        if isinstance(self.policy, Wanderer):
            a = self.policy(1)[0]
        else:
            with torch.no_grad():
                a, _, _ = self.policy.act(torch.as_tensor(obs[None]), deterministic=True)
            a = a.numpy()[0].astype(np.float64)
        self.cmd_pub.publish(command_message(stamp, a))
        self.answered = stamp
        self.commands += 1
        self.answers += 1
        if self.max_commands and self.answers >= self.max_commands:
            self.done = True  # run() ends the node; close() stops the robot

    def _on_policy(self, msg: UInt8MultiArray) -> None:
        if isinstance(self.policy, Wanderer):
            self.log.warning("rejected a policy message: policy:=wander takes no weights")
            return
        try:
            header = load_into(self.policy, msg, self.guard)
            self.log.info(f"loaded policy update {header['update']}")
        except PolicyMessageError as e:
            refused = self.guard.refused if self.guard is not None else 0
            self.log.warning(
                f"rejected a policy message, keeping the current policy: {e} "
                f"({refused} refused so far)"
            )

    # --- the node's life ----------------------------------------------------------------------
    def _kick(self) -> None:
        """Active but no frame for a while: ask a lockstep sim for an episode."""
        if not self.cmd_pub.is_activated:
            return
        if time.monotonic() - self._last_frame_at < self._kick_after:
            return
        if self.reset_client.service_is_ready():
            self.reset_client.call_async(Trigger.Request())
            self.resets_asked += 1
            self.log.info("no frame from the robot: asked its sim for an episode (reset)")
        self._last_frame_at = time.monotonic()
        self._kick_after = min(2 * self._kick_after, KICK_MAX_S)

    def _sense(self) -> None:
        """observe:=sensors: answer each complete sensor frame (oldest first) while active."""
        try:
            got = self.observer.frame_after(self._sensor_last, 0.02)
        except StopRequested:
            return
        if got is None:
            return
        self._sensor_last, obs = got
        self._frame(self._sensor_last, obs, "sensor frame")

    def run(self) -> int:
        while not STOP.requested and rclpy.ok() and not self.done:
            if self.observer is not None and self.cmd_pub.is_activated:
                self._exec.spin_once(timeout_sec=0.0)
                self._sense()
            else:
                self._exec.spin_once(timeout_sec=0.1)
            self._kick()
        if self.done:
            self.log.info(f"max_commands: {self.answers} commands sent; the robot stops")
        return 0

    def close(self):
        if self.cmd_pub.is_activated and self.latest is not None:  # Ctrl-C while active
            self.cmd_pub.publish(command_message(self.latest[0], np.zeros(2)))
        self._exec.remove_node(self)
        self._drop_sensors()
        self.destroy_node()


def main(argv: list[str] | None = None) -> int:
    return node_main(DeployNode, argv)


if __name__ == "__main__":
    exit_now(main())
