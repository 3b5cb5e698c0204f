"""What the PyPI wheels lack of the `ros2` CLI: topic list/echo/hz, node list, param get/set.

Run through `cmaml-ros topic ...`, `cmaml-ros node list`, `cmaml-ros param ...`. Every
command has a timeout (discovery, waiting for messages, service calls) and exits cleanly.
"""

from __future__ import annotations

import math
import time

import rclpy
from action_msgs.msg import GoalStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters, SetParameters
from rclpy.action import ActionClient
from rclpy.duration import Duration

from cmaml_ros.msgs_py import contract as C
from cmaml_ros.ros.calls import (
    ToolError,
    call_service,
    interface_class,
    message_class,
    own_session,
    spin_until,
    tool_node,
)
from cmaml_ros.ros.session import STOP, Inbox, close_node, ros_session


def to_plain(msg, max_items: int = 64):
    """A message as nested dicts/lists of plain values (long arrays shortened)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {f: to_plain(getattr(msg, f), max_items) for f in msg.get_fields_and_field_types()}
    if isinstance(msg, list | tuple) or type(msg).__name__ in ("array", "ndarray"):
        items = [to_plain(v, max_items) for v in list(msg)[:max_items]]
        return items + ([f"... ({len(msg)} items)"] if len(msg) > max_items else [])
    if isinstance(msg, bytes):
        return msg[0] if len(msg) == 1 else f"<{len(msg)} bytes>"
    if isinstance(msg, float) and not math.isfinite(msg):
        return str(msg)
    return msg


def from_plain(cls, values):
    """A message of `cls` with the fields of a (YAML-parsed) mapping set; unknown fields
    and values of the wrong type are clear errors."""
    msg = cls()
    if values is None:
        return msg
    if not isinstance(values, dict):
        raise ToolError(f"{cls.__name__}: expected a mapping of fields, got {values!r}")
    fields = msg.get_fields_and_field_types()
    for name, value in values.items():
        if name not in fields:
            raise ToolError(f"{cls.__name__} has no field {name!r} (fields: {', '.join(fields)})")
        current = getattr(msg, name)
        try:
            if hasattr(current, "get_fields_and_field_types"):
                value = from_plain(type(current), value)
            setattr(msg, name, value)
        except (AssertionError, TypeError, ValueError) as e:
            raise ToolError(f"{cls.__name__}.{name} = {value!r}: {e}") from None
    return msg


def interface_show(type_name: str) -> str:
    """The fields of a message, service or action type, nested messages expanded."""
    cls = interface_class(type_name)

    def fields(c, indent):
        out = []
        for name, typ in c.get_fields_and_field_types().items():
            out.append(f"{'  ' * indent}{typ} {name}")
            sub = getattr(c(), name)
            if hasattr(sub, "get_fields_and_field_types"):
                out.extend(fields(type(sub), indent + 1))
        return out

    if type_name.split("/")[1] == "msg":
        return "\n".join(fields(cls, 0))
    parts = (
        [("Request", cls.Request), ("Response", cls.Response)] if hasattr(cls, "Request") else []
    )
    if hasattr(cls, "Goal"):
        parts = [("Goal", cls.Goal), ("Result", cls.Result), ("Feedback", cls.Feedback)]
    return "\n---\n".join("\n".join(fields(c, 0)) or f"# (empty {n})" for n, c in parts)


def topic_pub(
    topic: str, type_name: str, values, times: int = 1, rate_hz: float = 1.0, wait_s: float = 10.0
) -> int:
    """Publish a message `times` times (0: until Ctrl-C) at rate_hz, once a subscriber matched
    (or after wait_s without one); returns how many were published."""
    cls = message_class(type_name)
    msg = from_plain(cls, values)
    with ros_session():
        node = tool_node("topic_pub")
        qos = C.LATCHED_QOS if topic.rsplit("/", 1)[-1] in ("estop", "policy") else C.CMD_QOS
        pub = node.create_publisher(cls, topic, qos)
        end = time.monotonic() + wait_s
        while pub.get_subscription_count() == 0 and time.monotonic() < end and not STOP.requested:
            rclpy.spin_once(node, timeout_sec=0.05)
        n = 0
        while not STOP.requested and (times == 0 or n < times):
            pub.publish(msg)
            n += 1
            if times == 0 or n < times:
                time.sleep(1.0 / rate_hz)  # the publishing rate asked for, not a synchronisation
        # A reliable sample is not delivered if its writer is destroyed first: wait for the
        # matched readers to acknowledge it (bounded).
        pub.wait_for_all_acked(Duration(seconds=wait_s))
        close_node(node)
    return n


def service_call(name: str, type_name: str, values, timeout_s: float = 10.0):
    cls = interface_class(type_name)
    if not hasattr(cls, "Request"):
        raise ToolError(f"{type_name} is not a service type")
    req = from_plain(cls.Request, values)
    with ros_session():
        node = tool_node("service_call")
        res = call_service(node, cls, name, req, timeout_s)
        close_node(node)
    return to_plain(res)


def as_yaml(obj, indent: int = 0) -> str:
    pad = "  " * indent
    if isinstance(obj, dict):
        lines = []
        for k, v in obj.items():
            if isinstance(v, dict):
                lines.append(f"{pad}{k}:\n{as_yaml(v, indent + 1)}")
            else:
                lines.append(f"{pad}{k}: {v}")
        return "\n".join(lines)
    return f"{pad}{obj}"


def _resolve_type(node, topic: str, wait_s: float) -> str:
    end = time.monotonic() + wait_s
    while time.monotonic() < end and not STOP.requested:
        for name, types in node.get_topic_names_and_types():
            if name == topic:
                return types[0]
        rclpy.spin_once(node, timeout_sec=0.1)
    raise ToolError(
        f"topic {topic} not found within {wait_s:.0f} s (is its publisher running on this ROS_DOMAIN_ID?)"
    )


def _subscribe(topic: str, wait_s: float):
    node = tool_node("topic_tool")
    cls = message_class(_resolve_type(node, topic, wait_s))
    inbox = Inbox(node)
    qos = C.LATCHED_QOS if topic.rsplit("/", 1)[-1] in ("estop", "policy") else C.STATUS_QOS
    inbox.subscribe(topic, cls, topic, qos)
    return node, inbox


def topic_echo(topic: str, count: int = 1, timeout_s: float = 10.0, out=print) -> int:
    """Print `count` messages of `topic` (0 = until Ctrl-C); returns how many arrived."""
    with ros_session():
        node, inbox = _subscribe(topic, timeout_s)
        got = 0
        end = time.monotonic() + timeout_s
        while not STOP.requested and (count == 0 or got < count):
            if count and time.monotonic() > end:
                break
            for _k, msg in inbox.wait(0.1):
                out(as_yaml(to_plain(msg)) + "\n---")
                got += 1
                if count and got >= count:
                    break
        close_node(node)
    if count and got < count:
        raise ToolError(f"got {got} of {count} messages on {topic} within {timeout_s:.0f} s")
    return got


def topic_hz(topic: str, window_s: float = 3.0, timeout_s: float = 10.0, count: int = 0) -> dict:
    """Message rate of `topic` over a window (after the first message), or, with count > 0,
    over the first `count` messages (at most timeout_s)."""
    if count == 1 or count < 0:
        raise ToolError(f"--count must be 0 (use --window) or at least 2, got {count}")
    with ros_session():
        node, inbox = _subscribe(topic, timeout_s)
        stamps: list[float] = []
        end = time.monotonic() + timeout_s
        while not STOP.requested and time.monotonic() < end:
            for _ in inbox.wait(0.05):
                stamps.append(time.monotonic())
                if count and len(stamps) >= count:
                    break
            if count and len(stamps) >= count:
                break
            if not count and stamps and stamps[-1] - stamps[0] >= window_s:
                break
        close_node(node)
    if count and len(stamps) < count:
        raise ToolError(f"got {len(stamps)} of {count} messages on {topic} within {timeout_s:g} s")
    if len(stamps) < 2:
        raise ToolError(f"fewer than 2 messages on {topic} within {timeout_s:.0f} s")
    span = stamps[-1] - stamps[0]
    return {
        "topic": topic,
        "messages": len(stamps),
        "hz": (len(stamps) - 1) / span if span > 0 else math.inf,
    }


def _param_value(v: ParameterValue):
    t = v.type
    return {
        ParameterType.PARAMETER_BOOL: v.bool_value,
        ParameterType.PARAMETER_INTEGER: v.integer_value,
        ParameterType.PARAMETER_DOUBLE: v.double_value,
        ParameterType.PARAMETER_STRING: v.string_value,
        ParameterType.PARAMETER_STRING_ARRAY: list(v.string_array_value),
        ParameterType.PARAMETER_INTEGER_ARRAY: list(v.integer_array_value),
        ParameterType.PARAMETER_DOUBLE_ARRAY: list(v.double_array_value),
        ParameterType.PARAMETER_NOT_SET: None,
    }.get(t, f"<type {t}>")


def param_get(node_name: str, name: str, timeout_s: float = 5.0):
    with ros_session():
        node = tool_node("param")
        res = call_service(
            node,
            GetParameters,
            f"{node_name}/get_parameters",
            GetParameters.Request(names=[name]),
            timeout_s,
        )
        close_node(node)
    value = _param_value(res.values[0]) if res.values else None
    if value is None:
        raise ToolError(f"{node_name} has no parameter {name!r}")
    return value


def param_describe(node_name: str, names: list[str] | None = None, timeout_s: float = 5.0):
    """[(name, type, value, description, ranges, read_only, constraints)] of the node's
    parameters (all of them when names is None), from its list / describe / get services.
    read_only: what the node's descriptor says (a safety setting is read-only unless the node
    was started with allow_runtime_changes:=true); constraints: its additional_constraints."""
    with ros_session():
        node = tool_node("param")
        if names is None:
            res = call_service(
                node,
                ListParameters,
                f"{node_name}/list_parameters",
                ListParameters.Request(),
                timeout_s,
            )
            names = sorted(res.result.names)
        desc = call_service(
            node,
            DescribeParameters,
            f"{node_name}/describe_parameters",
            DescribeParameters.Request(names=names),
            timeout_s,
        ).descriptors
        values = call_service(
            node,
            GetParameters,
            f"{node_name}/get_parameters",
            GetParameters.Request(names=names),
            timeout_s,
        ).values
        close_node(node)
    types = {
        v: k.removeprefix("PARAMETER_").lower()
        for k, v in vars(ParameterType).items()
        if k.startswith("PARAMETER_")
    }
    out = []
    for d, v in zip(desc, values, strict=True):
        ranges = [
            f"{r.from_value}..{r.to_value}" for r in (*d.integer_range, *d.floating_point_range)
        ]
        out.append(
            (
                d.name,
                types.get(d.type, str(d.type)),
                _param_value(v),
                d.description,
                ", ".join(ranges),
                d.read_only,
                d.additional_constraints,
            )
        )
    return out


def parse_value(text: str, current):
    """A command-line string as the parameter's current type."""
    try:
        if isinstance(current, bool):
            if text.lower() not in ("true", "false"):
                raise ValueError
            return text.lower() == "true"
        if isinstance(current, int):
            return int(text)
        if isinstance(current, float):
            return float(text)
    except ValueError:
        raise ToolError(f"{text!r} is not a {type(current).__name__}") from None
    return text


def param_set(node_name: str, name: str, text: str, timeout_s: float = 5.0) -> str:
    current = param_get(node_name, name, timeout_s)
    value = parse_value(text, current)
    pv = ParameterValue()
    if isinstance(value, bool):
        pv.type, pv.bool_value = ParameterType.PARAMETER_BOOL, value
    elif isinstance(value, int):
        pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, value
    else:
        pv.type, pv.string_value = ParameterType.PARAMETER_STRING, value
    with ros_session():
        node = tool_node("param")
        req = SetParameters.Request(parameters=[Parameter(name=name, value=pv)])
        res = call_service(node, SetParameters, f"{node_name}/set_parameters", req, timeout_s)
        r = res.results[0]
        why = r.reason
        if not r.successful and "read-only" in why:  # rclpy's words: add the node's own why
            (d,) = call_service(
                node,
                DescribeParameters,
                f"{node_name}/describe_parameters",
                DescribeParameters.Request(names=[name]),
                timeout_s,
            ).descriptors
            why += f" ({d.additional_constraints})" if d.additional_constraints else ""
        close_node(node)
    if not r.successful:
        raise ToolError(f"{node_name} refused {name} = {value!r}: {why}")
    return f"set {node_name} {name} = {value!r}"


LIFECYCLE_TRANSITIONS = ("configure", "activate", "deactivate", "cleanup", "shutdown")


def lifecycle_get(node_name: str, timeout_s: float = 5.0) -> str:
    """A managed node's state label (`ros2 lifecycle get`): unconfigured, inactive, ..."""
    with own_session():
        node = tool_node("lifecycle")
        res = call_service(node, GetState, f"{node_name}/get_state", GetState.Request(), timeout_s)
        close_node(node)
    return str(res.current_state.label)


def lifecycle_set(node_name: str, transition: str, timeout_s: float = 10.0) -> str:
    """Trigger a transition by its label (`ros2 lifecycle set`); ToolError if the node
    refuses it or the transition fails (the node's log says why)."""
    if transition not in LIFECYCLE_TRANSITIONS:
        raise ToolError(
            f"unknown transition {transition!r}; valid: {', '.join(LIFECYCLE_TRANSITIONS)}"
        )
    before = lifecycle_get(node_name, timeout_s)
    with own_session():
        node = tool_node("lifecycle")
        # The label names the transition; ChangeState takes it (with id 0) or an id.
        req = ChangeState.Request(transition=Transition(label=transition))
        res = call_service(node, ChangeState, f"{node_name}/change_state", req, timeout_s)
        close_node(node)
    after = lifecycle_get(node_name, timeout_s)
    if not res.success:
        raise ToolError(
            f"{node_name}: transition {transition!r} failed or is not allowed from {before!r} "
            f"(now {after!r}; the node's log says why)"
        )
    return f"{node_name}: {before} -> {after}"


def finetune_goal(
    action: str,
    task: int,
    updates: int,
    from_init: bool = False,
    cancel_after: int | None = None,
    timeout_s: float = 10.0,
    out=print,
) -> tuple[str, object]:
    """Send a Finetune goal (`ros2 action send_goal --feedback`): prints a line per update's
    feedback, cancels after `cancel_after` updates (or on Ctrl-C) and waits for the result.
    Returns (status: succeeded | canceled | aborted, the result); ToolError if no server
    answers within timeout_s or the goal is rejected."""
    # MuJoCo and torch load only when this runs (the module imports without them)
    from cmaml_ros.learner.finetune_action import action_type

    Finetune = action_type()
    with own_session():
        node = tool_node("action")
        client = ActionClient(node, Finetune, action)
        try:
            if not client.wait_for_server(timeout_sec=timeout_s):
                raise ToolError(f"no Finetune action server on {action} within {timeout_s:g} s")
            seen = []

            def on_feedback(msg):
                fb = msg.feedback
                seen.append(fb.update)
                out(
                    f"update {fb.update}: env steps {fb.env_steps}, return "
                    f"{fb.episode_return:.3f}, cost {fb.episode_cost:.2f} (d = "
                    f"{fb.cost_limit:g}), lambda {fb.lagrange_multiplier:.3f}, e-stops "
                    f"{fb.estops}, held steps {fb.held_steps}"
                )

            goal = Finetune.Goal(task=int(task), updates=int(updates), from_init=bool(from_init))
            sent = client.send_goal_async(goal, feedback_callback=on_feedback)
            spin_until(node, sent, timeout_s)
            handle = sent.result()
            if handle is None or not handle.accepted:
                raise ToolError(f"{action}: goal rejected (the server's log says why)")
            result = handle.get_result_async()
            canceling = False
            while not result.done():
                rclpy.spin_once(node, timeout_sec=0.1)
                wants = STOP.requested or (cancel_after is not None and len(seen) >= cancel_after)
                if wants and not canceling:
                    out("canceling: the update in progress ends, then the server saves")
                    handle.cancel_goal_async()
                    canceling = True
            res = result.result()
        finally:
            client.destroy()
            close_node(node)
    status = {
        GoalStatus.STATUS_SUCCEEDED: "succeeded",
        GoalStatus.STATUS_CANCELED: "canceled",
        GoalStatus.STATUS_ABORTED: "aborted",
    }.get(res.status, f"status {res.status}")
    r = res.result
    out(f"{status}: {r.updates_done} update(s); checkpoint {r.checkpoint or '-'}")
    return status, r
