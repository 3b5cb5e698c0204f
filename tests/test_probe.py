"""The adaptability probe (meta/probe.py) and method-level figures over meta-training seeds
(studies/family.py): the probe measures the very inner loop and fine-tuning rule it names, its
statistics are what the rows say, and a study reports both."""

import json

import numpy as np
import pytest
from clirun import cli

from cmaml_ros.meta.probe import PROBE_SEED0, gain_stats, per_task_gains, probe, read_probe
from cmaml_ros.meta.profiles import load_profile
from cmaml_ros.studies import family as ffamily

TINY = {"num_envs": 1, "steps_per_env": 1000, "workers": 1}


def _rows(path):
    return read_probe(path)


def test_the_probe_is_the_meta_training_inner_loop_and_the_fine_tuning_rule(tmp_path):
    """Row k of the `inner` rule is the rollout the meta-training inner loop (worker.run_task
    with k steps) collects after k updates, and the `finetune` rule's rows are the protocol's
    own run on that (task, seed): bit for bit."""
    from cmaml_ros.meta.finetune import FinetuneJob, finetune_rl_config, run_finetune
    from cmaml_ros.meta.profiles import rl_config_for
    from cmaml_ros.meta.worker import TaskJob, run_task
    from cmaml_ros.rl.algos import Agent, agent_state
    from cmaml_ros.rl.config import RLConfig

    prof = load_profile("smoke", **TINY, prefit_critics=True, finetune_cost_margin=0.4)
    path = probe("random", prof, tmp_path / "p", tasks=[26], steps=2, seeds=1, progress=False)
    rows = _rows(path)
    inner = {r["step"]: r for r in rows if r["rule"] == "inner"}
    assert sorted(inner) == [0, 1, 2]
    cfg = rl_config_for(prof, "trpo-lag")
    state = agent_state(Agent(_obs_dim(prof), 2, RLConfig.from_dict(cfg.to_dict())))
    for k in (1, 2):
        res = run_task(
            TaskJob(
                meta_state=state,
                task=26,
                seed=PROBE_SEED0,
                inner_algo="trpo-lag",
                rl_cfg=cfg.to_dict(),
                suite=prof.suite,
                goal_lidar=prof.goal_lidar,
                num_envs=1,
                steps_per_env=1000,
                inner_steps=k,
                meta_lambda=cfg.lambda_init,
                use_cost=True,
                prefit_critics=True,
            )
        )
        assert inner[k]["return"] == pytest.approx(res.adapted_return, abs=1e-9)
        assert inner[k]["cost"] == res.adapted_cost
        assert inner[k]["return_per_step"] == pytest.approx(res.adapted_return_per_step)
        assert inner[0]["return"] == pytest.approx(res.meta_return, abs=1e-9)
    ft_cfg = finetune_rl_config(prof, "trpo-lag")
    ref = run_finetune(
        FinetuneJob(
            "random",
            None,
            "trpo-lag",
            ft_cfg.to_dict(),
            prof.suite,
            prof.goal_lidar,
            26,
            PROBE_SEED0,
            2,
            1,
            1000,
            None,
            None,
            True,
            False,
        )
    )
    mine = sorted((r for r in rows if r["rule"] == "finetune"), key=lambda r: r["step"])
    assert [r["return"] for r in mine] == pytest.approx([r["return"] for r in ref], abs=1e-9)
    assert [r["cost"] for r in mine] == [r["cost"] for r in ref]
    assert all(np.isfinite(r["return"]) for r in rows)  # full episodes: every return is one
    info = json.loads((tmp_path / "p" / "probe.json").read_text())
    assert info["tasks"] == [26] and info["seeds"] == [PROBE_SEED0] and info["steps"] == 2
    g = info["gains"]["random"]["inner"]["1"]
    assert g["gain"] == pytest.approx(inner[1]["return"] - inner[0]["return"])
    # a finished probe is kept (not run again) unless forced
    before = path.read_bytes()
    probe("random", prof, tmp_path / "p", tasks=[35], steps=1, seeds=1, progress=False)
    assert path.read_bytes() == before


def _obs_dim(prof):
    from cmaml_ros.env import suite_config

    return suite_config(prof.suite).obs_dim


def test_gains_average_a_tasks_seeds_first_and_intervals_resample_tasks():
    rows = []
    # task 1: seeds gain +1 and +3 (mean +2); task 2: +0 (two seeds); cost +1 everywhere
    for task, gains in ((1, (1.0, 3.0)), (2, (0.0, 0.0))):
        for seed, g in enumerate(gains):
            for step, ret in ((0, 0.5), (1, 0.5 + g)):
                rows.append(
                    {
                        "init": "a",
                        "rule": "inner",
                        "task": task,
                        "seed": seed,
                        "step": step,
                        "return": ret,
                        "cost": float(step),
                        "cost_per_step": 0.0,
                        "return_per_step": 0.0,
                        "lambda": 0.0,
                    }
                )
    per_task = per_task_gains(rows, "inner")
    assert per_task[1] == {1: pytest.approx((2.0, 1.0)), 2: pytest.approx((0.0, 1.0))}
    st = gain_stats(rows)["a"]["inner"]["1"]
    assert st["gain"] == pytest.approx(1.0) and st["tasks"] == 2
    assert st["gain_lo"] == pytest.approx(0.0) and st["gain_hi"] == pytest.approx(2.0)
    assert st["cost_change"] == pytest.approx(1.0)


def test_a_probe_csv_is_checked_when_read(tmp_path):
    p = tmp_path / "probe.csv"
    p.write_text("init,rule,task\nx,inner,1\n")
    with pytest.raises(ValueError, match=r"is not a probe\.csv"):
        read_probe(p)
    head = "init,rule,task,seed,step,return,cost,cost_per_step,return_per_step,lambda\n"
    p.write_text(head + "a,inner,1,0,0,0.1,0,0,0,0\n")  # a run of step 0 alone
    with pytest.raises(ValueError, match=r"not 0\.\.N"):
        read_probe(p)
    p.write_text(head + "a,sideways,1,0,0,0.1,0,0,0,0\na,sideways,1,0,1,0.1,0,0,0,0\n")
    with pytest.raises(ValueError, match="bad rule or value"):
        read_probe(p)
    p.write_text(head + "a,inner,1,0,zero,0.1,0,0,0,0\n")
    with pytest.raises(ValueError, match="line 2 is not a probe row"):
        read_probe(p)


def test_a_familys_interval_resamples_its_meta_training_seeds_too():
    """Members that disagree widen the family's interval beyond what its tasks alone give; a
    family of identical members has the tasks' interval; differences pair the tasks."""
    tasks = range(10)
    rng = np.random.default_rng(1)
    noise = rng.normal(0, 0.1, 10)
    same = {f"s{i}": {t: {"gain_k": float(noise[t])} for t in tasks} for i in range(3)}
    spread = {f"s{i}": {t: {"gain_k": float(noise[t] + (i - 1))} for t in tasks} for i in range(3)}
    a = ffamily.family_interval(same, "gain_k")
    b = ffamily.family_interval(spread, "gain_k")
    assert a["members"] == 3 and a["tasks"] == 10
    assert a["value"] == pytest.approx(b["value"])
    assert (b["hi"] - b["lo"]) > 5 * (a["hi"] - a["lo"])
    one = ffamily.family_interval({"s0": same["s0"]}, "gain_k")
    assert one["lo"] == pytest.approx(a["lo"], rel=0.05) and one["hi"] == pytest.approx(
        a["hi"], rel=0.05
    )
    shifted = {
        m: {t: {"gain_k": v["gain_k"] + 1.0} for t, v in by.items()} for m, by in same.items()
    }
    diff = ffamily.family_difference(shifted, same, "gain_k")
    assert diff["value"] == pytest.approx(1.0) and diff["lo"] == pytest.approx(1.0)
    assert diff["hi"] == pytest.approx(1.0)  # paired by task: the task noise cancels


def test_a_lever_row_is_one_init_beside_its_baseline_paired_by_task():
    """docs/findings.md's lever table: a lever's own figures over tasks, and its difference
    from its baseline on the tasks both ran, paired by task (task noise cancels); a baseline
    that is not there gives '-', not a number."""
    rng = np.random.default_rng(2)
    noise = rng.normal(0, 0.5, 12)
    base = {t: {"return_k": float(noise[t]), "incurred": 100.0} for t in range(12)}
    lever = {t: {"return_k": float(noise[t]) + 0.25, "incurred": 80.0} for t in range(10)}
    lines = ffamily.lever_table(
        {"kl05": lever, "ref/noeta-s0": base}, [("kl05", "ref/noeta-s0"), ("kl05", "ref/none")]
    )
    head = lines[0].split(" | ")
    row = dict(zip(head, lines[2].split(" | "), strict=True))
    assert row["baseline"] == "noeta-s0" and row["tasks"] == "10"
    assert row["minus baseline: return after K"] == "+0.25 [+0.25, +0.25]"
    assert row["minus baseline: cost incurred |"] == "-20 [-20, -20] |"
    assert lines[3].endswith("| - | - |")  # no such baseline
    assert ffamily.lever_table({"x": lever}, [("y", "ref/noeta-s0")]) == []


def test_per_task_values_count_the_cost_incurred_over_every_step():
    rows = []
    for step, (ret, cost, rate) in enumerate(((0.0, 4.0, 0.004), (1.0, 12.0, 0.03))):
        rows.append(
            {
                "init": "a",
                "task": 3,
                "seed": 0,
                "step": step,
                "return": ret,
                "cost": cost,
                "cost_per_step": rate,
            }
        )
    v = ffamily.per_task_values(rows, 5.0, 1000)["a"][3]
    assert v["gain_k"] == 1.0 and v["within_d"] == 0.5 and v["all_within_2d"] == 0.0
    assert v["worst_d"] == pytest.approx(2.4) and v["incurred"] == pytest.approx(34.0)


STUDY = """
name: fam
profile: smoke
set: {num_envs: 1, steps_per_env: 300, probe_steps: 1, probe_seeds: 1}
tasks: [26, 35]
steps: 1
seeds: 1
cost_limit: 5.0
workers: 1
inits:
  r0: {family: random, set: {seed: 0}}
  r1: {family: random, set: {seed: 1}, name: r1}
  p0: {meta_train: pretrain-trpo-lag, family: pre, set: {pretrain_epochs: 1}}
  p1: {meta_train: pretrain-trpo-lag, family: pre, set: {pretrain_epochs: 1, seed: 1}}
"""


def test_a_study_probes_every_init_and_reports_its_families(tmp_path):
    from cmaml_ros.studies.run import export_study, run_study
    from cmaml_ros.studies.study import load_study

    path = tmp_path / "study.yaml"
    path.write_text(STUDY)
    out = tmp_path / "runs"
    study = load_study(path)
    run_study(study, out, progress=False)
    for key in ("r0", "r1", "p0", "p1"):
        rows = read_probe(out / key / "probe" / "probe.csv")
        assert {r["rule"] for r in rows} == {"inner", "finetune"}
        assert {r["task"] for r in rows} == {26, 35}
    from cmaml_ros.studies.report import study_report

    report = study_report(study, out, figures=False)
    assert "## Adaptability probe" in report and "| p1 | inner | 2 |" in report
    assert "## Families: meta-training seeds x tasks" in report
    assert "| random (2) |" in report and "| pre (2) |" in report
    assert "| random - pre |" in report
    dest = export_study(study, out, tmp_path / "results" / "fam")
    info = json.loads((dest / "p0" / "probe" / "probe.json").read_text())
    assert info["init"] == "p0/meta"  # named within the run, no path of this machine
    assert (dest / "p0" / "probe" / "probe.csv.gz").exists()
    assert "## Families" in (dest / "REPORT.md").read_text()
    # every meta-training's weights travel with the export, with their sha256
    import hashlib

    weights = json.loads((dest / "WEIGHTS.json").read_text())
    assert sorted(weights) == ["p0", "p1"]
    blob = (dest / "p1" / "meta" / "init.safetensors").read_bytes()
    assert blob == (out / "p1" / "meta" / "init.safetensors").read_bytes()
    assert weights["p1"]["init.safetensors"] == hashlib.sha256(blob).hexdigest()


@pytest.mark.parametrize(
    ("sets", "message"),
    [
        ({"probe_steps": -1}, "probe_steps must be an int >= 0"),
        ({"probe_seeds": 0}, "probe_seeds must be an int >= 1"),
        ({"probe_tasks": "nowhere"}, "probe_tasks must be one of"),
    ],
)
def test_bad_probe_settings_are_refused(sets, message):
    with pytest.raises(ValueError, match=message):
        load_profile("smoke", **sets)


def test_the_probe_command_refuses_bad_input_cleanly(tmp_path):
    r = cli("probe", "--init", "random", "--steps", "0", "--out", str(tmp_path / "p"))
    assert r.returncode == 2 and "steps >= 1" in r.stderr, r.stderr
    r = cli("probe", "--init", "random", "--rules", "inner,sideways", "--out", str(tmp_path / "p"))
    assert r.returncode == 2 and "probe rules must be among" in r.stderr, r.stderr
