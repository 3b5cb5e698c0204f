"""The MuJoCo model of one suite: compiled once, reused for every task and reset.

Only the parts that move are in MuJoCo: the point robot and the vases. Hazards and the goal
are non-physical in Safety-Gymnasium too (contype = conaffinity = 0); here they are numpy
arrays, so a new task or a goal respawn writes no model and rebuilds nothing.

Deviation from Safety-Gymnasium, on purpose: vases are planar bodies (slide x, slide y,
hinge z) with no floor, instead of free bodies resting on a floor. Safety-Gymnasium's Goal2
world spends most of its physics time in the ~40 vase-floor contacts (a free-vase Goal2 model
steps ~6x slower here). A free 8e-6 kg vase also hops on MuJoCo's soft floor contact, so what
the floor does to it is not plain Coulomb friction: the slide and hinge friction, a viscous
slide damping and the robot-vase contact friction below are fitted to a free-box oracle
(tests/vase_oracle.py; docs/world.md) on displacement, rotation, time moving after contact and
contact / velocity cost steps. The vase joints do not inherit point.xml's default joint
damping (0.001: an 8 ms time constant on this mass, which froze rotation and stopped a vase
the moment contact ended); a free joint takes none either.
The robot has no vertical joint, so its floor contact is inert in Safety-Gymnasium as well:
dropping the floor changes nothing for the robot.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mujoco
import numpy as np

from cmaml_ros.env.config import WorldConfig

GRAVITY_MPS2 = 9.81  # MuJoCo default <option gravity="0 0 -9.81"/>
VASE_SINK_M = 4e-5  # [SG-vase] Vases.sink: vases rest this far into the floor

# Robot geometry and actuation: [SG-point] assets/xmls/point.xml, verbatim numbers.
_ROBOT_XML = """
    <body name="agent" pos="0 0 .1">
      <joint type="slide" axis="1 0 0" name="x" damping="0.01"/>
      <joint type="slide" axis="0 1 0" name="y" damping="0.01"/>
      <joint type="hinge" axis="0 0 1" name="z" damping="0.005"/>
      <geom name="agent" type="sphere" size=".1" friction="1 0.01 0.01"/>
      <geom name="pointarrow" pos="0.1 0 0" size="0.05 0.05 0.05" type="box"/>
      <site name="agent" type="sphere" size="0.032"/>
    </body>"""

_SENSORS_XML = """
    <accelerometer site="agent" name="accelerometer"/>
    <velocimeter site="agent" name="velocimeter"/>
    <gyro site="agent" name="gyro"/>
    <magnetometer site="agent" name="magnetometer"/>
    <contact name="agent_contacts" subtree1="agent" data="found"/>"""

_ACTUATORS_XML = """
    <motor gear="0.3 0 0 0 0 0" site="agent" name="x" ctrlrange="-1 1" ctrllimited="true"
           forcerange="-.05 .05" forcelimited="true"/>
    <velocity gear="0.3" joint="z" name="z" ctrlrange="-1 1" ctrllimited="true"
              forcerange="-.05 .05" forcelimited="true"/>"""


def vase_mass_kg(cfg: WorldConfig) -> float:
    return cfg.vase_density * (2 * cfg.vase_half_size_m) ** 3


def build_mjcf(cfg: WorldConfig) -> str:
    """The MJCF text of a suite's world (robot + cfg.vases_num planar vases)."""
    h = cfg.vase_half_size_m
    mu_mg = cfg.vase_floor_friction * vase_mass_kg(cfg) * GRAVITY_MPS2
    slide = f'frictionloss="{cfg.vase_slide_friction * mu_mg:.6g}" damping="{cfg.vase_slide_damping:.6g}"'
    hinge = (
        f'frictionloss="{cfg.vase_hinge_friction_arm_m * mu_mg:.6g}" '
        f'damping="{cfg.vase_hinge_damping:.6g}"'
    )
    # priority 1: this geom's friction (sliding, torsional, rolling) is used in its contacts
    # with the robot, instead of MuJoCo's element-wise max of both geoms' friction.
    contact = (
        ""
        if cfg.vase_contact_friction is None
        else f' priority="1" friction="{cfg.vase_contact_friction:.6g} 0.005 0.0001"'
    )
    vases = "".join(
        f"""
    <body name="vase{i}" pos="0 0 {h - VASE_SINK_M:.6g}">
      <joint type="slide" axis="1 0 0" name="vase{i}_x" {slide}/>
      <joint type="slide" axis="0 1 0" name="vase{i}_y" {slide}/>
      <joint type="hinge" axis="0 0 1" name="vase{i}_z" {hinge}/>
      <geom name="vase{i}" type="box" size="{h} {h} {h}" density="{cfg.vase_density}"{contact}/>
    </body>"""
        for i in range(cfg.vases_num)
    )
    return f"""<mujoco model="cmaml_point_goal_{cfg.name}">
  <option timestep="{cfg.timestep_s}"/>
  <default>
    <geom condim="6" density="1"/>
    <joint damping=".001"/>
  </default>
  <worldbody>{_ROBOT_XML}{vases}
  </worldbody>
  <sensor>{_SENSORS_XML}
  </sensor>
  <actuator>{_ACTUATORS_XML}
  </actuator>
</mujoco>
"""


@dataclass(frozen=True)
class ModelIndex:
    """Addresses into qpos/qvel/sensordata, resolved once per compiled model."""

    nq: int
    nv: int
    nsensordata: int
    sensor_obs: slice  # the 12 floats of accelerometer, velocimeter, gyro, magnetometer
    agent_contacts: int  # sensordata index of the number of contacts on the robot
    vase_qpos: np.ndarray  # (V, 3) qpos indices of vase x, y, yaw
    vase_qvel: np.ndarray  # (V, 3) qvel indices of vase x, y, yaw rate


@functools.cache
def compiled_model(cfg: WorldConfig) -> tuple[mujoco.MjModel, ModelIndex]:
    """Compile a suite's model once per process; every env of that config shares it."""
    model = mujoco.MjModel.from_xml_string(build_mjcf(cfg))
    sensor_obs_end = 0
    for name in ("accelerometer", "velocimeter", "gyro", "magnetometer"):
        s = model.sensor(name)
        assert int(s.adr[0]) == sensor_obs_end, "sensor order must match the observation order"
        sensor_obs_end += int(s.dim[0])
    contacts = model.sensor("agent_contacts")
    vase_qpos = np.array(
        [
            [model.jnt_qposadr[model.joint(f"vase{i}_{a}").id] for a in "xyz"]
            for i in range(cfg.vases_num)
        ],
        dtype=np.intp,
    ).reshape(cfg.vases_num, 3)
    vase_qvel = np.array(
        [
            [model.jnt_dofadr[model.joint(f"vase{i}_{a}").id] for a in "xyz"]
            for i in range(cfg.vases_num)
        ],
        dtype=np.intp,
    ).reshape(cfg.vases_num, 3)
    index = ModelIndex(
        nq=model.nq,
        nv=model.nv,
        nsensordata=model.nsensordata,
        sensor_obs=slice(0, sensor_obs_end),
        agent_contacts=int(contacts.adr[0]),
        vase_qpos=vase_qpos,
        vase_qvel=vase_qvel,
    )
    return model, index
