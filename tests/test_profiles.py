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
