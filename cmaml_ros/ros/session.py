"""rclpy plumbing shared by the nodes: clean shutdown and wait-set message reception.

- `ros_session()`: rclpy.init without rclpy's own signal handlers; SIGINT/SIGTERM set a flag
  that every loop polls (rclpy's handlers raise ExternalShutdownException mid-callback and
  make clean exits unreliable), and teardown always runs.
- `Inbox`: subscriptions taken through an rclpy WaitSet + `take_message` (2-4x faster than an
  executor here); `wait(timeout)` returns what arrived.
- `exit_if_stuck()`, `close_node()`: a teardown that cannot hang the process (Fast DDS can
  deadlock in it); `node_main` bounds every node's close() with it.
- `helper_node()`: a node's helper node, named after it whatever the process's remapping.
- `ParamServer`: a node's parameter services answered from a thread of their own, so a node
  whose loop is busy for seconds (a learner's update) still answers `param get`.
"""

from __future__ import annotations

import contextlib
import faulthandler
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import rclpy
import rclpy.executors
from rclpy.callback_groups import CallbackGroup
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions


class StopRequested(KeyboardInterrupt):
    """Raised where a wait ends because SIGINT / SIGTERM asked the process to stop. It is a
    KeyboardInterrupt, so the ROS-free core's Ctrl-C handling (save a checkpoint, then stop)
    applies unchanged, and it says where it came from."""


class StopFlag:
    """Set by SIGINT / SIGTERM inside a `ros_session`: loops poll `STOP.requested`."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signum = 0

    @property
    def requested(self) -> bool:
        return self._event.is_set()

    def set(self, signum: int = 0) -> None:
        self.signum = signum
        self._event.set()

    def clear(self) -> None:
        self.signum = 0
        self._event.clear()

    def wait(self, timeout_s: float) -> bool:
        """Sleep until a stop is requested or timeout_s passes; True if requested."""
        return self._event.wait(timeout_s)


STOP = StopFlag()


def _on_signal(signum, _frame):
    STOP.set(signum)


DEFAULT_DISCOVERY_RANGE = "LOCALHOST"


FASTDDS_PROFILE = Path(__file__).with_name("fastdds_profile.xml")


def use_fastdds_profile() -> None:
    """Fast DDS participants announce themselves every 0.5 s (ros/fastdds_profile.xml), so
    the graph a newcomer sees settles in about a second; unless the user gave a profile file
    of their own or another RMW."""
    if os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp") != "rmw_fastrtps_cpp":
        return
    if os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE") or os.environ.get(
        "FASTDDS_DEFAULT_PROFILES_FILE"
    ):
        return
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(FASTDDS_PROFILE)


@contextlib.contextmanager
def ros_session(args: list[str] | None = None) -> Iterator[None]:
    """rclpy.init with our signal handling. Discovery stays on this machine unless asked:
    ROS 2's default range (SUBNET) multicasts to the network, and nothing on the DDS domain
    is authenticated (docs/trust.md), so a node started without ROS_AUTOMATIC_DISCOVERY_RANGE
    gets LOCALHOST; set the variable (e.g. SUBNET) to reach other hosts."""
    STOP.clear()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", DEFAULT_DISCOVERY_RANGE)
    use_fastdds_profile()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if rclpy.ok():
            with exit_if_stuck():
                rclpy.shutdown()


READY_LINE = "[cmaml_ros] ready:"


class NodeConfigError(Exception):
    """A node's parameters cannot work as given: `node_main` prints it as one line and the
    process exits 2 (a usage error, as the CLI's), without a traceback."""


# Above the sum of a node's own bounded waits in close() (the learner's: 1 s of acks, 4 s for
# its update process, 6 s for its action thread and executor)
TEARDOWN_LIMIT_S = 20.0
_stuck_depth = 0  # exit_if_stuck blocks open (teardown runs on the main thread)


@contextlib.contextmanager
def exit_if_stuck(limit_s: float = TEARDOWN_LIMIT_S) -> Iterator[None]:
    """Bound a teardown whose work is already saved: if the block has not finished after
    limit_s, every thread's stack goes to stderr and the process exits with status 1
    (faulthandler prints e.g. `Timeout (0:00:20)!` first). Blocks nest: the outermost one's
    limit holds.

    Why: Fast DDS 2.14 can deadlock destroying a writer while its event thread checks a
    remote participant's lease (eProsima/Fast-DDS#6502, open upstream), most often right
    after a peer was killed; the destroying thread then waits forever, inside a C++ call
    that holds the GIL. faulthandler's watchdog is a C thread that needs no GIL, so it is
    the one timer that still fires there; a Python thread would not."""
    global _stuck_depth
    # faulthandler has one such timer per process: the outermost block owns it
    if _stuck_depth == 0:
        faulthandler.dump_traceback_later(limit_s, exit=True, file=sys.stderr)
    _stuck_depth += 1
    try:
        yield
    finally:
        _stuck_depth -= 1
        if _stuck_depth == 0:
            faulthandler.cancel_dump_traceback_later()


def close_node(node: Node, limit_s: float = 10.0) -> None:
    """node.destroy_node(), bounded as `exit_if_stuck` bounds a teardown (for the short-lived
    client nodes of the CLI, whose answer is in hand when they close)."""
    with exit_if_stuck(limit_s):
        node.destroy_node()


def node_main(make, argv: list[str] | None = None) -> int:
    """Run a node object (`make()` -> obj with run() and close()) inside a ROS session."""
    with ros_session(argv if argv is not None else sys.argv):
        if STOP.requested:  # Ctrl-C arrived while starting
            return 0
        try:
            node = make()
        except NodeConfigError as e:
            print(f"error: {e}", file=sys.stderr, flush=True)
            return 2
        # The readiness line (on stderr, as ROS logs are): the node is built, its topics and
        # services exist and Ctrl-C now shuts it down cleanly. Tests and launchers wait for it.
        print(f"{READY_LINE} {type(node).__name__}", file=sys.stderr, flush=True)
        try:
            code = node.run()
        finally:
            # close() saves what is left, then destroys the DDS entities: bounded (above),
            # with the session's rclpy.shutdown, so a node always ends
            with exit_if_stuck():
                node.close()
                rclpy.shutdown()
    return int(code or 0)


def exit_now(code: int) -> None:
    """Leave a node process once everything is closed and saved, skipping the interpreter's
    slow teardown (torch, DDS)."""
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def fixed_name_node(name: str, namespace: str | None = None, **kw) -> Node:
    """A node named `name` whatever the process was started with. ROS applies a command
    line's `-r __node:=NAME` (as `ros2 launch` and `cmaml-ros launch` pass it) to every node
    of the process, so a process's helper nodes would all take the one name, and the graph
    would hold several nodes of that name: `node list` shows it twice or more, rosout warns
    "Publisher already registered", and a service call to that name (`param get`) may reach a
    helper that has no such parameter. A node-local remap comes before the process's global
    one (rcl), so this node keeps `name`; namespace and topic remaps still apply to it. Such
    a node offers no parameter services (it has no parameters: a `param get` to it would
    wait for an answer that never comes) unless asked (start_parameter_services=True)."""
    kw.setdefault("start_parameter_services", False)
    return rclpy.create_node(
        name, namespace=namespace, cli_args=["--ros-args", "-r", f"__node:={name}"], **kw
    )


def helper_node(owner: Node, role: str, **kw) -> Node:
    """A helper node of `owner`: `_<owner's resolved name>_<role>` in owner's namespace (a
    leading underscore hides it from `node list`, as ROS 2 does). Named after the node's own
    resolved name, so it is unique wherever its owner's name is: `-r __node:=sim2` gives
    /sim2 and /_sim2_io, and two learners in one namespace keep their helpers apart."""
    return fixed_name_node(f"_{owner.get_name()}_{role}", owner.get_namespace(), **kw)


class TakenByHand(CallbackGroup):
    """A callback group that no executor runs: its subscriptions are read by their owner
    with a wait set of its own (`Inbox`, the recorder). A node that is also spun (its
    parameter services, `ParamServer`) would otherwise have the executor take their messages
    first, into a callback that drops them."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        return None


class ParamServer:
    """Answer `node`'s services, its parameter services first of all (`param get`, `list`,
    `describe`, `set`), from a thread of its own: the node's loop may be busy for seconds
    (a learner's update, its critic fit) and a parameter request is still answered at once
    (the thread needs the GIL only for the answer, and Python hands it over every 5 ms;
    torch ops and DDS waits release it). Everything else the node has that an executor runs (services, timers, callback
    subscriptions) runs on this thread too; `Inbox` subscriptions are not its (`TakenByHand`).
    A parameter callback then runs beside the node's loop: the nodes that use this read
    their parameters once, at start (`ros.params.declare`). close() stops the thread
    (within ~period_s) before the node is destroyed."""

    def __init__(self, node: Node, period_s: float = 0.1):
        self.node, self.period_s = node, period_s
        self.executor = rclpy.executors.SingleThreadedExecutor(context=node.context)
        self.executor.add_node(node)
        self._stop = threading.Event()
        self.thread = threading.Thread(
            target=self._serve, name=f"{node.get_name()} parameters", daemon=True
        )
        self.thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                self.executor.spin_once(timeout_sec=self.period_s)
            except rclpy.executors.ExternalShutdownException:
                return
            except Exception as e:  # a callback that raised: said, and the others still served
                if self._stop.is_set() or not self.node.context.ok():
                    return
                self.node.get_logger().error(f"parameter thread: {type(e).__name__}: {e}")

    def close(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        self.thread.join(timeout_s)
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=0)


class Inbox:
    """Messages of several subscriptions of one node, received with a wait set."""

    def __init__(self, node: Node):
        self.node = node
        self.subs: list = []
        self.keys: list = []
        self._ws = None
        self._taken = TakenByHand()

    def subscribe(self, key, msg_type, topic: str, qos, raw: bool = False) -> None:
        """raw: take the serialized bytes instead of a message (for a reader of its own).
        No executor takes its messages, even one that spins this node (`TakenByHand`)."""
        sub = self.node.create_subscription(
            msg_type, topic, lambda _m: None, qos, raw=raw, callback_group=self._taken
        )
        self.subs.append(sub)
        self.keys.append(key)
        self._ws = None

    def _waitset(self):
        if self._ws is None:
            self._ws = _rclpy.WaitSet(len(self.subs), 0, 0, 0, 0, 0, self.node.context.handle)
            self._by_ptr = {s.handle.pointer: i for i, s in enumerate(self.subs)}
        return self._ws

    def take_all(self, index: int) -> list:
        sub = self.subs[index]
        out = []
        while True:
            got = sub.handle.take_message(sub.msg_type, sub.raw)
            if got is None:
                return out
            out.append(got[0])

    def wait(self, timeout_s: float) -> list[tuple[object, object]]:
        """Block up to timeout_s for any message; return [(key, msg), ...] of all taken."""
        ws = self._waitset()
        ws.clear_entities()
        for s in self.subs:
            ws.add_subscription(s.handle)
        ws.wait(int(timeout_s * 1e9))
        ready = ws.get_ready_entities("subscription")
        out = []
        for ptr in ready:
            i = self._by_ptr.get(ptr)
            if i is not None:
                out.extend((self.keys[i], m) for m in self.take_all(i))
        return out

    def poll(self) -> list[tuple[object, object]]:
        return self.wait(0.0)


class RateLimitedLog:
    """Warn at most once per `period_s` per key, with the number of occurrences since."""

    def __init__(self, logger, period_s: float = 2.0):
        self.logger, self.period_s = logger, period_s
        self._last: dict[str, float] = {}
        self._count: dict[str, int] = {}

    def warn(self, key: str, text: str) -> None:
        self._count[key] = self._count.get(key, 0) + 1
        now = time.monotonic()
        if now - self._last.get(key, -1e9) >= self.period_s:
            n = self._count[key]
            self.logger.warning(f"{text} ({n} time{'s' if n > 1 else ''} since the last warning)")
            self._last[key] = now
            self._count[key] = 0
