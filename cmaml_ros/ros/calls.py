"""The calls every ROS part of this project makes: a service call with a bound (`call_service`,
`call_client`), spinning until a future is done (`spin_until`), a one-shot session
(`own_session`), interface classes by type name, the sim's latest stats, and the one error
type (`ToolError`) with which all of them fail."""

from __future__ import annotations

import contextlib
import importlib
import os
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray

from cmaml_ros.msgs_py import contract as C
from cmaml_ros.ros.session import STOP, Inbox, close_node, ros_session


class ToolError(RuntimeError):
    pass


def tool_node(kind: str):
    """A one-shot tool's node: hidden (a leading underscore, ROS 2's convention) and named
    after this process (`_cmaml_ros_<kind>_<pid>`, as ros2cli names its own), so two tools
    run at once never share a name on the graph."""
    return rclpy.create_node(f"_cmaml_ros_{kind}_{os.getpid()}")


def message_class(type_name: str):
    """'sensor_msgs/msg/LaserScan' -> the class (only installed interface packages)."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] != "msg":
        raise ToolError(f"not a message type name: {type_name!r}")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.msg"), parts[2])
    except (ImportError, AttributeError):
        raise ToolError(f"message type {type_name} is not installed here") from None


def interface_class(type_name: str):
    """'std_srvs/srv/Trigger' or 'std_msgs/msg/Bool' -> the class (installed packages)."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv", "action"):
        raise ToolError(f"not an interface type name (pkg/msg|srv|action/Name): {type_name!r}")
    try:
        return getattr(importlib.import_module(f"{parts[0]}.{parts[1]}"), parts[2])
    except (ImportError, AttributeError):
        raise ToolError(f"interface {type_name} is not installed here") from None


def call_service(node, srv_type, name: str, request, timeout_s: float):
    """One call through a client of its own, destroyed afterwards (a long-lived node that
    calls often, e.g. a retry loop, would otherwise collect clients)."""
    client = node.create_client(srv_type, name)
    try:
        return call_client(node, client, request, timeout_s)
    finally:
        node.destroy_client(client)


def call_client(node, client, request, timeout_s: float):
    """One call through an existing client of `node` (one kept between calls answers at
    once; a new one must first discover the service)."""
    name = client.srv_name
    if not client.wait_for_service(timeout_sec=timeout_s):
        raise ToolError(
            f"service {name} not available within {timeout_s:.0f} s (is the node running?)"
        )
    fut = client.call_async(request)
    end = time.monotonic() + timeout_s
    while not fut.done():
        rclpy.spin_once(node, timeout_sec=0.05)
        if time.monotonic() > end or STOP.requested:
            raise ToolError(f"no answer from {name} within {timeout_s:.0f} s")
    return fut.result()


def spin_until(node, future, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    while not future.done():
        if time.monotonic() > end:
            raise ToolError(f"no answer within {timeout_s:g} s")
        if STOP.requested:
            raise KeyboardInterrupt
        rclpy.spin_once(node, timeout_sec=0.1)


def own_session():
    """A ROS session for a one-shot client, unless the caller already has one running."""
    return contextlib.nullcontext() if rclpy.ok() else ros_session()


def sim_stats(timeout_s: float = 5.0) -> dict:
    """The latest `sim/stats` of the sim in this domain (its key-value pairs)."""

    node = tool_node("sim_stats")
    inbox = Inbox(node)
    inbox.subscribe("s", DiagnosticArray, "/" + C.SIM_STATS, C.STATUS_QOS)
    end = time.monotonic() + timeout_s
    try:
        while time.monotonic() < end:
            got = inbox.wait(0.2)
            if got:
                return {kv.key: kv.value for kv in got[-1][1].status[0].values}
    finally:
        close_node(node)
    raise TimeoutError("no sim/stats from the sim")
