"""Our planar vase against a free box on a floor (Safety-Gymnasium's vase); docs/world.md."""

import numpy as np
import pytest
from vase_oracle import METRICS, Push, push_oracle, push_ours, ratios, scenario_set

from cmaml_ros.env import ENV1, ENV2
from cmaml_ros.env.model import compiled_model


def test_planar_vase_matches_the_free_box_oracle_within_0_8_to_1_25():
    # Seeds 100..107: pushes the fit (seeds 0..7) never saw. Bounds are the target;
    # MuJoCo is deterministic on one thread, so this is exact for the pinned version.
    oracle, ours, r = ratios(ENV1, scenario_set(100))
    bad = {k: round(v, 3) for k, v in r.items() if not 0.8 <= v <= 1.25}
    assert not bad, f"ours / oracle out of [0.8, 1.25]: {bad}; oracle {oracle}, ours {ours}"


def test_a_pushed_oracle_vase_and_ours_both_move_turn_cost_and_stop():
    # Full thrust into the vase for 30 steps, then full reverse: the robot backs away.
    acts = np.array([(1.0, 0.0)] * 30 + [(-1.0, 0.0)] * 120)
    push = Push("push and back off", (0.3, 0.02, 0.0), acts)
    for fn in (push_oracle, push_ours):
        m = fn(ENV1, push)
        assert set(m) == set(METRICS)
        assert m["disp"] > 0.1 and m["rot"] > 0.01 and m["contact"] >= 1, (fn.__name__, m)
        assert m["vel"] > m["contact"], f"{fn.__name__}: a knocked vase keeps moving {m}"
        # ... and then stops: it costs for well under 1.2 s (60 steps) after the last touch
        assert 0 < m["after"] < 60, f"{fn.__name__}: {m}"


@pytest.mark.parametrize("cfg", [ENV1, ENV2])
def test_vase_joints_take_no_default_damping_and_the_hinge_has_friction(cfg):
    model, index = compiled_model(cfg)
    hinge = index.vase_qvel[:, 2]
    slides = index.vase_qvel[:, :2].ravel()
    assert np.all(model.dof_damping[hinge] == 0.0)
    assert np.all(model.dof_frictionloss[hinge] > 0.0)
    assert np.allclose(model.dof_damping[slides], cfg.vase_slide_damping)


def test_robot_dynamics_stay_within_centimetres_of_a_safety_gymnasium_style_reference():
    # Reference: slides along the reset heading, a floor, warm start carried (SG's build).
    # Same physics, another rounding path: trajectories agree to 1e-9 for the first steps
    # and drift apart by the ringing yaw servo; README: the distribution over 32 sequences.
    from dynamics_reference import divergence, sequences

    for seed in (0, 1):
        for kind, acts in sequences(seed).items():
            d = divergence(0.3 + seed, acts)
            assert d["first_step_over_1e-9"] >= 3, (kind, d)
            assert d["pos_m@300"] < 0.05 and d["yaw_rad@300"] < 0.1, (kind, d)
