"""Experiment profiles (YAML, one file each under meta/profiles/): smoke, repro, paper."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import yaml

from cmaml_ros.files import read_bounded
from cmaml_ros.rl.config import RLConfig, build_config

PROFILE_DIR = Path(__file__).parent / "profiles"
MAX_PROFILE_BYTES = 1 << 20  # a profile is a page of YAML
# RLConfig fields a profile sets from its own keys (suite, d, num_envs x steps_per_env, seed);
# its nested `rl` may set every other one.
PROFILE_OWNED_RL = frozenset({"algo", "cost_limit", "num_envs", "steps_per_epoch", "seed"})


@dataclass(frozen=True)
class Profile:
    name: str
    suite: str  # task suite for meta-training and fine-tuning
    goal_lidar: bool  # False: latent goals (the robot must search the arc)
    cost_limit: float  # d
    meta_iterations: int  # outer iterations
    meta_batch: int  # B: tasks per meta-iteration
    inner_steps: int  # N: adaptation steps per task
    num_envs: int  # envs per task rollout
    steps_per_env: int  # steps per env per rollout (1000 = one full episode each)
    outer_optimizer: str  # adam | sgd | reptile | trust-region
    outer_lr: float  # meta-policy step size
    critic_lr: float  # meta cost critic step size
    lambda_lr: float  # meta multiplier lambda
    eta_lr: float  # meta multiplier eta
    lambda_init: float
    eta_init: float
    pretrain_epochs: int  # TRPO-Lag pretraining baseline: epochs over mixed tasks
    finetune_steps: int  # K adaptation steps in the fine-tuning protocol
    finetune_seeds: int  # seeds per held-out task
    finetune_tasks: int  # 0 = every held-out task, else the first n
    workers: int  # parallel task workers
    seed: int
    # --- the safety protocol (docs/safety.md; defaults keep the behaviour before it) ---
    # Multipliers: "adam" (gradient ascent at lambda_lr / eta_lr) or "pid" (rl/lagrange.py).
    # (the inner loop's and fine-tuning's multiplier is an RLConfig setting: rl.lambda_optimizer)
    meta_multiplier: str = "adam"  # the meta lambda and eta
    meta_pid_gains: tuple[float, float, float] = (0.1, 0.01, 0.01)  # meta lambda and eta
    meta_pid_ema: float = 0.95  # the meta PID's error and cost EMAs (OmniSafe: 0.95)
    # The meta cost critic: epochs of regression per meta-iteration on the meta-policy's own
    # rollouts, pooled over the meta-batch (the paper); 0: one first-order gradient step on
    # the adapted policies' rollouts (before the safety protocol).
    meta_critic_epochs: int = 0
    prefit_critics: bool = False  # fit both critics on the first rollout before any step
    pretrain_updates_per_epoch: int = 0  # 0: one per rollout (as many env steps as C-MAML)
    # Fine-tuning's multiplier: "carry" the initialisation's (the carry-over rule, rl/algos.py)
    # or "reset" it to lambda_init (a fresh controller) for every initialisation.
    finetune_lambda: str = "carry"
    # Fine-tuning's multiplier aims at (1 - margin) d, not d: a controller holding the cost
    # at its target keeps only about half the runs strictly below it, so a safety margin
    # is what keeps most runs within d (docs/safety-development.md). Runs are still judged against d.
    finetune_cost_margin: float = 0.0
    # outer_optimizer trust-region: the outer step's KL bound on the meta-policy's rollouts.
    outer_kl: float = 0.01
    # The meta lambda's and eta's upper bound (None: 100 for a PID, unbounded for ascent); a
    # PID's integral is clamped there too (anti-windup), so lambda falls as soon as J_c < d.
    meta_multiplier_max: float | None = None
    # The tasks meta-training (and pretraining) draws from: "train" (every non-held-out task,
    # as before validation existed) or "meta-train" (without the validation tasks, so that
    # tuning on them is tuning on tasks the initialisation never saw).
    meta_tasks: str = "train"
    # Meta-training's safety margin: C-MAML's meta lambda, eta and inner-loop multiplier (and
    # the pretrain baseline's) aim at (1 - margin) d, so that meta-training's own rollouts,
    # not only fine-tuning's, stay near d. 0: they aim at d (before this field).
    meta_cost_margin: float = 0.0
    # RLConfig fields that fine-tuning (the protocol, the learner node) sets on top of the
    # inner loop's, e.g. {cost_line_search: true, log_std_max: -1.0}; meta-training keeps
    # the inner loop's. Unknown keys are refused at load.
    finetune_rl: dict = dataclasses.field(default_factory=dict)
    # The inner loop's own RLConfig, nested: any RLConfig field (meta-training's inner loop,
    # pretraining, and a random initialisation's and the meta-policy's starting noise,
    # rl.log_std_init; fine-tuning starts from it, then finetune_rl). A new RLConfig field is
    # settable here with no edit to this file. The fields a profile owns itself (the
    # algorithm, d, the batch shape, the seed) are refused. In a profile file each entry
    # may carry its source: `rl: {pid_kp: {value: 0.5, source: "..."}}`.
    rl: dict = dataclasses.field(default_factory=dict)
    # The adaptability probe (meta/probe.py) every meta-training ends with: the gain after
    # k = 1..probe_steps adaptation steps from the initialisation, under the inner loop and
    # the fine-tuning rule, on probe_seeds seeds of each task of probe_tasks (a task set;
    # "": the validation tasks where meta-training leaves them out, else the held-out
    # ones). 0: no probe (as before it existed).
    # Levers of the meta-objective (issue 45): the cost advantages in the meta-gradients
    # (the outer Lagrangian's and eta's) "centre"d as GAE gives them, or "standardise"d like
    # the reward's, so that lambda and eta weigh gradients of one scale; the inner steps'
    # observation normaliser: "adapt" (each step moves it, so the outer gradient is taken
    # under the adapted normaliser and applied to theta under its own) or "meta" (the inner
    # steps keep theta's, the outer gradient is under theta's normaliser).
    meta_cost_adv: str = "centre"
    inner_obs_norm: str = "adapt"
    # The outer gradient: "first-order" (the adapted policy's gradient applied to theta);
    # "e-maml" (plus meta_explore_coef x the pre-update sampling term the exact gradient has:
    # cmaml.exploration_direction), which rewards a meta-policy whose own rollouts let one
    # adaptation step reach a higher return; "hessian" (MAML's second-order term through the
    # first inner step, (I + alpha H) g: worker.second_order_term, the inner TRPO step taken
    # as a gradient step of its length); "full": both.
    meta_gradient: str = "first-order"
    meta_explore_coef: float = 1.0
    probe_steps: int = 0
    probe_seeds: int = 3
    probe_tasks: str = ""

    @property
    def steps_per_rollout(self) -> int:
        return self.num_envs * self.steps_per_env

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["meta_pid_gains"] = list(d["meta_pid_gains"])
        return d


# The inner-loop keys profiles named before `rl:` nested the RLConfig, as the rl entries
# they set then (rl_config_for copied them in). Older profile files, study files (the frozen
# protocol's `set: {log_std_init: -1.0}`) and meta-training records still name them: they
# are read as these entries, never kept as keys of their own.
LEGACY_RL_KEYS = (
    "inner_multiplier",
    "pid_gains",
    "pid_ema",
    "cost_window",
    "cpo_constraint_units",
    "log_std_init",
)


def migrate_legacy(values: dict) -> dict:
    """`values` (one layer: a profile file, overrides, a record) with its legacy inner-loop keys
    moved into its `rl` (the layer's own rl entries win, as they went on top before).
    pid_ema also set the meta PID's EMAs: it becomes meta_pid_ema too, unless given."""
    values = dict(values)
    legacy = {k: values.pop(k) for k in LEGACY_RL_KEYS if k in values}
    if not legacy:
        return values
    rl = {}
    if "inner_multiplier" in legacy:
        rl["lambda_optimizer"] = legacy["inner_multiplier"]
    if "pid_gains" in legacy:
        g = legacy["pid_gains"]
        if not isinstance(g, list | tuple) or len(g) != 3:
            raise ValueError(f"pid_gains must be [kp, ki, kd], got {g!r}")
        rl.update(pid_kp=float(g[0]), pid_ki=float(g[1]), pid_kd=float(g[2]))
    if "pid_ema" in legacy:
        rl.update(pid_ema_p=legacy["pid_ema"], pid_ema_d=legacy["pid_ema"])
        values.setdefault("meta_pid_ema", legacy["pid_ema"])
    for k in ("cost_window", "cpo_constraint_units", "log_std_init"):
        if k in legacy:
            rl[k] = legacy[k]
    own = values.get("rl") or {}
    values["rl"] = {**rl, **own} if isinstance(own, dict) else own
    return values


def _unwrap(v):
    return v["value"] if isinstance(v, dict) and "value" in v else v


# The keys that hold RLConfig fields: a layer's entries merge into the layer below, key by
# key (`--set finetune_rl={target_kl: 0.05}` keeps the profile's log_std_max), where every
# other key replaces.
RL_KEYS = ("rl", "finetune_rl")


def merge_rl_keys(below: dict, above: dict) -> dict:
    """`above` on top of `below` (profile keys -> values), RL_KEYS merged key by key."""
    out = {**below, **above}
    for key in RL_KEYS:
        if isinstance(below.get(key), dict) and isinstance(above.get(key), dict):
            out[key] = {**below[key], **above[key]}
    return out


def _merge_layer(values: dict, layer: dict) -> None:
    """A layer (a file's keys, or overrides) on top of `values`: its rl and finetune_rl
    entries merge into those below (the other keys replace)."""
    layer = migrate_legacy(layer)
    for key in RL_KEYS:
        got = layer.get(key)
        if got is not None and not isinstance(got, dict):
            raise ValueError(f"{key} must be a mapping of RLConfig fields, got {got!r}")
        if got is not None:
            layer[key] = {k: _unwrap(v) for k, v in got.items()}
    values.update(merge_rl_keys(values, layer))


def available() -> list[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))


def parse_overrides(items: list[str] | None) -> dict:
    """`KEY=VALUE` strings (values in YAML: 0.01, true, [0.1, 0.05, 0.0]) as a dict."""
    out = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set needs KEY=VALUE, got {item!r}")
        try:
            out[key.strip()] = yaml.safe_load(raw)
        except yaml.YAMLError as e:
            raise ValueError(f"--set {key}: {raw!r} is not a value: {e}") from None
    return out


_loading: set[str] = set()  # the bases being loaded (a cycle is an error)


def load_profile(name_or_path: str | Path, **overrides) -> Profile:
    """A profile by name (smoke, repro, paper) or YAML path; unknown or missing keys are errors."""
    path = Path(name_or_path)
    if not path.suffix:
        path = PROFILE_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        raise ValueError(f"unknown profile {name_or_path!r}; available: {', '.join(available())}")
    try:
        raw = yaml.safe_load(read_bounded(path, MAX_PROFILE_BYTES, "profile"))
    except yaml.YAMLError as e:
        raise ValueError(f"profile {path} is not valid YAML: {e}") from None
    if not isinstance(raw, dict):
        raise ValueError(f"profile {path} must be a mapping")
    values = {}
    base = raw.pop("base", None)
    if base is not None:
        # `base: NAME`: that profile's values, then this file's on top (one source for
        # what a derived profile does not change); a chain, never a cycle
        if not isinstance(base, str) or base in _loading:
            raise ValueError(f"profile {path}: base must name another profile, got {base!r}")
        _loading.add(base)
        try:
            values = load_profile(base).to_dict()
        finally:
            _loading.discard(base)
    try:
        _merge_layer(values, {k: _unwrap(v) for k, v in raw.items()})
        _merge_layer(values, overrides)
    except ValueError as e:
        raise ValueError(f"profile {path}: {e}") from None
    fields = dataclasses.fields(Profile)
    names = {f.name for f in fields}
    required = {
        f.name
        for f in fields
        if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    }
    unknown, missing = sorted(set(values) - names), sorted(required - set(values))
    if unknown or missing:
        raise ValueError(f"profile {path}: unknown keys {unknown}, missing keys {missing}")
    if "meta_pid_gains" in values:
        g = values["meta_pid_gains"]
        if not isinstance(g, list | tuple) or len(g) != 3:
            raise ValueError(f"profile {path}: meta_pid_gains must be [kp, ki, kd], got {g!r}")
        values["meta_pid_gains"] = tuple(float(x) for x in g)
    prof = Profile(**values)
    for key in ("finetune_rl", "rl"):
        layer = getattr(prof, key)
        if not isinstance(layer, dict):
            raise ValueError(f"profile {path}: {key} must be a mapping of RLConfig fields")
        owned = sorted(set(layer) & PROFILE_OWNED_RL)
        if owned:  # d, the algorithm, the batch and the seed have one home: the profile's keys
            raise ValueError(
                f"profile {path}: {key}: {owned} are the profile's own settings, not {key}'s"
            )
    try:
        RLConfig.from_dict({**RLConfig().to_dict(), **prof.finetune_rl})
    except (TypeError, ValueError) as e:
        raise ValueError(f"profile {path}: finetune_rl: {e}") from None
    try:
        RLConfig.from_dict({**RLConfig().to_dict(), **prof.rl}).validate()
    except (TypeError, ValueError) as e:
        raise ValueError(f"profile {path}: rl: {e}") from None
    if prof.meta_tasks not in ("train", "meta-train"):
        raise ValueError(f"profile {path}: meta_tasks must be train or meta-train")
    if prof.meta_cost_adv not in ("centre", "standardise"):
        raise ValueError(f"profile {path}: meta_cost_adv must be centre or standardise")
    if prof.meta_gradient not in ("first-order", "e-maml", "hessian", "full"):
        raise ValueError(
            f"profile {path}: meta_gradient must be first-order, e-maml, hessian or full"
        )
    c = prof.meta_explore_coef
    if not (isinstance(c, int | float) and not isinstance(c, bool) and c >= 0):
        raise ValueError(f"profile {path}: meta_explore_coef must be a number >= 0, got {c!r}")
    if prof.inner_obs_norm not in ("adapt", "meta"):
        raise ValueError(f"profile {path}: inner_obs_norm must be adapt or meta")
    if prof.finetune_lambda not in ("carry", "reset"):
        raise ValueError(f"profile {path}: finetune_lambda must be carry or reset")
    for key in ("finetune_cost_margin", "meta_cost_margin"):
        m = getattr(prof, key)
        if not (isinstance(m, int | float) and not isinstance(m, bool) and 0 <= m < 1):
            raise ValueError(f"profile {path}: {key} must be in [0, 1), got {m!r}")
    if prof.pretrain_updates_per_epoch not in (0, 1):
        raise ValueError(
            f"profile {path}: pretrain_updates_per_epoch must be 0 (one update per rollout) "
            f"or 1 (one per epoch), got {prof.pretrain_updates_per_epoch!r}"
        )
    if prof.meta_multiplier not in ("adam", "sgd", "pid"):
        raise ValueError(f"profile {path}: meta_multiplier must be adam, sgd or pid")
    e = prof.meta_pid_ema
    if not (isinstance(e, int | float) and not isinstance(e, bool) and 0 <= e < 1):
        raise ValueError(f"profile {path}: meta_pid_ema must be in [0, 1), got {e!r}")
    for k in ("meta_critic_epochs", "pretrain_updates_per_epoch", "probe_steps"):
        v = getattr(prof, k)
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ValueError(f"profile {path}: {k} must be an int >= 0, got {v!r}")
    for f in (
        "meta_iterations",
        "meta_batch",
        "inner_steps",
        "num_envs",
        "steps_per_env",
        "workers",
    ):
        if not isinstance(getattr(prof, f), int) or getattr(prof, f) < (
            0 if f == "inner_steps" else 1
        ):
            raise ValueError(
                f"profile {path}: {f} must be a positive int, got {getattr(prof, f)!r}"
            )
    if prof.outer_optimizer not in ("adam", "sgd", "reptile", "trust-region"):
        raise ValueError(
            f"profile {path}: outer_optimizer must be adam, sgd, reptile or trust-region"
        )
    if not (isinstance(prof.outer_kl, int | float) and 0 < prof.outer_kl < 1):
        raise ValueError(f"profile {path}: outer_kl must be in (0, 1), got {prof.outer_kl!r}")
    m = prof.meta_multiplier_max
    if m is not None and not (isinstance(m, int | float) and not isinstance(m, bool) and m > 0):
        raise ValueError(f"profile {path}: meta_multiplier_max must be > 0 or null, got {m!r}")
    if (
        not isinstance(prof.probe_seeds, int)
        or isinstance(prof.probe_seeds, bool)
        or (prof.probe_seeds < 1)
    ):
        raise ValueError(f"profile {path}: probe_seeds must be an int >= 1")
    if prof.probe_tasks:
        # env/ loads MuJoCo on import: a profile loads without it unless it names a task set
        from cmaml_ros.env.tasks import TASK_SETS

        if prof.probe_tasks not in TASK_SETS:
            raise ValueError(
                f"profile {path}: probe_tasks must be one of {', '.join(TASK_SETS)} or empty"
            )
    if prof.cost_limit < 0:
        raise ValueError(f"profile {path}: cost_limit must be >= 0")
    return prof


def rl_layers(profile: Profile, inner_algo: str, cost_limit: float | None = None) -> list:
    """The inner loop's config layers (rl/config.build_config): what the profile owns (the
    algorithm, d and its meta-training margin, the batch shape, the multiplier's start and
    step, the seed), a d given by the caller, then the profile's nested `rl` (every other
    RLConfig field; it may not hold the profile's own keys, load_profile checks)."""
    own = {
        "algo": inner_algo,
        "cost_limit": profile.cost_limit,
        "cost_margin": profile.meta_cost_margin,  # fine-tuning sets its own (finetune.py)
        "num_envs": profile.num_envs,
        "steps_per_epoch": profile.steps_per_rollout,
        "lambda_init": profile.lambda_init,
        "lambda_lr": profile.lambda_lr,
        "seed": profile.seed,
    }
    given = None if cost_limit is None else {"cost_limit": cost_limit}
    return [(f"profile {profile.name}", own), ("--cost-limit", given), ("profile rl", profile.rl)]


def rl_config_for(profile: Profile, inner_algo: str, cost_limit: float | None = None) -> RLConfig:
    """The inner loop's RLConfig (rl_layers)."""
    return build_config(*rl_layers(profile, inner_algo, cost_limit))
