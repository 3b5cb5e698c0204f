"""The deploy node's parameters, one dataclass (`declare` makes them ROS parameters with
their types, ranges and descriptions; docs/reference.md and config/deploy_node.yaml are
generated from it)."""

from __future__ import annotations

from dataclasses import dataclass

from cmaml_ros.env.config import SUITES
from cmaml_ros.ros.params import param

__all__ = ["DeployParams"]


@dataclass
class DeployParams:
    """The deploy node's ROS parameters (docs/reference.md is generated from them)."""

    policy: str = param(
        "",
        "policy to deploy: a run directory, an init or a checkpoint; or `wander`, a scripted "
        "explorer (ahead at a random speed in [0.3, 1], turning at random in [-0.8, 0.8]: "
        "env.policies.Wanderer) that meets hazards on every layout, for recording a risk "
        "critic's bags",
    )
    seed: int = param(0, "policy:=wander: the seed of its random draws", read_only=True)
    max_commands: int = param(
        0,
        "after this many commands the node stops the robot (a zero command) and ends with "
        "status 0, as a recording run ends; 0: never",
        lo=0,
        read_only=True,
    )
    suite: str = param("env2", "the task suite the policy was trained for", choices=tuple(SUITES))
    goal_lidar: bool = param(False, "the policy sees the goal")
    trusted_keys: str = param(
        "",
        "a file of trusted Ed25519 public keys (cmaml-ros keys new): the `policy` checkpoint "
        "must carry a signature by one of them (cmaml-ros keys sign), and only policy messages "
        "one of them signed, newer than the last accepted, are hot-swapped in (refused ones "
        "are counted and logged); '': any valid policy on the domain",
        read_only=True,
    )
    observe: str = param(
        "step",
        "what the policy observes: the sim's `step` message (step), or the standard sensor "
        "topics imu, velocimeter, magnetometer and lidar/* matched by stamp (sensors), as a "
        "robot without our message publishes them",
        choices=("step", "sensors"),
        read_only=True,
    )
    sensor_tolerance_s: float = param(
        0.005, "observe:=sensors: a frame's stamps match within this", lo=0.0, hi=0.999,
        read_only=True,
    )  # fmt: skip
    min_subscribers: int = param(
        0,
        "autostart: activate only once this many subscriptions have matched the command topic "
        "(e.g. the sim and a recorder, so that a recording holds the first command), waiting "
        "at most 10 s, then activating with a warning; 0: at once",
        lo=0,
        read_only=True,
    )
    autostart: bool = param(
        False,
        "configure and activate at start (as nav2's lifecycle manager autostart does); a "
        "policy that does not load then ends the node with exit status 2",
        read_only=True,
    )
