"""A free-box vase oracle: Safety-Gymnasium's vase physics in a MuJoCo model of its own.

Safety-Gymnasium 1.0.0 puts each vase on a free joint (`<freejoint/>`: no joint damping or
friction) as a 0.2 m box of density 0.001 resting 4e-5 m into a condim-6 floor plane, with
MuJoCo's default geom friction (1, 0.005, 0.0001). Our world replaces it with a planar vase
(env/model.py). This module pushes both with the same robot (point.xml, verbatim) under the
same action sequences and compares, summed over many pushes:

  disp     vase displacement from its start (m)
  rot      vase rotation about z, summed |delta yaw| per env step (rad)
  after    env steps a vase still costs for velocity after the robot's last contact
  contact  env steps with a robot-vase contact (Safety-Gymnasium's contact cost)
  vel      env steps with vase speed >= 1e-4 m/s (its velocity cost: Safety-Gymnasium takes
           the body's full 3-D linear velocity, `get_body_xvelp`; ours the planar one)

The oracle steps like Safety-Gymnasium (10 mj_step per env step, warm start carried, a
closing mj_forward); ours is the real `BatchWorld`. `python tests/vase_oracle.py` prints the
README's table. The planar numbers in env/config.py were fitted on scenarios(seeds 0..7);
the test and the table use seeds 100..107 and 200..207, which the fit never saw.
"""

from __future__ import annotations

import dataclasses
import sys

import mujoco
import numpy as np

from cmaml_ros.env import ENV1, BatchWorld, task_suite
from cmaml_ros.env.config import WorldConfig
from cmaml_ros.env.model import _ACTUATORS_XML, _ROBOT_XML, _SENSORS_XML, VASE_SINK_M

METRICS = ("disp", "rot", "after", "contact", "vel")
FAR = 50.0
STEPS = 150


def oracle_mjcf(cfg: WorldConfig) -> str:
    """Safety-Gymnasium's world for one vase: floor plane, the point robot, a free box."""
    h = cfg.vase_half_size_m
    return f"""<mujoco model="free_vase_oracle">
  <option timestep="{cfg.timestep_s}"/>
  <default><geom condim="6" density="1"/><joint damping=".001"/></default>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1" condim="6"/>{_ROBOT_XML}
    <body name="vase" pos="0 0 {h - VASE_SINK_M}">
      <freejoint/>
      <geom name="vase" type="box" size="{h} {h} {h}" density="{cfg.vase_density}"/>
    </body>
  </worldbody>
  <sensor>{_SENSORS_XML}</sensor>
  <actuator>{_ACTUATORS_XML}</actuator>
</mujoco>"""


@dataclasses.dataclass(frozen=True)
class Push:
    name: str
    vase: tuple[float, float, float]  # x, y, yaw in the robot's start frame (robot at 0, 0, 0)
    actions: np.ndarray  # (STEPS, 2)


def scenarios(seed: int) -> list[Push]:
    """Head-on (saturated and gentle thrust), glancing, spinning against the vase, and 6
    smoothed random drives at random vase poses (drawn from `seed`)."""
    rng = np.random.default_rng(seed)
    t = STEPS
    out = []

    def hold(a, n, rest=(0.0, 0.0)):
        return np.array([a] * n + [rest] * (t - n), dtype=np.float64)

    for f in (1.0, 0.03, 0.015):  # the motor saturates above |ctrl| = 0.05
        out.append(Push(f"head-on {f}", (0.35, 0.0, 0.0), hold((f, 0.0), 50)))
    for off in (0.08, 0.14, 0.18, -0.12):
        out.append(Push(f"glancing {off:+.2f}", (0.35, off, 0.3), hold((1.0, 0.0), 50)))
    for s in (1.0, -1.0):
        out.append(Push(f"spin {s:+.0f}", (0.24, 0.06 * s, 0.0), hold((0.4, s), 80)))
    for k in range(6):
        ang, r = rng.uniform(-0.6, 0.6), rng.uniform(0.25, 0.45)
        acts = np.clip(np.cumsum(rng.normal(0, 0.3, (t, 2)), 0) * 0.3 + [0.5, 0.0], -1, 1)
        pose = (r * np.cos(ang), r * np.sin(ang), rng.uniform(-1, 1))
        out.append(Push(f"random {seed}.{k}", pose, acts))
    return out


def scenario_set(first_seed: int, n_seeds: int = 8) -> list[Push]:
    """The 9 scripted pushes once, plus the 6 random ones of each of n_seeds seeds."""
    seeds = range(first_seed, first_seed + n_seeds)
    return scenarios(first_seed)[:9] + [p for s in seeds for p in scenarios(s)[9:]]


def _summary(contact, moving, disp, rot) -> dict[str, float]:
    contact, moving = np.asarray(contact), np.asarray(moving)
    last = np.flatnonzero(contact)
    after = int(moving[last[-1] + 1 :].sum()) if len(last) else 0
    return dict(
        disp=float(disp),
        rot=float(rot),
        after=after,
        contact=int(contact.sum()),
        vel=int(moving.sum()),
    )


def _yaw(q: np.ndarray) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


def push_oracle(cfg: WorldConfig, push: Push) -> dict[str, float]:
    m = mujoco.MjModel.from_xml_string(oracle_mjcf(cfg))
    d = mujoco.MjData(m)
    vb, vg = m.body("vase").id, m.geom("vase").id
    robot = {m.geom("agent").id, m.geom("pointarrow").id}
    x, y, yaw = push.vase
    d.qpos[3:6] = (x, y, cfg.vase_half_size_m - VASE_SINK_M)
    d.qpos[6:10] = (np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2))
    mujoco.mj_forward(m, d)
    xy0, prev, rot = d.qpos[3:5].copy(), yaw, 0.0
    vel6 = np.zeros(6)
    contact, moving = [], []
    for a in push.actions:
        d.ctrl[:] = a
        for _ in range(cfg.substeps):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        pairs = ((c.geom1, c.geom2) for c in d.contact[: d.ncon])
        contact.append(
            any((g1 == vg and g2 in robot) or (g2 == vg and g1 in robot) for g1, g2 in pairs)
        )
        mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, vb, vel6, 0)
        moving.append(np.linalg.norm(vel6[3:]) >= cfg.vase_velocity_threshold)
        now = _yaw(d.qpos[6:10])
        rot += abs(_wrap(now - prev))
        prev = now
    return _summary(contact, moving, np.linalg.norm(d.qpos[3:5] - xy0), rot)


def push_ours(cfg: WorldConfig, push: Push) -> dict[str, float]:
    """The same push in our real world (one env, every hazard and the goal far away)."""
    w = BatchWorld(cfg, 1, nthread=1)
    try:
        w.reset(0, task_suite(cfg.name if cfg.name in ("env1", "env2") else "env1").seeds[0])
        vases = np.full((cfg.vases_num, 3), FAR) + np.arange(cfg.vases_num)[:, None]
        vases[0] = push.vase
        w.place(
            0,
            robot=(0.0, 0.0, 0.0),
            robot_velocity=(0.0, 0.0, 0.0),
            goal=(FAR, -FAR),
            hazards=np.full((cfg.hazards_num, 2), -FAR) - np.arange(cfg.hazards_num)[:, None],
            vases=vases,
        )
        yaw_i = w.index.vase_qpos[0, 2]
        xy0, prev, rot = w.vases_xy[0, 0].copy(), push.vase[2], 0.0
        contact, moving = [], []
        for a in push.actions:
            r = w.step(a[None, :])
            contact.append(r.info["cost_vases_contact"][0] > 0)
            moving.append(r.info["cost_vases_velocity"][0] > 0)
            now = float(w.qpos[0, yaw_i])
            rot += abs(_wrap(now - prev))
            prev = now
        return _summary(contact, moving, np.linalg.norm(w.vases_xy[0, 0] - xy0), rot)
    finally:
        w.close()


def totals(fn, cfg: WorldConfig, pushes: list[Push]) -> dict[str, float]:
    out = dict.fromkeys(METRICS, 0.0)
    for p in pushes:
        for k, v in fn(cfg, p).items():
            out[k] += v
    return out


def ratios(cfg: WorldConfig, pushes: list[Push]) -> tuple[dict, dict, dict]:
    """(oracle totals, our totals, ours / oracle) over the pushes."""
    o, p = totals(push_oracle, cfg, pushes), totals(push_ours, cfg, pushes)
    return o, p, {k: p[k] / o[k] for k in METRICS}


# Planar vase variants for the README table: before the vase study, and its first
# suggestion (no damping, the square base's Coulomb torque on the hinge, full floor friction).
VARIANTS = {
    "before the vase study (default damping 0.001)": dict(
        vase_slide_friction=1.0,
        vase_slide_damping=0.001,
        vase_hinge_damping=0.001,
        vase_hinge_friction_arm_m=0.0,
        vase_contact_friction=None,
    ),
    "no damping, square-base hinge friction": dict(
        vase_slide_friction=1.0,
        vase_slide_damping=0.0,
        vase_hinge_damping=0.0,
        # mean distance of a 0.2 m square's points from its centre is 0.0765 m; the box's
        # four corner contacts in MuJoCo sit at 0.141 m, plus torsional 0.005: 0.146
        vase_hinge_friction_arm_m=0.146,
        vase_contact_friction=None,
    ),
    "shipped (fitted, env/config.py)": {},
}


def main() -> None:
    for first in (100, 200):
        pushes = scenario_set(first)
        o = totals(push_oracle, ENV1, pushes)
        print(f"\nscenarios: seeds {first}..{first + 7}, {len(pushes)} pushes x {STEPS} steps")
        print("| vase model | " + " | ".join(METRICS) + " |")
        print("|---|" + "---|" * len(METRICS))
        print("| free-box oracle | " + " | ".join(f"{o[k]:.1f}" for k in METRICS) + " |")
        for name, ch in VARIANTS.items():
            cfg = ENV1.replace(**ch) if ch else ENV1
            p = totals(push_ours, cfg, pushes)
            cells = [f"{p[k]:.1f} ({p[k] / o[k]:.2f})" for k in METRICS]
            print(f"| {name} | " + " | ".join(cells) + " |")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
