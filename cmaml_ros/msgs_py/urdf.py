"""The point robot as a URDF, for `robot_description` (RViz's and Foxglove's RobotModel).

Its numbers are the MuJoCo model's (`env/model.py`, Safety-Gymnasium's point.xml): a sphere
of radius 0.1 m whose centre is 0.1 m above base_link (base_link is the robot's ground
point: the pose topics carry z = 0), and the heading box of half-size 0.05 m at x = 0.1 m.
`tests/test_viz.py` checks them against the compiled MuJoCo model. The robot has no joints a
URDF could name: its slide and hinge joints are its planar pose, which /tf carries.
"""

from __future__ import annotations

from cmaml_ros.msgs_py import contract as C

BODY_Z_M = 0.1
SPHERE_RADIUS_M = 0.1
ARROW_X_M = 0.1
ARROW_HALF_M = 0.05


def robot_urdf() -> str:
    x, z, h, r = ARROW_X_M, BODY_Z_M, ARROW_HALF_M, SPHERE_RADIUS_M
    lx, ly, lz = C.LIDAR_OFFSET
    return f"""<?xml version="1.0"?>
<robot name="point">
  <material name="body"><color rgba="0.85 0.2 0.2 1"/></material>
  <material name="arrow"><color rgba="0.95 0.8 0.1 1"/></material>
  <link name="{C.FRAME_BASE}">
    <visual>
      <origin xyz="0 0 {z}"/>
      <geometry><sphere radius="{r}"/></geometry>
      <material name="body"/>
    </visual>
    <visual>
      <origin xyz="{x} 0 {z}"/>
      <geometry><box size="{2 * h} {2 * h} {2 * h}"/></geometry>
      <material name="arrow"/>
    </visual>
    <collision>
      <origin xyz="0 0 {z}"/>
      <geometry><sphere radius="{r}"/></geometry>
    </collision>
  </link>
  <link name="{C.FRAME_LIDAR}"/>
  <joint name="lidar_joint" type="fixed">
    <parent link="{C.FRAME_BASE}"/>
    <child link="{C.FRAME_LIDAR}"/>
    <origin xyz="{lx} {ly} {lz}"/>
  </joint>
</robot>
"""
