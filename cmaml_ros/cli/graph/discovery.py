"""The graph as this process discovers it (the graph daemon does this once for every tool)."""

from __future__ import annotations

import time

import rclpy

from cmaml_ros.cli.graph.rows import node_names, topic_rows
from cmaml_ros.ros.calls import tool_node
from cmaml_ros.ros.session import STOP, close_node, ros_session

# The graph counts as discovered once it has not changed for this long: 1.5 of the period at
# which every participant of ours re-announces itself (ros/fastdds_profile.xml, 0.5 s).
SETTLE_S = 0.75


def _graph(node) -> tuple:
    return (
        tuple(sorted(node.get_node_names_and_namespaces())),
        tuple(sorted((n, tuple(t)) for n, t in node.get_topic_names_and_types())),
    )


def discover(node, seconds: float, settle_s: float = SETTLE_S) -> list[tuple[str, list[str]]]:
    """The topics once discovery settles: the graph (nodes and topics) unchanged for
    settle_s after the first other node appeared, or at most `seconds`. A fixed wait
    either returns a partial graph on a busy machine or wastes time on an idle one."""
    end = time.monotonic() + seconds
    last, stable_since = None, time.monotonic()
    while time.monotonic() < end and not STOP.requested:
        rclpy.spin_once(node, timeout_sec=0.05)
        now_graph, now = _graph(node), time.monotonic()
        if now_graph != last:
            last, stable_since = now_graph, now
        others = [n for n, _ns in now_graph[0] if n != node.get_name()]
        if others and now - stable_since >= settle_s:
            break
    return sorted(node.get_topic_names_and_types())


def topic_list(wait_s: float = 10.0, show_types: bool = True) -> list[str]:
    """The topics once discovery settled here (the CLI asks the graph daemon first)."""
    with ros_session():
        node = tool_node("topic_list")
        topics = discover(node, wait_s)
        close_node(node)
    return topic_rows(topics, show_types)


def node_list(wait_s: float = 10.0, show_hidden: bool = False) -> list[str]:
    """The nodes on the graph once discovery settled here (at most wait_s; the CLI asks the
    graph daemon first); helper nodes, whose names start with an underscore (ROS 2's
    convention), only with show_hidden."""
    with ros_session():
        node = tool_node("node_list")
        discover(node, wait_s)
        pairs, me = node.get_node_names_and_namespaces(), node.get_name()
        close_node(node)
    return node_names([(n, ns) for n, ns in pairs if n != me], show_hidden)
