"""The learner's decisions without ROS (meta/learner.py): the node is these plus topics."""

from __future__ import annotations

import pytest

from cmaml_ros.meta import learner as core
from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.algos import Agent, agent_state
from cmaml_ros.rl.config import RLConfig


def _save_agent(path, cfg=None):
    agent = Agent(60, 2, cfg or RLConfig())
    checkpoint.save(path, {"agent": agent_state(agent), "update": 3, "env_steps": 600})
    return agent


def test_a_start_is_refused_in_one_line_before_any_sim_is_needed(tmp_path):
    out = tmp_path / "run"
    assert core.check_start(out, "finetune", False, "random", None) is False
    with pytest.raises(core.StartError, match=r"^init:=/nonexistent does not load: "):
        core.check_start(out, "finetune", False, "/nonexistent", None)
    _save_agent(out / "checkpoint")
    with pytest.raises(
        core.StartError, match="holds the checkpoint of an earlier run; pass resume:=true"
    ):
        core.check_start(out, "finetune", False, "random", None)
    # resuming: the checkpoint is the start, so a bad init does not matter
    assert core.check_start(out, "finetune", True, "/nonexistent", None) is True
    assert core.check_start(out, "meta-train", True, "random", None) is True


def test_the_fine_tuning_config_is_plain_or_the_profiles_rule_on_the_fleets_batch():
    cfg, prefit = core.finetune_config("cpo", 7.0, 4, 500, 3)
    assert (cfg.algo, cfg.cost_limit, cfg.num_envs, cfg.steps_per_epoch, cfg.seed) == (
        "cpo",
        7.0,
        4,
        2000,
        3,
    )
    assert prefit is False
    cfg, prefit = core.finetune_config("trpo-lag", 5.0, 2, 100, 0, "safe-quick")
    assert prefit is True and cfg.cost_margin > 0 and cfg.steps_per_epoch == 200
    with pytest.raises(core.StartError, match=r"^finetune_profile: "):
        core.finetune_config("trpo-lag", 5.0, 1, 100, 0, "no-such-profile")


def test_a_run_starts_from_its_checkpoint_or_from_init_with_a_fresh_reward_critic(tmp_path):
    cfg, _ = core.finetune_config("trpo-lag", 5.0, 1, 100, 0)
    src = _save_agent(tmp_path / "init" / "init")
    start = core.finetune_start(tmp_path / "fresh", str(tmp_path / "init"), cfg, 60)
    assert (start.update, start.env_steps) == (0, 0) and start.note.startswith("initialised from")
    for a, b in zip(start.agent.policy.parameters(), src.policy.parameters(), strict=True):
        assert (a == b).all()  # the policy carries over, the reward critic does not
    w_new, w_src = start.agent.critics.weights[0], src.critics.weights[0]
    assert (w_new[1] == w_src[1]).all() and not (w_new[0] == w_src[0]).all()  # cost kept
    _save_agent(tmp_path / "resumed" / "checkpoint")
    start = core.finetune_start(tmp_path / "resumed", "random", cfg, 60)
    assert (start.update, start.env_steps) == (3, 600) and "resumed from" in start.note


def test_the_tables_estop_count_and_steering_notes():
    row = {"update": 2, "env_steps": 4000, "return": 0.5, "cost": 3.25, "lambda": 1.5, "estops": 0}
    row["terminated_episodes"] = 12
    head, line = core.FINETUNE_TABLE.header(), core.FINETUNE_TABLE.row(row)
    assert head.split() == [
        *("update", "env", "steps", "return", "cost", "lambda", "e-stops", "gated")
    ]
    assert line.split() == ["2", "4000", "0.50", "3.2", "1.500", "0", "12"]
    assert len(line) == len(head)
    steer = core.Steering()
    assert steer.tasks([1, 1], 1) is None and steer.tasks([1, 1], 2) is None
    assert "changed [1, 1] -> [7, 7] during update 3" in steer.tasks([7, 7], 3)
    assert steer.realtime(False) is None and steer.realtime(False) is None
    assert "switched to realtime" in steer.realtime(True)
    assert "lockstep again" in steer.realtime(False)


def test_a_meta_training_profile_takes_the_fleets_shape_or_says_what_is_wrong():
    prof = core.meta_train_profile("smoke", "env2", False, 3, 150, meta_iterations=4)
    assert (prof.num_envs, prof.steps_per_env, prof.meta_iterations, prof.workers) == (3, 150, 4, 1)
    with pytest.raises(core.StartError, match=r"^profile 'nope'"):
        core.meta_train_profile("nope", "env2", False, 1, 100)


def test_an_rl_cost_budget_is_refused_through_ros_where_the_sims_gate(tmp_path):
    """The early-terminated MDP is the sims' command gate through ROS: a profile that asks the
    learner for it (fine-tuning or meta-training) is an error that says where it goes."""
    ft = tmp_path / "ft.yaml"
    ft.write_text("name: ft\nbase: safe-quick\nfinetune_rl: {cost_budget: 5.0}\n")
    with pytest.raises(core.StartError, match=r"start each sim with -p cost_budget:=D"):
        core.finetune_config("trpo-lag", 5.0, 2, 100, 0, str(ft))
    meta = tmp_path / "meta.yaml"
    meta.write_text("name: meta\nbase: smoke\nrl: {cost_budget: 5.0}\n")
    with pytest.raises(core.StartError, match=r"start each sim with -p cost_budget:=D"):
        core.meta_train_profile(str(meta), "env2", False, 2, 100)
