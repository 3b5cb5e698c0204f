"""The sim's frame tree as tf2_msgs/TFMessage: map -> odom -> base_link -> lidar.

map and odom coincide (the sim's odometry is exact, so no drift separates them); base_link
is the robot's ground point with its heading; lidar sits at base_link's origin
(`contract.LIDAR_OFFSET`). Robot i of a batched sim has `robot<i>/odom`, `robot<i>/base_link`
and `robot<i>/lidar`; a single robot's frames are unprefixed, as its other messages name them.
tf2_msgs is not on PyPI: `scripts/build_interfaces.py` builds it from upstream's definition.
"""

from __future__ import annotations

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import TransformStamped
from tf2_msgs.msg import TFMessage

from cmaml_ros.msgs_py import contract as C


def frame_prefixes(num_robots: int) -> list[str]:
    return [""] if num_robots == 1 else [C.ROBOT_NS.format(i) + "/" for i in range(num_robots)]


def _tf(stamp: Time, parent: str, child: str, xyz=(0.0, 0.0, 0.0), yaw: float = 0.0):
    t = TransformStamped()
    t.header.stamp, t.header.frame_id, t.child_frame_id = stamp, parent, child
    t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = map(
        float, xyz
    )
    t.transform.rotation.z, t.transform.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return t


def tf_message(stamp: Time, poses, prefixes: list[str], robots) -> TFMessage:
    """odom -> base_link of each robot in `robots` (poses: (B, 3) x, y, yaw)."""
    return TFMessage(
        transforms=[
            _tf(
                stamp,
                prefixes[i] + C.FRAME_ODOM,
                prefixes[i] + C.FRAME_BASE,
                (poses[i][0], poses[i][1], 0.0),
                float(poses[i][2]),
            )
            for i in robots
        ]
    )


def tf_static_message(stamp: Time, prefixes: list[str]) -> TFMessage:
    """map -> odom and base_link -> lidar of every robot (one latched message, as tf2's
    static broadcaster sends all its transforms)."""
    out = []
    for pre in prefixes:
        out.append(_tf(stamp, C.FRAME_MAP, pre + C.FRAME_ODOM))
        out.append(_tf(stamp, pre + C.FRAME_BASE, pre + C.FRAME_LIDAR, C.LIDAR_OFFSET))
    return TFMessage(transforms=out)
