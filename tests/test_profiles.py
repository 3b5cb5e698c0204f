"""A profile nests the inner loop's RLConfig (`rl:`): every RLConfig field is settable there
without an edit to Profile, and older meta-training records still match."""

from __future__ import annotations

import dataclasses
import json

import pytest

from cmaml_ros.meta.cmaml import rl_config_for
from cmaml_ros.meta.profiles import PROFILE_OWNED_RL, load_profile
from cmaml_ros.meta.study import InitSpec, StudyError, check_meta_matches
from cmaml_ros.rl.config import RLConfig


def test_every_rlconfig_field_is_settable_in_a_profiles_nested_rl():
    prof = load_profile("smoke", rl={"critic_iters": 3, "hidden": [32, 32]})
    cfg = rl_config_for(prof, "trpo-lag")
    assert cfg.critic_iters == 3 and tuple(cfg.hidden) == (32, 32)
    assert cfg.num_envs == prof.num_envs and cfg.steps_per_epoch == prof.steps_per_rollout
    for f in dataclasses.fields(RLConfig):  # one edit (the field itself) is enough
        if f.name not in PROFILE_OWNED_RL:
            value = getattr(RLConfig(), f.name)
            assert (
                getattr(rl_config_for(load_profile("smoke", rl={f.name: value}), "cpo"), f.name)
                == value
            )
    with pytest.raises(ValueError, match=r"rl: \['seed'\] are the profile's own"):
        load_profile("smoke", rl={"seed": 3})
    with pytest.raises(ValueError, match="rl: "):
        load_profile("smoke", rl={"no_such_field": 1})


def test_a_meta_training_recorded_before_a_new_setting_still_matches(tmp_path):
    prof = load_profile("smoke")
    old = prof.to_dict()
    del old["rl"]  # recorded by a version without the field: it had the default
    (tmp_path / "config.json").write_text(
        json.dumps({"algo": "cmaml-trpo-lag", "cost_limit": 5.0, "profile": old})
    )
    spec = InitSpec(key="cmaml", meta_train="cmaml-trpo-lag")
    check_meta_matches(tmp_path, spec, prof, 5.0)
    with pytest.raises(StudyError, match="differs from the study's in rl"):
        check_meta_matches(tmp_path, spec, load_profile("smoke", rl={"critic_iters": 3}), 5.0)


def test_the_named_inner_loop_keys_of_older_profiles_are_read_as_rl_entries():
    """inner_multiplier, pid_gains, pid_ema, cost_window, cpo_constraint_units, log_std_init
    are no fields of Profile: a file, an override or a record that names them sets the rl
    entries they set before (pid_ema the meta PID's EMAs too); an override beats the file's
    rl entry, and an rl override merges into the file's rl."""
    prof = load_profile(
        "smoke", inner_multiplier="pid", pid_gains=[1, 2, 3], pid_ema=0.5, log_std_init=-1.0
    )
    assert prof.rl == {
        "lambda_optimizer": "pid",
        "pid_kp": 1.0,
        "pid_ki": 2.0,
        "pid_kd": 3.0,
        "pid_ema_p": 0.5,
        "pid_ema_d": 0.5,
        "log_std_init": -1.0,
    }
    assert prof.meta_pid_ema == 0.5 and not hasattr(prof, "pid_gains")
    assert load_profile("safe-quick", pid_gains=[1, 1, 1]).rl["pid_kp"] == 1.0
    merged = load_profile("safe-quick", rl={"pid_kp": 2.0}).rl
    assert merged["pid_kp"] == 2.0 and merged["lambda_optimizer"] == "pid"
    with pytest.raises(ValueError, match=r"pid_gains must be \[kp, ki, kd\]"):
        load_profile("smoke", pid_gains=[1, 2])


def test_the_frozen_protocols_meta_trainings_match_their_study_inits():
    """Recorded (at the freeze) with the named keys, each committed meta-training of the
    frozen protocol is its study init's, so a study that reuses it is refused nothing."""
    from pathlib import Path

    from cmaml_ros.meta.study import _cost_limit, _profile, load_study

    root = Path(__file__).parents[1] / "results" / "protocol-test"
    study = load_study(root / "study.yaml")
    checked = 0
    for spec in study.inits:
        meta = root / spec.key / "meta"
        if spec.meta_train and (meta / "config.json").exists():
            recorded = json.loads((meta / "config.json").read_text())["profile"]
            assert "inner_multiplier" in recorded  # the old names
            check_meta_matches(meta, spec, _profile(study, spec), _cost_limit(study, spec))
            checked += 1
    assert checked >= 3
