"""ROS-free MuJoCo point-goal world (Safety-Gymnasium Point + Goal semantics), task suites."""

import gymnasium

from cmaml_ros.env.config import ENV1, ENV2, SUITES, ConfigError, WorldConfig, suite_config
from cmaml_ros.env.layout import Layout, sample_layout
from cmaml_ros.env.point_goal import PointGoalEnv, VectorEnv
from cmaml_ros.env.tasks import TaskSuite, UnknownTaskError, task_suite
from cmaml_ros.env.world import ActionError, BatchWorld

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
