"""A profile nests the inner loop's RLConfig (`rl:`): every RLConfig field is settable there
without an edit to Profile, and older meta-training records still match."""

from __future__ import annotations

import dataclasses
import json

import pytest

from cmaml_ros.meta.profiles import PROFILE_OWNED_RL, load_profile, rl_config_for
from cmaml_ros.rl.config import RLConfig
from cmaml_ros.studies.study import InitSpec, StudyError, check_meta_matches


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

    from cmaml_ros.studies.study import init_cost_limit, init_profile, load_study

    root = Path(__file__).parents[1] / "results" / "protocol-test"
    study = load_study(root / "study.yaml")
    checked = 0
    for spec in study.inits:
        meta = root / spec.key / "meta"
        if spec.meta_train and (meta / "config.json").exists():
            recorded = json.loads((meta / "config.json").read_text())["profile"]
            assert "inner_multiplier" in recorded  # the old names
            check_meta_matches(meta, spec, init_profile(study, spec), init_cost_limit(study, spec))
            checked += 1
    assert checked >= 3


def test_one_edit_a_new_rl_field_reaches_the_cli_the_profile_a_study_and_the_learner(tmp_path):
    """The field added to RLConfig in a copy of the package, and nothing else: `cmaml-ros
    train` has its flag (type, default, help), a profile's rl: and a study's set: take it into
    the inner loop's config, the learner node's fine-tuning config from a profile has it, its
    range is enforced, and the generated reference lists it with its range and source. A key
    added to Profile the same way is validated by its range and listed too."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    src = Path(__file__).parents[1] / "cmaml_ros"
    pkg = tmp_path / "cmaml_ros"
    shutil.copytree(src, pkg, ignore=shutil.ignore_patterns("__pycache__", "models"))
    config = pkg / "rl" / "config.py"
    text = config.read_text()
    anchor = '    seed: int = setting(0, "the run\'s seed")\n'
    assert anchor in text
    config.write_text(
        text.replace(
            anchor,
            anchor
            + '    zoom_level: float = setting(2.0, "a new setting", within="[1, 8]", '
            + 'source="a zoom lens")\n',
        )
    )
    profiles = pkg / "meta" / "profiles.py"
    text = profiles.read_text()
    anchor = "    probe_seeds: int = key("
    assert anchor in text
    profiles.write_text(
        text.replace(
            anchor, '    zoom_steps: int = key("a new profile key", 3, within="[1, 9]")\n' + anchor
        )
    )
    (tmp_path / "zoom.yaml").write_text("base: smoke\nname: zoom\nrl: {zoom_level: 4.0}\n")
    study = tmp_path / "study.yaml"
    study.write_text("name: z\nprofile: smoke\nset: {rl: {zoom_level: 5.0}}\ninits: {random: {}}\n")
    code = f"""
from cmaml_ros.cli import build_parser
from cmaml_ros.cli.learn.train import train_config
from cmaml_ros.meta.profiles import rl_config_for
from cmaml_ros.meta.learner import finetune_config
from cmaml_ros.meta.profiles import load_profile
from cmaml_ros.studies.study import init_profile, load_study

parser = build_parser()
help_text = parser._subparsers._group_actions[0].choices["train"].format_help()
assert "--zoom-level ZOOM_LEVEL" in help_text and "a new setting (default 2.0)" in help_text
args = parser.parse_args(["train", "--task", "1", "--out", "x", "--zoom-level", "3"])
assert train_config(args).zoom_level == 3.0
assert train_config(parser.parse_args(["train", "--task", "1", "--out", "x"])).zoom_level == 2.0
assert rl_config_for(load_profile("{tmp_path / "zoom.yaml"}"), "trpo-lag").zoom_level == 4.0
s = load_study("{study}")
assert rl_config_for(init_profile(s, s.inits[0]), "cpo").zoom_level == 5.0
cfg, _ = finetune_config("trpo-lag", 5.0, 2, 100, 0, finetune_profile="{tmp_path / "zoom.yaml"}")
assert cfg.zoom_level == 4.0
try:
    load_profile("smoke", rl={{"zoom_level": 9.0}})
    raise SystemExit("zoom_level 9 was taken")
except ValueError as e:
    assert "zoom_level must be in [1, 8], got 9.0" in str(e), e
assert load_profile("smoke").zoom_steps == 3 and load_profile("smoke", zoom_steps=9).zoom_steps == 9
try:
    load_profile("smoke", zoom_steps=10)
    raise SystemExit("zoom_steps 10 was taken")
except ValueError as e:
    assert "zoom_steps must be an int in [1, 9], got 10" in str(e), e
from cmaml_ros import reference
page = reference.render(parser)
assert "| `zoom_level` | float | `2.0` | [1, 8] | a zoom lens | a new setting |" in page, page
assert "| `zoom_steps` | int | `3` | [1, 9] |  | a new profile key |" in page
print("OK")
"""
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
        env={**__import__("os").environ, "PYTHONPATH": str(tmp_path)},
    )
    assert r.returncode == 0 and "OK" in r.stdout, r.stdout + r.stderr


def test_finetune_rl_overrides_merge_like_rl_at_every_layer(tmp_path):
    """The merge trap: `--set finetune_rl={...}` replaced the profile's finetune_rl (dropping
    protocol's log-std bound) where `--set rl={...}` merged. Both merge, key by key, on the
    CLI, in a study's top-level set and in an init's set. (No committed study's fine-tuning
    config changes: none overrides finetune_rl on a profile that sets it without restating it,
    and every init that sets it restates its study's keys.)"""
    from cmaml_ros.studies.study import init_profile, load_study

    prof = load_profile("protocol", finetune_rl={"target_kl": 0.05})
    assert prof.finetune_rl == {"log_std_max": -1.0, "target_kl": 0.05}
    assert load_profile("protocol", rl={"target_kl": 0.05}).finetune_rl == {"log_std_max": -1.0}
    study = tmp_path / "study.yaml"
    study.write_text(
        "name: trap\nquestion: q\nprofile: protocol\n"
        "set: {finetune_rl: {lambda_max: 5.0}}\ntasks: validation\nsteps: 2\nseeds: 1\n"
        "inits:\n  a:\n    meta_train: pretrain-trpo-lag\n    set: {finetune_rl: {target_kl: 0.05}}\n"
    )
    s = load_study(study)
    got = init_profile(s, s.inits[0]).finetune_rl
    assert got == {"log_std_max": -1.0, "lambda_max": 5.0, "target_kl": 0.05}
