"""Our robot dynamics against a Safety-Gymnasium-style reference over many action sequences.

The reference is the point robot as Safety-Gymnasium 1.0.0 builds it: the body placed at the
reset pose with its yaw as the body's orientation (so its slide joints run along the reset
heading, not the world axes), a condim-6 floor plane, the solver's warm start carried across
steps, 10 mj_step per env step. Ours is the real `BatchWorld` (slides along world axes, no
floor, warm start zeroed per step). Same physics; a different rounding path, amplified by the
ringing yaw velocity servo. `python tests/dynamics_reference.py` prints the distribution of
(a) the first step where the poses differ by more than 1e-9 (leaving float rounding) and
(b) the position / heading difference at steps 30, 100 and 300.
"""

from __future__ import annotations

import mujoco
import numpy as np

from cmaml_ros.env import ENV1, BatchWorld, task_suite
from cmaml_ros.env.model import _ACTUATORS_XML, _ROBOT_XML, _SENSORS_XML

FAR = 50.0


def reference_mjcf(yaw: float) -> str:
    # point.xml's robot (model.py), its body turned to the reset heading as SG places it
    head = '<body name="agent" pos="0 0 .1">'
    assert head in _ROBOT_XML
    body = _ROBOT_XML.replace(head, f'<body name="agent" pos="0 0 .1" euler="0 0 {yaw!r}">')
    return f"""<mujoco><compiler angle="radian"/><option timestep="0.002"/>
  <default><geom condim="6" density="1"/><joint damping=".001"/></default>
  <worldbody><geom name="floor" type="plane" size="5 5 0.1" condim="6"/>{body}</worldbody>
  <sensor>{_SENSORS_XML}</sensor><actuator>{_ACTUATORS_XML}</actuator></mujoco>"""


def reference_poses(yaw: float, actions: np.ndarray) -> np.ndarray:
    m = mujoco.MjModel.from_xml_string(reference_mjcf(yaw))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    bid = m.body("agent").id
    out = []
    for a in actions:
        d.ctrl[:] = a
        for _ in range(10):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        r = d.xmat[bid].reshape(3, 3)
        out.append((d.xpos[bid, 0], d.xpos[bid, 1], np.arctan2(r[1, 0], r[0, 0])))
    return np.array(out)


def our_poses(yaw: float, actions: np.ndarray) -> np.ndarray:
    w = BatchWorld(ENV1, 1, nthread=1)
    try:
        w.reset(0, task_suite("env1").seeds[0])
        w.place(
            0,
            robot=(0.0, 0.0, yaw),
            robot_velocity=(0.0, 0.0, 0.0),
            goal=(FAR, FAR),
            hazards=np.full((ENV1.hazards_num, 2), FAR) + np.arange(ENV1.hazards_num)[:, None],
            vases=np.full((ENV1.vases_num, 2), -FAR),
        )
        out = []
        for a in actions:
            w.step(a[None, :])
            out.append(w.robot_pose[0].copy())
        return np.array(out)
    finally:
        w.close()


def sequences(seed: int, t: int = 300) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    k = np.arange(t)[:, None]
    return {
        "constant": np.tile([0.03, 0.4], (t, 1)) * rng.uniform(0.5, 1.5, 2),
        "saturated": np.tile(rng.choice([-1.0, 1.0], 2), (t, 1)),
        "sinusoidal": np.hstack(
            [np.sin(k * 0.05 * rng.uniform(0.5, 2)), np.sin(k * 0.11 * rng.uniform(0.5, 2))]
        ),
        "random": rng.uniform(-1, 1, (t, 2)),
    }


def divergence(yaw: float, actions: np.ndarray) -> dict[str, float]:
    ref, ours = reference_poses(yaw, actions), our_poses(yaw, actions)
    pos = np.hypot(*(ref[:, :2] - ours[:, :2]).T)
    head = np.abs((ref[:, 2] - ours[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    worst = np.maximum(pos, head)
    left = np.flatnonzero(worst > 1e-9)
    out = {"first_step_over_1e-9": int(left[0]) + 1 if len(left) else len(actions) + 1}
    for s in (30, 100, 300):
        out[f"pos_m@{s}"], out[f"yaw_rad@{s}"] = float(pos[s - 1]), float(head[s - 1])
    return out


def main() -> None:
    rows = []
    for seed in range(8):
        yaw = float(np.random.default_rng(100 + seed).uniform(-np.pi, np.pi))
        for name, acts in sequences(seed).items():
            rows.append((name, divergence(yaw, acts)))
    keys = list(rows[0][1])
    print(f"{len(rows)} sequences (4 kinds x 8 seeds, random reset headings), 300 steps each")
    print("| figure | min | median | 90th pct | max |\n|---|---|---|---|---|")
    for k in keys:
        v = np.array([r[k] for _, r in rows])
        q = np.quantile(v, [0, 0.5, 0.9, 1.0])
        fmt = (lambda x: f"{x:.0f}") if k.startswith("first") else (lambda x: f"{x:.2e}")
        print(f"| {k} | " + " | ".join(fmt(x) for x in q) + " |")
    for kind in ("constant", "saturated", "sinusoidal", "random"):
        v = [r["first_step_over_1e-9"] for n, r in rows if n == kind]
        p = [r["pos_m@300"] for n, r in rows if n == kind]
        print(f"{kind:10s} first step over 1e-9: {v}; pos @300 max {max(p):.2e} m")


if __name__ == "__main__":
    main()
