"""ROS 2: the `ros2`-like tools this project provides (topic, node, param, bag, ...), the
discovery server and the node-stack demo: a verb per file (ros2cli's shape), each with its
`register(sub)`, registered here in the order `cmaml-ros --help` lists them.

Each verb imports what it uses when it runs (imports inside the functions, on purpose): a
tool call or `--version` must not pay for torch, MuJoCo or rclpy it does not need."""

from __future__ import annotations

from cmaml_ros.cli.ros import (
    action,
    bag,
    daemon,
    demo,
    discovery_server,
    interface,
    keys,
    launch,
    lifecycle,
    node,
    param,
    service,
    topic,
)

VERBS = (
    discovery_server,
    topic,
    daemon,
    node,
    param,
    lifecycle,
    action,
    bag,
    service,
    interface,
    launch,
    keys,
    demo,
)


def register(sub) -> None:
    for verb in VERBS:
        verb.register(sub)
