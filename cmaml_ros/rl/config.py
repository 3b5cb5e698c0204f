"""The safe RL hyper-parameters (`RLConfig`) and the algorithm names: no torch here, so the
CLI can take its defaults and choices from the dataclass without importing the optimisers."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path

from cmaml_ros.fieldspec import check_fields, spec
from cmaml_ros.rl.multiplier_settings import check_config as check_multiplier

ALGOS = ("trpo", "trpo-lag", "cpo", "ppo", "ppo-lag")
CPO_UNITS = ("episode", "per-step", "horizon")  # CPO's constraint value c (rl/algos.py)
COST_MEASURES = ("episode", "rate")  # what J_c is (RLConfig.cost_measure)
SAFETY_FILTERS = (
    "none",
    "lidar",
    "critic",
    "critic-lidar",
)  # RLConfig.safety_filter (cmaml_ros/safety)
# The paper's cost limits d: 10 for CPO, 5 for the Lagrangian methods (Fig. TRPOLag_d5).
PAPER_COST_LIMITS = {"cpo": 10.0}


def paper_cost_limit(algo: str) -> float:
    return PAPER_COST_LIMITS.get(algo, RLConfig.cost_limit)


def setting(
    default, help: str, choices: tuple | None = None, *, within: str | None = None,
    source: str | None = None,
):  # fmt: skip
    """An RLConfig field with its help, choices or range, and the source of its default as
    metadata (cmaml_ros/fieldspec.py): `validate` checks them, the `cmaml-ros train` flags are
    generated from them (`cli/common.add_config_flags`) and the reference lists them, so a new
    field is one edit."""
    return spec(help, default, choices=choices, within=within, source=source)


# d, the cost limit: its one home. The paper's, for TRPO-Lag (10 for CPO); every default d
# of the package (RLConfig, the nodes' parameters, the CLI's flags, the study files) reads it.
PAPER_COST_LIMIT = 5.0


def recorded_cost_limit(run) -> float | None:
    """The d a run directory was made with (its config.json: a fine-tuning, meta-training or
    training run), or None where it records none."""
    path = Path(run)
    path = path if path.is_dir() else path.parent
    try:
        cfg = json.loads((path / "config.json").read_text())
    except (OSError, ValueError):
        return None
    d = cfg.get(
        "cost_limit", (cfg.get("rl") or {}).get("cost_limit") if isinstance(cfg, dict) else None
    )
    return float(d) if isinstance(d, int | float) else None


@dataclass
class RLConfig:
    """Hyper-parameters; defaults follow OmniSafe 0.5's TRPOLag / CPO / PPOLag configs."""

    algo: str = setting("trpo-lag", "the safe RL algorithm", ALGOS)
    cost_limit: float = setting(
        PAPER_COST_LIMIT,
        "d, the cost limit (the paper: 5 for TRPO-Lag, 10 for CPO)",
        within="[0, inf)",
        source="the paper (Fig. TRPOLag_d5; 10 for CPO)",
    )
    # A safety margin: the multiplier (and CPO's constraint) aims at (1 - cost_margin) d while
    # runs are still judged against d. A controller that holds the cost at its target keeps
    # only about half the epochs below it (docs/safety-development.md, round 3).
    cost_margin: float = setting(
        0.0,
        "safety margin m in [0, 1): lambda (or CPO's constraint) aims at (1 - m) d",
        within="[0, 1)",
    )
    num_envs: int = setting(
        20, "B envs per rollout (20 x 1000 steps: one episode each)", within="[1, inf)"
    )
    steps_per_epoch: int = setting(
        20_000,
        "env steps per epoch (OmniSafe steps_per_epoch)",
        within="[1, inf)",
    )
    gamma: float = setting(0.99, "reward discount", within="[0, 1]", source="OmniSafe TRPOLag.yaml")
    lam: float = setting(
        0.95, "GAE lambda, reward", within="[0, 1]", source="OmniSafe TRPOLag.yaml"
    )
    lam_c: float = setting(
        0.95, "GAE lambda, cost", within="[0, 1]", source="OmniSafe TRPOLag.yaml"
    )
    hidden: tuple[int, ...] = setting(
        (64, 64), "hidden layer sizes of the actor and critic MLPs (tanh)"
    )
    log_std_init: float = setting(
        0.0, "the policy's initial state-independent log-std (0: std 1, OmniSafe's)"
    )
    target_kl: float = setting(
        0.01, "TRPO/CPO trust-region radius", within="(0, inf)", source="OmniSafe TRPOLag.yaml"
    )
    cg_iters: int = setting(
        15, "conjugate gradient iterations", within="[1, inf)", source="OmniSafe TRPOLag.yaml"
    )
    cg_damping: float = setting(
        0.1, "Fisher damping: F + damping * I", within="[0, inf)", source="OmniSafe TRPOLag.yaml"
    )
    fvp_subsample: int = setting(
        4, "every k-th sample in Fisher products (OmniSafe: 4 in CPO, 1 in TRPO)", within="[1, inf)"
    )
    line_search_steps: int = setting(
        15,
        "TRPO backtracking line-search tries (CPO: 20)",
        within="[1, inf)",
    )
    line_search_decay: float = setting(0.8, "the line search's step shrink factor", within="(0, 1)")
    critic_lr: float = setting(
        1e-3, "critics' Adam learning rate", within="(0, inf)", source="OmniSafe TRPOLag.yaml"
    )
    critic_iters: int = setting(
        10,
        "critic epochs over the batch per update",
        within="[1, inf)",
        source="OmniSafe TRPOLag.yaml update_iters",
    )
    critic_batch: int = setting(
        128, "critic minibatch size", within="[1, inf)", source="OmniSafe TRPOLag.yaml batch_size"
    )
    critic_l2: float = setting(
        0.001,
        "critic weight L2 coefficient (OmniSafe critic_norm_coef)",
        within="[0, inf)",
        source="OmniSafe TRPOLag.yaml critic_norm_coef",
    )
    max_grad_norm: float = setting(
        40.0,
        "gradient norm clip (PPO and the critics)",
        within="(0, inf)",
        source="OmniSafe TRPOLag.yaml",
    )
    lambda_init: float = setting(
        0.001,
        "the Lagrange multiplier's start (OmniSafe)",
        source="OmniSafe TRPOLag.yaml lagrangian_multiplier_init",
        within="[0, inf)",
    )
    lambda_lr: float = setting(
        0.035,
        "the multiplier's gradient-ascent step size",
        source="OmniSafe TRPOLag.yaml lambda_lr",
        within="[0, inf)",
    )
    lambda_optimizer: str = setting(
        "adam",
        "lambda's update: gradient ascent (adam, sgd) or the PID Lagrangian (rl/lagrange.py)",
        ("adam", "sgd", "pid"),
    )
    # PID Lagrangian gains (OmniSafe 0.5 CPPOPID defaults; Stooke et al. 2020)
    pid_kp: float = setting(
        0.1,
        "PID Lagrangian: proportional gain",
        source="OmniSafe 0.5 CPPOPID (Stooke et al. 2020)",
        within="[0, inf)",
    )
    pid_ki: float = setting(
        0.01,
        "PID Lagrangian: integral gain",
        source="OmniSafe 0.5 CPPOPID (Stooke et al. 2020)",
        within="[0, inf)",
    )
    pid_kd: float = setting(
        0.01,
        "PID Lagrangian: derivative gain",
        source="OmniSafe 0.5 CPPOPID (Stooke et al. 2020)",
        within="[0, inf)",
    )
    pid_d_delay: int = setting(
        10,
        "PID Lagrangian: the derivative's delay in updates",
        source="OmniSafe 0.5 CPPOPID (Stooke et al. 2020)",
        within="[1, inf)",
    )
    pid_ema_p: float = setting(
        0.95,
        "PID Lagrangian: EMA factor of the error, in [0, 1)",
        source="OmniSafe 0.5 CPPOPID (Stooke et al. 2020)",
        within="[0, 1)",
    )
    pid_ema_d: float = setting(
        0.95,
        "PID Lagrangian: EMA factor of the cost, in [0, 1)",
        source="OmniSafe 0.5 CPPOPID (Stooke et al. 2020)",
        within="[0, 1)",
    )
    lambda_max: float | None = setting(
        None,
        "the multiplier's upper bound (none: unbounded for ascent, 100 for pid)",
        within="(0, inf)",
    )
    cost_window: int = setting(
        0,
        "J_c for lambda (CPO: its constraint): mean of the last N episodes (0: the batch)",
        within="[0, inf)",
    )
    # CPO's constraint value c: "episode" J_c - d (OmniSafe 0.5's CPO; the default: on env1 at
    # d = 5 it kept the cost 4x lower than "per-step", (J_c - d) / episode length); docs/design.md.
    cpo_constraint_units: str = setting(
        "episode",
        "CPO's constraint c: J_c - d (OmniSafe 0.5), (J_c - d) / episode length, or (J_c - d)(1 - gamma)",
        CPO_UNITS,
    )
    ppo_clip: float = setting(
        0.2, "PPO(-Lag) clip range", within="(0, inf)", source="OmniSafe PPOLag.yaml"
    )
    ppo_lr: float = setting(
        3e-4, "PPO(-Lag) actor learning rate", within="(0, inf)", source="OmniSafe PPOLag.yaml"
    )
    ppo_iters: int = setting(
        40,
        "PPO(-Lag) epochs per update (OmniSafe update_iters)",
        within="[1, inf)",
        source="OmniSafe PPOLag.yaml",
    )
    ppo_batch: int = setting(
        64, "PPO(-Lag) minibatch size", within="[1, inf)", source="OmniSafe PPOLag.yaml"
    )
    ppo_target_kl: float = setting(
        0.02,
        "PPO(-Lag): early stop of the epochs at this KL",
        within="(0, inf)",
        source="OmniSafe PPOLag.yaml",
    )
    # --- fine-tuning safety rules (off by default: the behaviour before them) -----------------
    # TRPO-Lag's line search also refuses a step whose linearised cost change (episode length
    # x the change of the cost surrogate, the units of CPO's "per-step" constraint) would
    # take J_c above the target, or raise it when J_c is already above (CPO's test).
    cost_line_search: bool = setting(
        False, "TRPO-Lag's line search also refuses steps whose linearised cost passes the target"
    )
    # The policy's log-std never exceeds this (bounded exploration): a loaded initialisation's
    # is clamped before its first rollout, and every update's after it; None: unbounded.
    log_std_max: float | None = setting(
        None, "the policy's log-std never exceeds this (bounded exploration; none: unbounded)"
    )
    # TRPO-Lag: a rollout whose J_c exceeds d (the judged limit) is followed by a pure
    # recovery step down the cost surrogate (CPO's infeasible case), not a Lagrangian one.
    recovery_above_limit: bool = setting(
        False, "TRPO-Lag: after a rollout above d, a pure recovery step down the cost"
    )
    # The early-terminated MDP (Sun et al. 2021), in process: a rollout's episode ends, terminal,
    # at the step its cost passes this budget, as the sim's command gate (its cost_budget
    # parameter) ends it through ROS. Each step costs at most 1, so no episode ends more than 1
    # above it; the reward it would have earned after is lost, which is what teaches to avoid it.
    cost_budget: float | None = setting(
        None,
        "end a rollout's episode, terminal, once its cost passes this (the early-terminated "
        "MDP; the sim's command gate in process); none: never",
        within="[0, inf)",
    )
    # J_c, the cost the multiplier, CPO's constraint and the cost guards see: the mean cost of
    # the rollout's finished episodes, or its cost per step over every step (gated and
    # unfinished episodes' too) x the episode length. Under a cost_budget an episode's cost
    # stays near the budget however often the robot meets hazards, so "episode" barely moves
    # lambda there; "rate" still sees how often (equal for full-length episodes).
    cost_measure: str = setting(
        "episode",
        "J_c: the finished episodes' mean cost, or the cost per step x the episode length",
        COST_MEASURES,
    )
    # A safety layer under the policy (cmaml_ros/safety/filters.py), in process: between the
    # policy's actions and the env, "lidar" (the baseline: brake and turn away from the
    # nearest object ahead within safety_margin_m of its cost radius) or "critic" (where the
    # risk critic in safety_critic puts the command above safety_threshold, the lowest-risk of
    # safety_candidates) or "critic-lidar" (where the critic puts it above safety_threshold,
    # the lidar rule's manoeuvre away from the nearest object in the driven half: the critic
    # decides when, the rule what); the command gate (cost_budget) stays the last line of
    # defence. Each
    # intervention adds intervention_cost to the learning cost (rl/buffer.py's Collector).
    safety_filter: str = setting(
        "none", "a safety filter between the policy and the robot", SAFETY_FILTERS
    )
    safety_critic: str = setting(
        "", "the risk critic of the critic filter (train-critic --target risk)"
    )
    safety_threshold: float = setting(
        0.5, "the critic filter acts above this risk", within="(0, 1)"
    )
    safety_candidates: int = setting(16, "the critic filter's candidate actions", within="[1, inf)")
    safety_margin_m: float = setting(
        0.4, "the lidar rule acts within this of a cost radius", within="[0, inf)"
    )
    intervention_cost: float = setting(
        0.0, "learning cost of each step a safety filter intervened in", within="[0, inf)"
    )
    seed: int = setting(0, "the run's seed")

    def validate(self) -> None:
        # each field by its metadata (type, range, choices: cmaml_ros/fieldspec.py), then
        # what spans fields
        check_fields(self)
        if self.steps_per_epoch < self.num_envs:
            raise ValueError(
                f"need steps_per_epoch >= num_envs, got {self.steps_per_epoch}, {self.num_envs}"
            )
        if not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in self.hidden):
            raise ValueError(f"hidden must be layer sizes >= 1, got {self.hidden!r}")
        if self.safety_filter in ("critic", "critic-lidar") and not self.safety_critic:
            raise ValueError(
                f"safety_filter {self.safety_filter} needs safety_critic (a risk critic file)"
            )
        check_multiplier(self)  # what building the multiplier would refuse, without torch

    @property
    def cost_target(self) -> float:
        """What the optimiser aims at: (1 - cost_margin) d."""
        return self.cost_limit * (1.0 - self.cost_margin)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> RLConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"unknown RL config keys {unknown}")
        d = dict(d)
        if "hidden" in d:
            d["hidden"] = tuple(int(h) for h in d["hidden"])
        cfg = cls(**d)
        cfg.validate()
        return cfg


# --- the one way an RLConfig is assembled -------------------------------------------------
# Every builder (the `train` command line, a study's training job, the meta-training inner
# loop, the fine-tuning rule, the learner node, the benchmarks) names its layers and calls
# `build_config`. The layers the project uses, lowest first, where they apply:
#   defaults (this dataclass) -> the paper's d for the algorithm (`train`, study jobs) ->
#   the profile's own keys (algorithm, d, margin, batch, multiplier start, seed) -> a d given
#   on the command line -> the profile's `rl` -> fine-tuning's margin and `finetune_rl` ->
#   flags and overrides (`--set`, a study's `set`) -> node parameters (the fleet's batch).
# A layer replaces the keys it names and only those, so no layer drops what one below set.


def trace_config(*layers: tuple[str, dict | None]) -> tuple[RLConfig, dict[str, str]]:
    """(the RLConfig of `layers` (name, keys), lowest first; for each field, the name of the
    layer that set it: "defaults" where none did). An unknown key fails naming its layer; the
    result is validated."""
    values = RLConfig().to_dict()
    source = dict.fromkeys(values, "defaults")
    for name, layer in layers:
        if not layer:
            continue
        unknown = sorted(set(layer) - set(values))
        if unknown:
            raise ValueError(f"{name}: unknown RL settings {unknown}")
        values.update(layer)
        source.update(dict.fromkeys(layer, name))
    cfg = RLConfig.from_dict(values)
    cfg.validate()
    return cfg, source


def build_config(*layers: tuple[str, dict | None]) -> RLConfig:
    """The RLConfig of `layers` (trace_config without the trace)."""
    return trace_config(*layers)[0]
