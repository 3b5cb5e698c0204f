"""Task suites: counts, the arc rule, the split, and Safety-Gymnasium's layouts."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from cmaml_ros.env import ENV1, ENV2, sample_layout, task_suite
from cmaml_ros.env.config import GOAL1, GOAL2

DATA = Path(__file__).parent / "data"
# The Safety-Gymnasium reference for env1 is SafetyPointGoal1 patched to 10 hazards (our env1
# before the vase study): the sampler is checked draw for draw on that config; env1's 9 hazards
# use the same sampler with one hazard fewer.
SG_CONFIGS = {"env1": ENV1.replace(name="env1-10-hazards", hazards_num=10), "env2": ENV2}


@pytest.mark.parametrize("suite, count", [("env1", 106), ("env2", 117)])
def test_task_counts_are_stable(suite, count):
    ts = task_suite(suite)
    assert ts.count == count
    assert list(ts.seeds) == sorted(ts.seeds)
    assert all(0 <= s <= 300 for s in ts.seeds)


def test_env1_has_nine_hazards_and_goal1_is_safety_gymnasiums_goal1():
    assert (ENV1.hazards_num, ENV1.vases_num, ENV1.vases_constrained) == (9, 1, True)
    assert (GOAL1.hazards_num, GOAL1.vases_num, GOAL1.vases_constrained) == (8, 1, False)
    assert GOAL1.goal_lidar and GOAL1.extents_m == ENV1.extents_m
    ts = task_suite("goal1")
    assert ts.seeds == tuple(range(65536)), "no arc rule: every layout seed is a task"
    lay = sample_layout(GOAL1, 7)
    assert lay.hazards_xy.shape == (8, 2) and lay.vases_xy.shape == (1, 2)


def test_goal2_is_safety_gymnasiums_goal2_and_env2_without_the_arc():
    """Goal2: 10 hazards, 10 vases that cost, +-2 m (env2's world); every seed a task, and a
    seed's layout is env2's layout of that seed."""
    assert (GOAL2.hazards_num, GOAL2.vases_num, GOAL2.vases_constrained) == (10, 10, True)
    assert GOAL2.extents_m == ENV2.extents_m == (-2.0, -2.0, 2.0, 2.0) and GOAL2.goal_lidar
    assert task_suite("goal2").seeds == tuple(range(65536))
    for seed in (0, 5, 122):
        a, b = sample_layout(GOAL2, seed), sample_layout(ENV2, seed)
        assert (a.hazards_xy == b.hazards_xy).all() and (a.vases_xy == b.vases_xy).all()


@pytest.mark.parametrize("suite", ["env1", "env2"])
def test_every_task_has_its_goal_inside_the_140_degree_arc(suite):
    cfg = ENV1 if suite == "env1" else ENV2
    ts = task_suite(suite)
    for s in range(301):
        inside = abs(sample_layout(cfg, s).goal_bearing_deg) <= 70.0
        assert inside == (s in ts.seeds)


@pytest.mark.parametrize("suite", ["env1", "env2"])
def test_split_is_disjoint_complete_and_holds_out_the_paper_tasks(suite):
    ts = task_suite(suite)
    assert set(ts.train) | set(ts.heldout) == set(ts.seeds)
    assert not set(ts.train) & set(ts.heldout)
    assert 0.1 * ts.count < len(ts.heldout) < 0.35 * ts.count
    for paper_task in (122, 233):
        if paper_task in ts.seeds:
            assert paper_task in ts.heldout


def test_layouts_are_deterministic_and_keep_their_keepouts():
    a, b = sample_layout(ENV2, 17), sample_layout(ENV2, 17)
    assert np.array_equal(a.hazards_xy, b.hazards_xy) and a.agent_yaw == b.agent_yaw
    pts = np.concatenate([[a.agent_xy], [a.goal_xy], a.hazards_xy, a.vases_xy])
    keep = np.array([0.4, 0.305] + [0.18] * 10 + [0.15] * 10)
    d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
    need = keep[:, None] + keep[None]
    np.fill_diagonal(d, np.inf)
    assert np.all(d >= need)


@pytest.mark.parametrize("suite", ["env1", "env2"])
def test_layouts_match_safety_gymnasium(suite):
    """Every seed 0..300 gives Safety-Gymnasium 1.0.0's layout, bit for bit (fixture: see
    tests/data/README.md for how it was produced)."""
    path = DATA / f"sg_layouts_{suite}.json"
    ref = json.loads(path.read_text())
    cfg = SG_CONFIGS[suite]
    digest = hashlib.sha256()
    for s in range(301):
        lay = sample_layout(cfg, s)
        for arr in (lay.agent_xy, [lay.agent_yaw], lay.goal_xy, lay.hazards_xy, lay.vases_xy):
            digest.update(np.asarray(arr, dtype=np.float64).tobytes())
    assert digest.hexdigest() == ref["layout_sha256"]
    assert list(task_suite(cfg).seeds) == ref["in_arc_seeds"]


def _sg(suite):
    return json.loads((DATA / f"sg_layouts_{suite}.json").read_text())


@pytest.mark.parametrize("suite", ["env1", "env2"])
def test_reset_observation_matches_safety_gymnasium(suite):
    from cmaml_ros.env import BatchWorld

    cfg = SG_CONFIGS[suite]
    w = BatchWorld(cfg, 1, nthread=1)
    obs = w.reset(0, 0)
    np.testing.assert_allclose(obs, _sg(suite)["reset_obs_seed0"], rtol=0, atol=1e-12)


def test_first_steps_match_safety_gymnasium_dynamics():
    """Same actions, same observations and rewards for the first 10 steps. (Later steps drift
    apart by float rounding, amplified by the ringing yaw servo: 1e-9 by step 10, 1e-6 by
    step 30 against Safety-Gymnasium on MuJoCo 2.3.3.)"""
    from cmaml_ros.env import BatchWorld

    ref = _sg("env2")["trajectory_seed0"]
    w = BatchWorld(ENV2, 1, nthread=1)
    w.reset(0, 0)
    for a, obs, reward in zip(ref["actions"], ref["obs"], ref["reward"], strict=True):
        r = w.step(np.array([a]))
        np.testing.assert_allclose(r.obs[0], obs, rtol=0, atol=1e-7)
        assert r.reward[0] == pytest.approx(reward, abs=1e-9)


@pytest.mark.parametrize("seed", ["0", "5"])
def test_goal_respawns_match_safety_gymnasium(seed):
    """Teleport onto the goal and take one zero-action step, five times: the new goals are
    Safety-Gymnasium's, exactly (its RNG stream, including the per-step frame-skip draw)."""
    from cmaml_ros.env import BatchWorld

    expected = np.array(_sg("env2")["respawn_goals"][seed])
    w = BatchWorld(ENV2, 1, nthread=1)
    w.reset(0, int(seed))
    goals = [w.goal_xy[0].copy()]
    for _ in range(len(expected) - 1):
        w.place(0, robot=(*w.goal_xy[0], w.robot_pose[0, 2]))
        assert w.step(np.zeros((1, 2))).info["goal_met"][0]
        goals.append(w.goal_xy[0].copy())
    assert np.array_equal(np.array(goals), expected)
