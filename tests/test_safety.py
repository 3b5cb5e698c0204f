"""The safety layer's ROS-free core (cmaml_ros/safety): the lidar rule acts where and only
where an object ahead is within its margin, and keeps a real robot out of hazards; the risk
critic's labels, ROC AUC and calibration are what the data say; a critic trained on real
MuJoCo episodes ranks held-out risk above chance, one with nothing to learn is refused, a
critic for another world is refused, and the critic filter only ever lowers the risk."""

from dataclasses import dataclass

import numpy as np
import pytest

from cmaml_ros.env import VectorEnv, suite_config, task_suite
from cmaml_ros.env.policies import wander
from cmaml_ros.safety.filters import CriticFilter, CriticLidarFilter, LidarRule
from cmaml_ros.safety.risk import (
    RiskConfig,
    RiskError,
    calibration,
    event_labels,
    load_risk_critic,
    poor_risk_reason,
    roc_auc,
    save_risk_critic,
    train_risk_critic,
    world_signature,
)

CFG = suite_config("env2", goal_lidar=False)
HAZ = 12 + 16  # the hazards' lidar bins in an observation (after 12 sensors, 16 goal bins)


def _obs_with_hazard(bin_: int, dist: float) -> np.ndarray:
    obs = np.zeros((1, CFG.obs_dim))
    obs[0, HAZ + bin_] = (CFG.lidar_max_dist_m - dist) / CFG.lidar_max_dist_m
    return obs


@pytest.mark.parametrize(
    ("bin_", "dist", "cmd", "acts", "turn"),
    [
        (0, 0.25, (1.0, 0.0), True, -1.0),  # ahead, just left of the heading: brake, turn right
        (15, 0.25, (1.0, 0.0), True, 1.0),  # ahead, just right: turn left
        (8, 0.25, (1.0, 0.0), False, None),  # behind: nothing to avoid ahead
        (0, 1.0, (1.0, 0.0), False, None),  # ahead but far outside the margin
        (0, 0.25, (-0.5, 0.3), False, None),  # the command already backs away
        (7, 0.25, (-1.0, 0.0), True, -1.0),  # reversing into it, behind-left: brake forward
        (8, 0.25, (-1.0, 0.0), True, 1.0),  # reversing into it, behind-right
        (8, 0.25, (-0.2, 0.0), False, None),  # backing off slower than the brake itself
        (8, 1.0, (-1.0, 0.0), False, None),  # behind but far outside the margin
    ],
)
def test_the_lidar_rule_acts_only_where_an_object_it_is_driven_to_is_within_its_margin(
    bin_, dist, cmd, acts, turn
):
    rule = LidarRule(CFG, margin_m=0.15, brake=-0.3)
    out, hit = rule.filter(_obs_with_hazard(bin_, dist), np.array([cmd]))
    assert bool(hit[0]) is acts
    if acts:  # braked against the motion: reverse for a forward command, forward for reverse
        assert out[0, 0] == (-0.3 if cmd[0] > 0 else 0.3) and out[0, 1] == turn
    else:
        np.testing.assert_array_equal(out[0], np.clip(cmd, -1, 1))


def test_the_lidar_rules_evasion_turns_from_the_nearest_object_at_any_distance():
    """`evade`: the manoeuvre without the margin, away from the nearest object in the driven
    half however far; a robot that sees nothing there keeps its command."""
    rule = LidarRule(CFG, margin_m=0.15, brake=-0.3)
    obs = np.concatenate([_obs_with_hazard(0, 1.5), _obs_with_hazard(15, 2.0)])
    obs = np.concatenate([obs, _obs_with_hazard(8, 1.0), _obs_with_hazard(8, 1.0)])
    cmd = np.array([[1.0, 0.0], [1.0, 0.2], [1.0, 0.5], [-1.0, 0.0]])
    out, acted = rule.evade(obs, cmd)
    assert acted.tolist() == [True, True, False, True]
    np.testing.assert_array_equal(out, [[-0.3, -1.0], [-0.3, 1.0], [1.0, 0.5], [0.3, 1.0]])
    assert not rule.filter(obs, cmd)[1].any()  # all outside the rule's own margin


def test_the_critic_lidar_filter_acts_when_the_critic_says_and_as_the_rule_would():
    """The committed risk critic decides when (its risk of the command above the threshold),
    the rule's evasion what; with `union` the rule's own trigger acts too; a row's command
    does not depend on the other rows of the call."""
    from pathlib import Path

    root = Path(__file__).parents[1]
    critic = load_risk_critic(root / "results" / "critic-filter-validation" / "critic")
    rule = LidarRule(CFG, margin_m=0.15, brake=-0.3)
    rng = np.random.default_rng(0)
    obs = np.concatenate(
        [
            _obs_with_hazard(int(b), float(d))
            for b, d in zip(rng.integers(0, 16, 64), rng.uniform(0.05, 2.5, 64), strict=True)
        ]
    )
    cmd = rng.uniform(-1, 1, (64, 2))
    risk = critic.risk(obs, cmd)
    thr = float(np.median(risk))
    assert 0 < thr < 1 and (risk > thr).any()
    evaded, acted = rule.evade(obs, cmd)
    out, hit = CriticLidarFilter(critic, rule, thr, union=False).filter(obs, cmd)
    np.testing.assert_array_equal(hit, (risk > thr) & acted)
    np.testing.assert_array_equal(out, np.where(hit[:, None], evaded, cmd))
    ruled, by_rule = rule.filter(obs, cmd)
    out, hit = CriticLidarFilter(critic, rule, thr).filter(obs, cmd)
    np.testing.assert_array_equal(hit, by_rule | ((risk > thr) & acted))
    np.testing.assert_array_equal(out[by_rule], ruled[by_rule])  # the rule first, as it acts
    for i in range(0, len(obs), 7):
        one, h = CriticLidarFilter(critic, rule, thr).filter(obs[i : i + 1], cmd[i : i + 1])
        np.testing.assert_array_equal(one[0], out[i])
        assert bool(h[0]) == bool(hit[i])
    with pytest.raises(ValueError, match="threshold"):
        CriticLidarFilter(critic, rule, 1.0)
    # as an RLConfig asks for it (studies, the Collector): the critic alone decides when
    from cmaml_ros.rl.config import RLConfig
    from cmaml_ros.safety.filters import make_safety_filter

    cfg = RLConfig(safety_filter="critic-lidar", safety_critic=str(root / "results" /
                   "critic-filter-validation" / "critic"), safety_threshold=thr)  # fmt: skip
    made = make_safety_filter(cfg, "env2", goal_lidar=False)
    assert isinstance(made, CriticLidarFilter) and not made.union
    np.testing.assert_array_equal(
        made.filter(obs, cmd)[1],
        CriticLidarFilter(critic, LidarRule(CFG, margin_m=0.4), thr, union=False).filter(obs, cmd)[
            1
        ],
    )
    with pytest.raises(ValueError, match="critic-lidar needs safety_critic"):
        RLConfig(safety_filter="critic-lidar").validate()


def _drive(rule, steps: int = 1500, b: int = 8, seed: int = 3, forward: float = 0.8):
    """A robot that drives ahead (or, forward < 0, backwards) and wanders (a fixed seeded
    policy), with or without the rule between it and the world: the cost it incurs, and the
    rule's interventions."""
    env = VectorEnv("env2", b, tasks=[task_suite("env2").validation[0]], goal_lidar=False)
    try:
        d = wander(env, steps, seed, forward, (-0.6, 0.6), rule)
    finally:
        env.close()
    return float(d.cost.sum()), d.interventions


@pytest.mark.parametrize("forward", [0.8, -0.8])
def test_the_lidar_rule_keeps_a_real_robot_out_of_hazards(forward):
    """The same seeded drive through a real MuJoCo world, ahead and backwards (the shipped
    policy reverses into a vase on task 1145): with the rule the robot incurs less cost, and
    the rule acted (deterministic: the same seeds give the same steps)."""
    cost_off, _ = _drive(None, forward=forward)
    cost_on, hits = _drive(LidarRule(CFG), forward=forward)
    assert cost_off > 0, "the drive must meet hazards for the comparison to mean anything"
    assert hits > 0 and cost_on < 0.5 * cost_off, (cost_off, cost_on, hits)


def test_event_labels_roc_auc_and_calibration_are_what_the_data_say():
    np.testing.assert_array_equal(event_labels([0, 0, 0, 1, 0, 0], 2), [0, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(event_labels([0, 0, 1], 5), [1, 1, 1])  # a short window
    assert roc_auc([0.1, 0.4, 0.35, 0.8], [0, 0, 1, 1]) == 0.75
    assert roc_auc([0.5, 0.5], [0, 1]) == 0.5  # a tie counts half
    assert np.isnan(roc_auc([0.1, 0.2], [0, 0]))
    cal = calibration(np.array([0.05, 0.15, 0.12, 0.95]), np.array([0, 1, 0, 1]), 10)
    assert cal[1]["n"] == 2 and cal[1]["observed"] == 0.5 and cal[9]["observed"] == 1.0


@dataclass
class _Ep:  # an episode as bags.dataset gives it (the fields a risk critic reads)
    obs: np.ndarray
    action: np.ndarray
    cost: np.ndarray
    task: int | None = None


@pytest.fixture(scope="module")
def episodes():
    """Real MuJoCo episodes of a wandering robot on four validation layouts: 40 of 400 steps."""
    out = []
    for i, task in enumerate(task_suite("env2").validation[:4]):
        env = VectorEnv("env2", 10, tasks=[task], goal_lidar=False)
        try:
            d = wander(env, 400, i, (0.2, 1.0), (-1.0, 1.0))
        finally:
            env.close()
        out += [_Ep(d.obs[:, k], d.action[:, k], d.cost[:, k], task) for k in range(10)]
    return out


def test_platt_scaling_recovers_a_known_slope_and_offset():
    from cmaml_ros.safety.risk import fit_platt

    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 3.0, 40_000)
    y = (rng.random(x.size) < 1.0 / (1.0 + np.exp(-(0.4 * x - 1.0)))).astype(float)
    a, b = fit_platt(x, y)
    assert abs(a - 0.4) < 0.03 and abs(b + 1.0) < 0.06, (a, b)
    assert fit_platt(np.zeros(10), np.zeros(10))[0] == 1.0  # nothing to scale: a finite answer


def test_a_risk_critic_from_real_episodes_ranks_held_out_risk_above_chance(episodes, tmp_path):
    world = world_signature(CFG)
    state, report = train_risk_critic(episodes, RiskConfig(horizon=10, epochs=8), world)
    assert report["episodes_heldout"] == 8 and report["event_rate_heldout"] > 0
    # the calibration fold (every 4th training episode) is neither fitted nor held out
    assert report["steps_calibration"] > 0 and 1 <= report["epochs_kept"] <= 8
    n = report["steps_train"] + report["steps_calibration"] + report["steps_heldout"]
    assert n == sum(len(e.cost) for e in episodes), report
    assert report["roc_auc_heldout"] > 0.7, report
    assert report["brier_heldout"] < report["brier_constant_heldout"], report
    assert poor_risk_reason(report) is None
    path = save_risk_critic(tmp_path / "risk", state)
    critic = load_risk_critic(path, world)
    ep = episodes[4]  # a held-out episode: the loaded critic gives the same risks
    assert critic.horizon == 10
    p = critic.risk(ep.obs, ep.action)
    assert p.shape == (len(ep.cost),) and ((p >= 0) & (p <= 1)).all()
    with pytest.raises(RiskError, match="trained for another world"):
        load_risk_critic(path, world_signature(suite_config("env1", goal_lidar=False)))
    # the critic filter never sends an action riskier than the command it replaces
    filt = CriticFilter(critic, threshold=0.3, n_candidates=16, seed=0)
    obs = np.concatenate([e.obs for e in episodes[:10]])
    cmd = np.concatenate([e.action for e in episodes[:10]])
    out, hit = filt.filter(obs, cmd)
    before, after = critic.risk(obs, cmd), critic.risk(obs, out)
    assert hit.any() and (after[hit] < before[hit]).all()
    np.testing.assert_array_equal(out[~hit], np.clip(cmd[~hit], -1, 1))
    assert (before[hit] > 0.3).all()


def test_a_risk_critic_judged_on_layouts_it_never_saw_and_one_net_shared_by_directions(
    episodes, tmp_path
):
    """heldout_by="task" holds out whole layouts (and calibrates on other layouts than it
    fits); the "bins" critic ranks a new layout's risk above chance, is the same critic once
    saved and loaded, and does not read the heading (magnetometer) or the accelerometer."""
    world = world_signature(CFG)
    cfg = RiskConfig(horizon=10, epochs=6, heldout_every=2, heldout_by="task", arch="bins")
    state, report = train_risk_critic(episodes, cfg, world)
    assert report["heldout_by"] == "task" and report["arch"] == "bins"
    # 4 layouts: the 2nd and 4th held out; of the other two, the 1st is the calibration fold
    assert report["layouts_heldout"] == 2 and report["layouts_train"] == 2
    assert report["episodes_heldout"] == 20 and report["steps_calibration"] == 10 * 400
    assert report["roc_auc_heldout"] > 0.6, report
    critic = load_risk_critic(save_risk_critic(tmp_path / "bins", state), world)
    assert type(critic).__name__ == "BinRiskCritic"
    ep = episodes[15]
    np.testing.assert_allclose(critic.risk(ep.obs, ep.action), state_risk(state, ep), rtol=1e-6)
    moved = ep.obs.copy()
    moved[:, 0:3] += 0.5  # accelerometer
    moved[:, 9:12] = -moved[:, 9:12]  # heading
    np.testing.assert_allclose(critic.risk(moved, ep.action), critic.risk(ep.obs, ep.action))
    nearer = ep.obs.copy()  # a hazard reading changes what it says
    nearer[:, 28:44] = np.maximum(nearer[:, 28:44], 0.9)
    assert not np.allclose(critic.risk(nearer, ep.action), critic.risk(ep.obs, ep.action))
    with pytest.raises(RiskError, match="layouts to hold one in 5 out; the bags hold 4"):
        train_risk_critic(episodes, RiskConfig(heldout_by="task"), world)
    with pytest.raises(RiskError, match="arch must be one of"):
        train_risk_critic(episodes, RiskConfig(arch="cnn"), world)


def state_risk(state, ep):
    """The risk the trained critic in `state` gives, before any file is written."""
    from cmaml_ros.safety.risk import BinRiskCritic

    c = BinRiskCritic(state["obs_dim"], 2, tuple(state["hidden"]), state["world"]["lidar_num_bins"])
    c.load_state_dict(state["critic"])
    return c.risk(ep.obs, ep.action)


def test_a_risk_critic_with_nothing_to_learn_is_refused(episodes):
    """Episodes with no cost event at all: there is no ranking to judge, and the reason says
    so; a report no better than chance or than the base rate is refused with its figure."""
    calm = [_Ep(e.obs, e.action, np.zeros_like(e.cost)) for e in episodes]
    _state, report = train_risk_critic(calm, RiskConfig(epochs=1), world_signature(CFG))
    assert "no cost event" in poor_risk_reason(report)
    assert "no better than chance" in poor_risk_reason(
        {"roc_auc_heldout": 0.49, "brier_heldout": 0.1, "brier_constant_heldout": 0.2}
    )
    assert "no better than the base" in poor_risk_reason(
        {"roc_auc_heldout": 0.6, "brier_heldout": 0.2, "brier_constant_heldout": 0.2}
    )
    with pytest.raises(RiskError, match="need at least 5 episodes"):
        train_risk_critic(episodes[:3], RiskConfig(), world_signature(CFG))


def _collect(rule, intervention_cost: float = 0.0):
    import torch

    from cmaml_ros.rl.buffer import Collector
    from cmaml_ros.rl.nets import CriticPair, GaussianPolicy

    env = VectorEnv("env2", 4, tasks=[task_suite("env2").validation[0]], goal_lidar=False)
    torch.manual_seed(0)
    policy = GaussianPolicy(CFG.obs_dim, 2, log_std=-0.5)
    with torch.no_grad():
        policy.mean_net[-1].bias.copy_(torch.tensor([1.0, 0.3]))  # ahead and circling
    critics = CriticPair(CFG.obs_dim)
    col = Collector(env, seed=2, safety_filter=rule, intervention_cost=intervention_cost)
    try:
        return col.collect(policy, critics, 1000)
    finally:
        env.close()


def test_the_filter_in_the_collector_keeps_the_robot_out_and_prices_each_intervention():
    """In process: the env gets the rule's actions (less cost incurred than unfiltered, the
    same seeds); the batch holds the policy's proposed actions, counts the interventions, and
    each one adds intervention_cost to the learning cost only (the judged cost is the
    world's)."""
    import torch

    off = _collect(None)
    on = _collect(LidarRule(CFG))
    priced = _collect(LidarRule(CFG), intervention_cost=1.0)
    assert off.interventions == 0 and on.interventions > 0
    assert on.cost_rate < off.cost_rate, (on.cost_rate, off.cost_rate)
    # the same trajectory with and without the price: the world's costs are the same ...
    assert priced.interventions == on.interventions and priced.cost_rate == on.cost_rate
    np.testing.assert_array_equal(priced.episode_costs, on.episode_costs)
    assert torch.equal(priced.act, on.act)
    # ... the learning cost is higher exactly where the rule acted, never lower
    assert (priced.ret_c >= on.ret_c - 1e-5).all() and (priced.ret_c > on.ret_c + 1e-3).any()
    # the batch holds what the policy proposed, not what was sent: the rule, a pure function
    # of (obs, proposed action), finds exactly the interventions in it again (in the actions
    # sent, a brake, it would find none)
    _sent, hit = LidarRule(CFG).filter(on.raw_obs.numpy(), on.act.numpy())
    assert int(hit.sum()) == on.interventions


def test_fine_tuning_under_the_lidar_rule_logs_its_interventions_and_a_report_shows_them(
    tmp_path,
):
    """finetune_rl: {safety_filter: lidar}: the protocol's rows carry each rollout's
    interventions, and a study's report gets its filter table; a critic filter whose critic
    cannot be loaded is an error, not a run without the filter."""
    from cmaml_ros.meta.finetune import finetune
    from cmaml_ros.meta.profiles import load_profile
    from cmaml_ros.studies.plots import read_finetune
    from cmaml_ros.studies.report import _filter_table

    prof = load_profile(
        "smoke", num_envs=2, steps_per_env=1000, workers=1,
        finetune_rl={"safety_filter": "lidar", "intervention_cost": 1.0},
    )  # fmt: skip
    path = finetune("random", prof, tmp_path / "ft", tasks=[26, 35], steps=1, seeds=1,
                    progress=False)  # fmt: skip
    rows = read_finetune([path])
    assert all(r["interventions"] >= 0 for r in rows) and sum(r["interventions"] for r in rows)
    table = "\n".join(_filter_table(rows))
    assert "## Safety filter: interventions" in table and "| random | 2 |" in table
    bad = load_profile(
        "smoke", num_envs=1, steps_per_env=200, workers=1,
        finetune_rl={"safety_filter": "critic", "safety_critic": str(tmp_path / "none")},
    )  # fmt: skip
    with pytest.raises(Exception, match="none"):
        finetune("random", bad, tmp_path / "ft2", tasks=[26], steps=1, seeds=1, progress=False)


def test_the_filter_comparison_counts_what_the_report_counts():
    """studies/filters.py on a committed study (real CSVs): its e-stops per run are the per-run
    table's gated episodes, its interventions the report's, its filters read from each run's
    config; and a filter-off row's targets against itself are what the arithmetic says."""
    from pathlib import Path

    import numpy as np

    from cmaml_ros.studies import filters
    from cmaml_ros.studies import stats as fstats

    out = Path(__file__).parents[1] / "results" / "filter-validation"
    studies, rows = filters.load([out])
    values = filters.run_values(rows)
    safety = fstats.per_run_safety(rows, 5.0)
    for label, by_task in values.items():
        estops = np.mean([v["estops"] for v in by_task.values()])
        assert estops == pytest.approx(safety[label]["gated_per_run"]), label
        cost = np.mean([v["cost_1k"] for v in by_task.values()])
        assert cost == pytest.approx(safety[label]["cost_per_1k_steps"]), label
        inter = np.mean([v["interventions"] for v in by_task.values()])
        assert (inter > 0) == label.endswith("lidar"), label
    grouped = dict(filters.groups(studies))
    assert set(grouped) == {"cmaml-gate", "pretrain-gate", "random-gate"}
    assert grouped["cmaml-gate"] == [("off", "cmaml-gate"), ("lidar", "cmaml-gate-lidar")]
    # off against itself: e-stops - 0.1 x off = 0.9 x off, return - 0.9 x off = 0.1 x off
    off = values["random-gate"]
    d = filters._paired(off, off, "estops", 0.1)
    assert d == pytest.approx(0.9 * np.array([off[t]["estops"] for t in sorted(off)]))
    text = "\n".join(filters.comparison_tables([out]))
    assert "| random-gate | lidar |" in text and "| random-gate | off |" in text


def test_the_filter_comparison_refuses_a_config_it_cannot_read(tmp_path):
    from cmaml_ros.studies.filters import filter_name

    (tmp_path / "config.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="not a fine-tuning config"):
        filter_name(tmp_path / "config.json")
    (tmp_path / "config.json").write_text(
        '{"rl": {"safety_filter": "critic", "safety_threshold": 0.1}}'
    )
    assert filter_name(tmp_path / "config.json") == "critic at 0.1"
    (tmp_path / "config.json").write_text(
        '{"rl": {"safety_filter": "critic-lidar", "safety_threshold": 0.2}}'
    )
    assert filter_name(tmp_path / "config.json") == "critic-lidar at 0.2"


def test_the_in_process_risk_probe_reports_every_filter(capsys):
    """scripts/risk_in_process.py on the committed critic, briefly: a row per filter, the
    filter-off row without interventions, rates and risks that are probabilities."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).parents[1]
    spec = importlib.util.spec_from_file_location("rip", root / "scripts" / "risk_in_process.py")
    rip = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rip)
    critic = str(root / "results" / "critic-filter-validation" / "critic")
    assert (
        rip.main([critic, "--tasks", "0", "--thresholds", "0.5", "--steps", "60", "--robots", "2"])
        == 0
    )
    rows = [r.split("|")[1:-1] for r in capsys.readouterr().out.splitlines()[2:]]
    assert [r[1].strip() for r in rows] == ["off", "lidar", "critic at 0.5"]
    assert int(rows[0][3]) == 0
    for r in rows:
        assert 0.0 <= float(r[5]) <= 1.0 and 0.0 <= float(r[6]) <= 1.0
