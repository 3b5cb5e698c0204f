"""ROS-free MuJoCo point-goal world (Safety-Gymnasium Point + Goal semantics), task suites."""

import importlib

import gymnasium

from cmaml_ros.env.config import ENV1, ENV2, SUITES, ConfigError, WorldConfig, suite_config

# The world's modules (MuJoCo: ~0.5 s to import) load on first use, so that what only needs
# the configs (the CLI's parser, `cmaml-ros node list`) starts fast (PEP 562).
_LAZY = {
    "Layout": "layout",
    "sample_layout": "layout",
    "PointGoalEnv": "point_goal",
    "VectorEnv": "point_goal",
    "TaskSuite": "tasks",
    "UnknownTaskError": "tasks",
    "task_suite": "tasks",
    "ActionError": "world",
    "BatchWorld": "world",
}


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"cmaml_ros.env.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'cmaml_ros.env' has no attribute {name!r}")


__all__ = [
    "ENV1",
    "ENV2",
    "SUITES",
    "ActionError",
    "BatchWorld",
    "ConfigError",
    "Layout",
    "PointGoalEnv",
    "TaskSuite",
    "UnknownTaskError",
    "VectorEnv",
    "WorldConfig",
    "sample_layout",
    "suite_config",
    "task_suite",
]

GYM_IDS = {"env1": "cmaml_ros/PointGoalEnv1-v0", "env2": "cmaml_ros/PointGoalEnv2-v0"}
for _suite, _id in GYM_IDS.items():
    if _id not in gymnasium.registry:
        gymnasium.register(
            id=_id,
            entry_point="cmaml_ros.env.point_goal:PointGoalEnv",
            vector_entry_point="cmaml_ros.env.point_goal:VectorEnv",
            kwargs={"suite": _suite},
        )
