"""Bad input: every error names the problem and the valid choices; nothing non-finite runs."""

import math

import numpy as np
import pytest

from cmaml_ros.env import (
    ENV1,
    ActionError,
    ConfigError,
    PointGoalEnv,
    UnknownTaskError,
    VectorEnv,
    suite_config,
    task_suite,
)


@pytest.fixture
def env():
    e = PointGoalEnv("env1")
    e.reset(seed=0)
    return e


@pytest.mark.parametrize("bad", [[np.nan, 0.0], [0.0, np.inf], [-np.inf, 1.0]])
def test_non_finite_action_is_refused_before_physics(env, bad):
    state = env.world._state.copy()
    with pytest.raises(ActionError, match="non-finite"):
        env.step(np.array(bad))
    assert np.array_equal(env.world._state, state), "the world did not move"


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((2, 2)), 0.5, "forward"])
def test_wrongly_shaped_action_is_refused(env, bad):
    with pytest.raises(ActionError, match="shape"):
        env.step(bad)


def test_vector_env_checks_the_batch_shape():
    venv = VectorEnv("env1", 4)
    venv.reset(seed=0)
    with pytest.raises(ActionError, match=r"\(4, 2\)"):
        venv.step(np.zeros((3, 2)))


def test_out_of_range_actions_are_clipped_not_refused(env):
    a, b = PointGoalEnv("env1"), PointGoalEnv("env1")
    a.reset(options={"task": 1})
    b.reset(options={"task": 1})
    oa, *_ = a.step(np.array([5.0, -7.0]))
    ob, *_ = b.step(np.array([1.0, -1.0]))
    assert np.array_equal(oa, ob)


def test_unknown_suite_names_the_valid_ones():
    with pytest.raises(
        ConfigError, match=r"unknown suite 'env3'.*\['env1', 'env2', 'goal1', 'goal2'\]"
    ):
        PointGoalEnv("env3")


@pytest.mark.parametrize("task", [2, -1, 301, 10_000])
def test_unknown_task_id_names_nearby_valid_ids(task):
    assert 2 not in task_suite("env1").seeds  # seed 2's goal is outside the arc
    with pytest.raises(UnknownTaskError, match=r"not in suite 'env1'.*nearest valid ids"):
        PointGoalEnv("env1", task=task)


def test_task_id_must_be_an_int():
    env = PointGoalEnv("env1")
    with pytest.raises(UnknownTaskError, match="must be an int"):
        env.reset(options={"task": "seven"})
    with pytest.raises(UnknownTaskError, match="must be an int"):
        env.reset(options={"task": 4.0})


def test_unknown_reset_option_is_refused():
    with pytest.raises(ValueError, match=r"unknown reset option.*\['task'\]"):
        PointGoalEnv("env1").reset(options={"tsk": 4})


@pytest.mark.parametrize(
    "change, message",
    [
        ({"hazard_size_m": -0.2}, "hazard_size_m must be > 0"),
        ({"timestep_s": math.nan}, "timestep_s must be finite"),
        ({"substeps": 0}, "substeps must be an int >= 1"),
        ({"vases_num": 1.5}, "vases_num must be an int"),
        ({"extents_m": (1, 1, -1, -1)}, "extents_m"),
        ({"lidar_max_dist_m": 0.0}, "lidar_max_dist_m must be > 0"),
        ({"hazard_sise_m": 0.2}, r"unknown config field.*valid fields"),
    ],
)
def test_bad_config_values_are_refused_with_the_field_name(change, message):
    with pytest.raises(ConfigError, match=message):
        ENV1.replace(**change)


def test_bad_config_through_the_env_constructor():
    with pytest.raises(ConfigError, match="vase_density must be > 0"):
        PointGoalEnv("env2", config={"vase_density": 0.0})
    assert suite_config("env2", goal_lidar=False).goal_lidar is False


def test_step_before_reset_is_refused():
    with pytest.raises(RuntimeError, match="reset"):
        PointGoalEnv("env1").step(np.zeros(2))
    with pytest.raises(RuntimeError, match="reset"):
        VectorEnv("env1", 2).step(np.zeros((2, 2)))


def test_every_user_file_reader_refuses_an_oversized_file_before_reading_it(tmp_path, monkeypatch):
    """Launch, study, profile, key and checkpoint files and bag metadata: the size is checked
    first (a sparse 2 GB file costs nothing to make and would cost 2 GB to read)."""
    from pathlib import Path

    from cmaml_ros import files
    from cmaml_ros.bags.mcap_io import BagError, open_bag
    from cmaml_ros.meta.profiles import load_profile
    from cmaml_ros.rl import checkpoint
    from cmaml_ros.ros.launch import LaunchError, load_launch
    from cmaml_ros.signing import SignatureError, load_trusted
    from cmaml_ros.studies.study import StudyError, load_study

    def huge(name: str) -> Path:
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        with open(p, "wb") as f:  # (not Path.open: those calls are the ones counted)
            f.truncate(2 << 30)  # sparse: no disk used
        return p

    reads = []
    real_open = Path.open
    monkeypatch.setattr(
        Path, "open", lambda self, *a, **k: reads.append(self) or real_open(self, *a, **k)
    )
    cases = [
        (LaunchError, lambda: load_launch(huge("a.launch.yaml"))),
        (StudyError, lambda: load_study(huge("s.yaml"))),
        (ValueError, lambda: load_profile(huge("p.yaml"))),
        (SignatureError, lambda: load_trusted(huge("k.pub"))),
        (checkpoint.CheckpointError, lambda: checkpoint.load(huge("c/init.json"))),
        (BagError, lambda: open_bag(huge("bag/metadata.yaml").parent)),
    ]
    for err, call in cases:
        with pytest.raises(err, match="more than its bound"):
            call()
    assert not [p for p in reads if p.stat().st_size > 1 << 30], "a huge file was opened"
    with pytest.raises(files.TooLarge, match="not a regular file"):
        files.read_bounded(tmp_path, 10)
