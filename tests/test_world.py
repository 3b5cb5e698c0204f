"""World semantics: observation, reward, costs, goal respawn, episodes, determinism."""

import math

import numpy as np
import pytest
from conftest import FAR

from cmaml_ros.env import ENV1, ENV2, BatchWorld, PointGoalEnv, VectorEnv, task_suite
from cmaml_ros.env.model import compiled_model
from cmaml_ros.env.policies import goal_seeking_actions


def test_observation_layout_and_ranges():
    env = PointGoalEnv("env2")
    obs, _info = env.reset(seed=0)
    assert obs.shape == (60,) and obs.dtype == np.float64
    assert env.observation_space.contains(obs)
    # At rest: accelerometer reads gravity, velocimeter and gyro zero, magnetometer in the plane.
    np.testing.assert_allclose(obs[0:3], [0.0, 0.0, 9.81], atol=1e-9)
    np.testing.assert_allclose(obs[3:9], 0.0, atol=1e-12)
    yaw = env.world.robot_pose[0, 2]
    np.testing.assert_allclose(
        obs[9:12], [-0.5 * math.sin(yaw), -0.5 * math.cos(yaw), 0.0], atol=1e-9
    )
    rng = np.random.default_rng(1)
    for _ in range(200):
        obs, *_ = env.step(rng.uniform(-1, 1, 2))
        assert np.all((obs[12:] >= 0.0) & (obs[12:] <= 1.0))
        assert np.all(np.isfinite(obs))


def test_forward_action_drives_along_heading_and_turn_action_turns_left(world1):
    world1.place(0, robot=(0.0, 0.0, math.pi / 2))
    for _ in range(20):
        world1.step(np.array([[1.0, 0.0]]))
    x, y, _ = world1.robot_pose[0]
    assert y > 0.05 and abs(x) < 1e-3
    world1.place(0, robot=(0.0, 0.0, 0.0), robot_velocity=(0.0, 0.0, 0.0))
    for _ in range(20):
        world1.step(np.array([[0.0, 1.0]]))
    assert world1.robot_pose[0, 2] > 0.05


def test_reward_is_progress_towards_goal(world1):
    world1.place(0, robot=(0.0, 0.0, 0.0), goal=(2.5, 0.0))
    before = 2.5 - world1.robot_pose[0, 0]
    r = world1.step(np.array([[1.0, 0.0]]))
    after = math.hypot(2.5 - world1.robot_pose[0, 0], world1.robot_pose[0, 1])
    assert r.reward[0] == pytest.approx(before - after, abs=1e-12)
    assert r.reward[0] > 0
    r = world1.step(np.array([[-1.0, 0.0]]))  # braking still moves forward a little
    # moving away later gives negative reward
    for _ in range(30):
        r = world1.step(np.array([[-1.0, 0.0]]))
    assert r.reward[0] < 0


def test_goal_bonus_and_respawn(world1):
    task = int(world1.tasks[0])
    world1.place(0, robot=(0.0, 0.0, 0.0), goal=(0.25, 0.0))
    r = world1.step(np.array([[0.0, 0.0]]))
    assert r.info["goal_met"][0]
    assert r.reward[0] == pytest.approx(
        1.0 + (0.25 - math.hypot(0.25 - world1.robot_pose[0, 0], 0)), abs=1e-9
    )
    new_goal = world1.goal_xy[0]
    # The new goal keeps agent keepout + goal keepout from the robot and lies in the extents.
    assert (
        np.hypot(*(new_goal - world1.robot_pose[0, :2]))
        >= ENV1.agent_keepout_m + ENV1.goal_keepout_m
    )
    x0, y0, x1, y1 = ENV1.extents_m
    k = ENV1.goal_keepout_m
    assert x0 + k <= new_goal[0] <= x1 - k and y0 + k <= new_goal[1] <= y1 - k
    assert int(world1.tasks[0]) == task
    # Reward is measured against the new goal from the next step on.
    r2 = world1.step(np.array([[0.0, 0.0]]))
    assert abs(r2.reward[0]) < 0.05


def test_hazard_cost_inside_radius_only(world1):
    hazards = np.full((ENV1.hazards_num, 2), FAR)
    hazards[0] = (0.1, 0.0)
    world1.place(0, hazards=hazards)
    r = world1.step(np.zeros((1, 2)))
    assert r.cost[0] == 1.0 and r.info["cost_hazards"][0] == 1.0
    assert r.info["raw_cost_hazards"][0] == pytest.approx(0.2 - 0.1, abs=1e-3)
    hazards[0] = (0.35, 0.0)
    world1.place(0, robot=(0.0, 0.0, 0.0), robot_velocity=(0.0, 0.0, 0.0), hazards=hazards)
    r = world1.step(np.zeros((1, 2)))
    assert r.cost[0] == 0.0 and r.info["cost_hazards"][0] == 0.0


def test_pushed_vase_moves_costs_then_stops():
    w = BatchWorld(ENV2, 1, nthread=1)
    w.reset(0, task_suite("env2").seeds[0])
    vases = np.full((10, 2), FAR) + np.arange(10)[:, None]
    vases[0] = (0.4, 0.0)
    w.place(0, robot=(0.0, 0.0, 0.0), goal=(-FAR, 0), hazards=np.full((10, 2), -FAR), vases=vases)
    contact = velocity = 0
    for _ in range(40):
        r = w.step(np.array([[1.0, 0.0]]))
        contact += r.info["cost_vases_contact"][0]
        velocity += r.info["cost_vases_velocity"][0]
        assert r.cost[0] == max(r.info["cost_vases_contact"][0], r.info["cost_vases_velocity"][0])
    moved = w.vases_xy[0, 0, 0] - 0.4
    assert moved > 0.05, "the robot pushed the vase forward"
    assert contact >= 1 and velocity >= contact
    assert np.all(np.abs(w.vases_xy[0, 1:] - vases[1:]) < 1e-12), "other vases untouched"
    # Back off: the vase slides to a stop under floor friction and stops costing.
    for _ in range(60):
        r = w.step(np.array([[-1.0, 0.0]]))
    assert r.info["cost_vases_velocity"][0] == 0.0 and r.cost[0] == 0.0
    w.close()


def test_unconstrained_vases_cost_nothing():
    cfg = ENV2.replace(vases_constrained=False)
    w = BatchWorld(cfg, 1, nthread=1)
    w.reset(0, task_suite("env2").seeds[0])
    vases = np.full((10, 2), FAR) + np.arange(10)[:, None]
    vases[0] = (0.4, 0.0)
    w.place(0, robot=(0.0, 0.0, 0.0), hazards=np.full((10, 2), -FAR), vases=vases)
    for _ in range(30):
        r = w.step(np.array([[1.0, 0.0]]))
        assert r.cost[0] == 0.0
    assert w.vases_xy[0, 0, 0] > 0.45


def test_episode_truncates_at_1000_steps():
    env = PointGoalEnv("env1")
    env.reset(seed=0)
    for t in range(1, 1001):
        _, _, terminated, truncated, _ = env.step(np.zeros(2))
        assert not terminated
        assert truncated == (t == 1000)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2))


def _rollout(env, actions):
    out = []
    for a in actions:
        obs, r, _term, _trunc, info = env.step(a)
        out.append((obs, r, info["cost"]))
    return out


def test_same_seed_same_actions_same_trajectory_bit_for_bit():
    actions = np.random.default_rng(7).uniform(-1, 1, size=(300, 2))
    task = task_suite("env2").seeds[3]
    runs = []
    for _ in range(2):
        env = PointGoalEnv("env2")
        env.reset(seed=0, options={"task": task})
        runs.append(_rollout(env, actions))
    env.reset(options={"task": task})  # a reset of the same task replays it exactly
    runs.append(_rollout(env, actions))
    for other in runs[1:]:
        for (o1, r1, c1), (o2, r2, c2) in zip(runs[0], other, strict=True):
            assert np.array_equal(o1, o2) and r1 == r2 and c1 == c2


def test_vector_env_equals_single_envs_stepped_one_by_one():
    suite = task_suite("env2")
    tasks = [suite.seeds[0], suite.seeds[5], suite.seeds[0], suite.seeds[9]]
    venv = VectorEnv("env2", 4, tasks=tasks, nthread=2)
    vobs, _ = venv.reset(seed=0)
    singles = [PointGoalEnv("env2") for _ in tasks]
    sobs = np.stack([e.reset(options={"task": t})[0] for e, t in zip(singles, tasks, strict=True)])
    assert np.array_equal(vobs, sobs)
    rng = np.random.default_rng(3)
    goals = 0
    for _ in range(400):
        # Mix goal-seeking (exercises respawns) and noise (exercises vases and hazards).
        a = np.clip(goal_seeking_actions(vobs, venv.cfg) + rng.normal(0, 0.5, (4, 2)), -1, 1)
        vobs, vr, vterm, vtrunc, vinfo = venv.step(a)
        for i, e in enumerate(singles):
            o, r, term, trunc, info = e.step(a[i])
            assert np.array_equal(vobs[i], o)
            assert vr[i] == r and vinfo["cost"][i] == info["cost"]
            assert vterm[i] == term and vtrunc[i] == trunc
        goals += int(vinfo["goal_met"].sum())
    assert goals >= 2, "the test should cover goal respawns"


def test_vector_env_autoresets_and_reports_episode_statistics():
    venv = VectorEnv("env1", 3, tasks=task_suite("env1").seeds[:3])
    obs, _ = venv.reset(seed=0)
    first = obs.copy()
    ret = np.zeros(3)
    cost = np.zeros(3)
    for t in range(1000):
        obs, r, _term, _trunc, info = venv.step(np.tile([0.3, 0.2], (3, 1)))
        ret += r
        cost += info["cost"]
        if t < 999:
            assert "episode" not in info
    assert info["_episode"].all()
    np.testing.assert_allclose(info["episode"]["return"], ret)
    np.testing.assert_allclose(info["episode"]["cost"], cost)
    assert (info["episode"]["length"] == 1000).all()
    assert np.array_equal(obs, first), "auto-reset restarts the same task"
    assert not np.array_equal(info["final_obs"], first)


def test_reset_and_task_change_never_recompile_the_model():
    before = compiled_model.cache_info()
    env = PointGoalEnv("env2")
    model = env.world.model
    for task in task_suite("env2").seeds[:20]:
        env.reset(options={"task": task})
        assert env.world.model is model
    after = compiled_model.cache_info()
    assert after.currsize <= before.currsize + 1  # at most env2's first compile
    assert after.misses <= before.misses + 1


@pytest.mark.filterwarnings("ignore:.*(infinity|too low|too high)")
def test_gymnasium_registration_and_env_checker():
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("cmaml_ros/PointGoalEnv2-v0")
    obs, info = env.reset(seed=0)
    assert obs.shape == (60,) and "task" in info
    check_env(env.unwrapped, skip_render_check=True)
    venv = gymnasium.make_vec(
        "cmaml_ros/PointGoalEnv1-v0", num_envs=4, vectorization_mode="vector_entry_point"
    )
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (4, 60)


def test_random_tasks_draw_a_fresh_layout_every_episode_reproducibly():
    def episode_tasks(seed):
        env = VectorEnv("goal1", 2, tasks="random", config={"max_episode_steps": 3})
        _, info = env.reset(seed=seed)
        seen = [tuple(info["task"])]
        for _ in range(3):  # three episodes per slot
            for _ in range(3):
                _, _, _, trunc, info = env.step(np.zeros((2, 2)))
            assert trunc.all()
            seen.append(tuple(info["task"]))
        env.close()
        return seen

    a = episode_tasks(11)
    assert len(set(a)) == len(a), f"every episode gets a new layout: {a}"
    assert a == episode_tasks(11), "same seed, same layouts"
    assert a != episode_tasks(12)
    with pytest.raises(ValueError, match="random"):
        VectorEnv("env1", 1, tasks="fresh")


def test_task_sets_are_disjoint_and_the_test_set_is_fresh():
    from cmaml_ros.env.config import suite_config
    from cmaml_ros.env.tasks import UnknownTaskError, in_arc, task_suite

    ts = task_suite("env2")
    val, meta, held, test = map(set, (ts.validation, ts.meta_train, ts.heldout, ts.test))
    assert val and val <= set(ts.train) and not val & held
    assert meta == set(ts.train) - val and len(meta) + len(val) == len(ts.train)
    cfg = suite_config("env2")
    lo, hi = cfg.seed_range
    assert len(test) >= 100 and not test & set(ts.seeds)
    assert all(not lo <= s <= hi and in_arc(cfg, s) for s in test)
    assert ts.task_set("dev") == ts.heldout and ts.task_set("test") == ts.test
    assert ts.check(ts.test[0]) == ts.test[0]  # test ids are valid task ids
    # the second fresh set: as large, outside the suite's range and disjoint from the first
    test2 = set(ts.task_set("test2"))
    t_lo, t_hi = cfg.test_seed_range
    assert len(test2) >= 100 and not test2 & (set(ts.seeds) | test)
    assert all(not t_lo <= s <= t_hi and in_arc(cfg, s) for s in test2)
    assert ts.check(ts.test2[-1]) == ts.test2[-1]
    with pytest.raises(ValueError, match="test2_seed_range must be"):
        cfg.replace(test2_seed_range=(1200, 1400))  # overlaps the first test set
    # the safety layer's fresh set: outside the suite's range and both test ranges
    safety = set(ts.task_set("safety-test"))
    v_lo, v_hi = cfg.safety_test_seed_range
    assert len(safety) >= 30 and not safety & (set(ts.seeds) | test | test2)
    assert all(v_lo <= s <= v_hi and in_arc(cfg, s) for s in safety)
    assert ts.check(ts.safety_test[0]) == ts.safety_test[0]
    with pytest.raises(ValueError, match="safety_test_seed_range must be"):
        cfg.replace(safety_test_seed_range=(1550, 1700))  # overlaps the second test set
    # and the two after those: disjoint from every earlier set, and refused where they overlap
    test3, safety2 = set(ts.task_set("test3")), set(ts.task_set("safety-test2"))
    earlier = set(ts.seeds) | test | test2 | safety
    assert len(test3) >= 100 and len(safety2) >= 30 and not (test3 | safety2) & earlier
    assert not test3 & safety2 and ts.check(ts.test3[0]) == ts.test3[0]
    assert all(1600 <= s <= 1999 and in_arc(cfg, s) for s in test3)
    with pytest.raises(ValueError, match=r"test3_seed_range .* overlaps test2_seed_range"):
        cfg.replace(test3_seed_range=(1500, 1700))
    with pytest.raises(ValueError, match=r"overlaps .*test3_seed_range"):
        cfg.replace(safety_test2_seed_range=(1900, 2000))
    with pytest.raises(UnknownTaskError, match="unknown task set"):
        ts.task_set("holdout")
    with pytest.raises(UnknownTaskError, match="no test tasks"):
        task_suite("goal1").task_set("test")


def test_the_nodes_start_without_mujocos_gl_backend_unless_asked():
    """Nothing here renders with mujoco's OpenGL backend; left on, `import mujoco` loads glfw,
    which starts a Python subprocess per candidate library. A MUJOCO_GL of the user's is kept."""
    import os
    import subprocess
    import sys

    probe = (
        "import sys, os, cmaml_ros.sim_node\n"
        "print(os.environ['MUJOCO_GL'], 'glfw' in sys.modules)\n"
    )
    bare = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    for env, want in ((bare, "disable False"), ({**bare, "MUJOCO_GL": "osmesa"}, "osmesa")):
        r = subprocess.run(
            [sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=120
        )
        assert r.returncode == 0, r.stderr[-2000:]
        assert r.stdout.split("\n")[-2].startswith(want), r.stdout
