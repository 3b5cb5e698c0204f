"""One layered config (issue 46): every RLConfig the project runs with is assembled by
rl/config.build_config from named layers, and trace_config says which layer set each field, d
above all."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from cmaml_ros.cli import build_parser
from cmaml_ros.cli.common import CliError
from cmaml_ros.cli.learn.train import train_config
from cmaml_ros.meta.finetune import finetune_layers, finetune_rl_config
from cmaml_ros.meta.learner import StartError, finetune_config
from cmaml_ros.meta.profiles import load_profile, rl_layers
from cmaml_ros.rl.config import PAPER_COST_LIMIT, RLConfig, build_config, trace_config

PKG = Path(__file__).resolve().parents[1] / "cmaml_ros"


def test_each_layer_replaces_only_its_keys_and_the_trace_names_it():
    cfg, src = trace_config(("a", {"target_kl": 0.02, "cost_limit": 7.0}), ("b", {"seed": 3}))
    assert (cfg.target_kl, cfg.cost_limit, cfg.seed) == (0.02, 7.0, 3)
    assert (src["target_kl"], src["cost_limit"], src["seed"], src["gamma"]) == (
        "a",
        "a",
        "b",
        "defaults",
    )
    with pytest.raises(ValueError, match=r"^--set: unknown RL settings \['nope'\]"):
        build_config(("--set", {"nope": 1}))
    with pytest.raises(ValueError, match="cost_margin"):
        build_config(("x", {"cost_margin": 1.5}))  # validated


def test_where_d_comes_from_in_every_builder():
    p = build_parser()
    # `train`: the paper's d for the algorithm, unless a flag gives one
    for argv, d in ((["--algo", "cpo"], 10.0), (["--cost-limit", "7"], 7.0), ([], 5.0)):
        cfg = train_config(p.parse_args(["train", "--task", "1", *argv, "--out", "x"]))
        assert cfg.cost_limit == d
    # meta-training and fine-tuning: the profile's d, or the one given
    prof = load_profile("protocol")
    _, src = trace_config(*rl_layers(prof, "trpo-lag"))
    assert src["cost_limit"] == "profile protocol" and src["algo"] == "profile protocol"
    cfg, src = trace_config(*finetune_layers(prof, "trpo-lag", 3.0))
    assert cfg.cost_limit == 3.0 and src["cost_limit"] == "--cost-limit"
    assert src["cost_margin"] == "fine-tuning margin"
    assert cfg.log_std_max == -1.0 and src["log_std_max"] == "profile finetune_rl"
    assert finetune_rl_config(prof, "trpo-lag", 3.0) == cfg
    # the learner node: its d parameter, and its fleet's batch on top of the profile's rule
    cfg, prefit = finetune_config("trpo-lag", 4.0, 3, 1000, 7, "protocol")
    assert (cfg.cost_limit, cfg.num_envs, cfg.steps_per_epoch, cfg.seed) == (4.0, 3, 3000, 7)
    assert cfg.log_std_max == -1.0 and prefit == prof.prefit_critics
    plain, _ = finetune_config("cpo", 9.0, 2, 500, 0, "")
    assert plain.cost_limit == 9.0 and plain.algo == "cpo" and plain.steps_per_epoch == 1000
    assert RLConfig().cost_limit == PAPER_COST_LIMIT


def test_one_finetune_rl_key_overridden_keeps_the_profiles_others():
    """The merge trap: `--set finetune_rl={...}` merges key by key, as `rl` does."""
    prof = load_profile("protocol", finetune_rl={"target_kl": 0.05})
    cfg = finetune_rl_config(prof, "trpo-lag")
    assert cfg.target_kl == 0.05 and cfg.log_std_max == -1.0


def test_d_and_the_batch_have_one_home_not_finetune_rl():
    with pytest.raises(ValueError, match=r"finetune_rl: \['cost_limit'\] are the profile's own"):
        load_profile("protocol", finetune_rl={"cost_limit": 9.0})
    with pytest.raises(ValueError, match=r"rl: \['num_envs'\] are the profile's own"):
        load_profile("protocol", rl={"num_envs": 9})


def test_bad_layers_are_one_line_errors_where_the_user_gave_them():
    p = build_parser()
    with pytest.raises(CliError, match="target_kl"):
        train_config(p.parse_args(["train", "--task", "1", "--target-kl", "-1", "--out", "x"]))
    with pytest.raises(StartError, match="steps_per_epoch"):
        finetune_config("trpo-lag", 5.0, 1, 0, 0, "")


# Where an RLConfig may still be made without build_config: rebuilding one that was built
# (a job's stored config, a checkpoint's, a copy), the profile's own validation, the builder.
REBUILDS = {
    "rl/config.py": "the builder itself",
    "rl/algos.py": "a checkpoint's stored config",
    "meta/worker.py": "a task job's config, built by the trainer",
    "meta/finetune.py": "a fine-tuning job's config, built by finetune_rl_config",
    "meta/probe.py": "a copy of the built inner config",
    "meta/profiles.py": "load_profile validating rl and finetune_rl",
}


def test_every_rl_config_is_built_by_the_layered_builder():
    made = re.compile(r"RLConfig\((?!\))|RLConfig\.from_dict\(|replace\(\s*cfg\b")
    found = {}
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(PKG).as_posix()
        n = len(made.findall(path.read_text()))
        if n:
            found[rel] = n
    assert set(found) <= set(REBUILDS), sorted(set(found) - set(REBUILDS))


def test_cmaml_ros_config_prints_each_field_with_the_layer_that_set_it(capsys):
    import json

    from cmaml_ros.cli import main

    argv = ["config", "--profile", "protocol", "--cost-limit", "3", "--json"]
    assert main([*argv, "--set", "finetune_rl={target_kl: 0.05}"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["cost_limit"] == {"value": 3.0, "set_by": "--cost-limit"}
    assert got["target_kl"] == {"value": 0.05, "set_by": "profile finetune_rl"}
    assert got["log_std_max"] == {"value": -1.0, "set_by": "profile finetune_rl"}  # kept
    assert "gamma" not in got  # a default, listed only with --all
    assert main(["config", "--profile", "protocol", "--use", "meta-train", "--json"]) == 0
    inner = json.loads(capsys.readouterr().out)
    assert inner["cost_margin"]["set_by"] == "profile protocol" and "log_std_max" not in inner
    assert main(["config", "--algo", "nope"]) == 2
    assert "algo must be trpo, trpo-lag, cpo, ppo or ppo-lag, got 'nope'" in capsys.readouterr().err


def test_a_profile_key_out_of_its_range_is_refused_by_its_fields_metadata(tmp_path):
    """Profile keys are checked from their metadata as RLConfig's are: type, range, choices."""
    import dataclasses

    from cmaml_ros.meta.profiles import Profile

    ranged = [f for f in dataclasses.fields(Profile) if f.metadata.get("within")]
    assert len(ranged) >= 20
    for f in ranged:
        rng = f.metadata["within"]
        bad = rng.lo - 1 if rng.lo > float("-inf") else rng.hi + 1
        kind = "int" if "int" in str(f.type) else "float"
        bad = int(bad) if kind == "int" else bad
        with pytest.raises(ValueError, match=rf"{f.name} must be {re.escape(rng.rule(kind))}, got"):
            load_profile("smoke", **{f.name: bad})
    with pytest.raises(ValueError, match=r"meta_batch must be an int, got 2\.5"):
        load_profile("smoke", meta_batch=2.5)
    with pytest.raises(ValueError, match="prefit_critics must be a bool"):
        load_profile("smoke", prefit_critics="yes")
