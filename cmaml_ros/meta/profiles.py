"""Experiment profiles (YAML, one file each under meta/profiles/): smoke, repro, paper."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import yaml

from cmaml_ros.fieldspec import check_fields, spec
from cmaml_ros.files import read_bounded
from cmaml_ros.rl.config import RLConfig, build_config

PROFILE_DIR = Path(__file__).parent / "profiles"
MAX_PROFILE_BYTES = 1 << 20  # a profile is a page of YAML
# RLConfig fields a profile sets from its own keys (suite, d, num_envs x steps_per_env, seed);
# its nested `rl` may set every other one.
PROFILE_OWNED_RL = frozenset({"algo", "cost_limit", "num_envs", "steps_per_epoch", "seed"})


def key(
    help: str, default=dataclasses.MISSING, choices: tuple | None = None, factory=None, *,
    within: str | None = None, source: str | None = None,
):  # fmt: skip
    """A Profile field with its help, choices or range and source as metadata, declared as
    RLConfig's `setting` is (cmaml_ros/fieldspec.py): load_profile validates every key from
    it, and `docs/reference.md` lists every key from it."""
    return spec(help, default, choices=choices, within=within, source=source, factory=factory)


@dataclass(frozen=True)
class Profile:
    name: str = key("the profile's name")
    suite: str = key("task suite for meta-training and fine-tuning (env1, env2, goal1, goal2)")
    goal_lidar: bool = key("the robot sees the goal (False: latent goals, searched in the arc)")
    cost_limit: float = key(
        "d, the cost limit (its one home in a profile)",
        within="[0, inf)",
        source="the paper (Fig. TRPOLag_d5)",
    )
    meta_iterations: int = key("outer iterations of meta-training", within="[1, inf)")
    meta_batch: int = key("B: tasks per meta-iteration", within="[1, inf)")
    inner_steps: int = key("N: adaptation steps per task", within="[0, inf)")
    num_envs: int = key("envs per task rollout", within="[1, inf)")
    steps_per_env: int = key(
        "steps per env per rollout (1000: one full episode each)", within="[1, inf)"
    )
    outer_optimizer: str = key(
        "the meta-policy's outer step", choices=("adam", "sgd", "reptile", "trust-region")
    )
    outer_lr: float = key("the meta-policy's step size (unused by trust-region)", within="[0, inf)")
    critic_lr: float = key("the meta cost critic's step size", within="[0, inf)")
    lambda_lr: float = key("the meta multiplier lambda's step size (ascent)", within="[0, inf)")
    eta_lr: float = key(
        "the meta cost critic's multiplier eta's step size (ascent)", within="[0, inf)"
    )
    lambda_init: float = key("the meta lambda's start", within="[0, inf)")
    eta_init: float = key("eta's start", within="[0, inf)")
    pretrain_epochs: int = key(
        "the pretraining baseline: epochs over the mixed tasks", within="[0, inf)"
    )
    finetune_steps: int = key("K: updates of the fine-tuning protocol", within="[0, inf)")
    finetune_seeds: int = key("seeds per held-out task", within="[1, inf)")
    finetune_tasks: int = key("0: every held-out task, else the first n", within="[0, inf)")
    workers: int = key("parallel task workers", within="[1, inf)")
    seed: int = key("the run's seed")
    # --- the safety protocol (docs/safety.md; defaults keep the behaviour before it) ---
    # (the inner loop's and fine-tuning's multiplier is an RLConfig setting: rl.lambda_optimizer)
    meta_multiplier: str = key(
        "the meta lambda and eta: adam or sgd ascent at lambda_lr / eta_lr, or a pid "
        "(rl/lagrange.py)",
        "adam",
        ("adam", "sgd", "pid"),
    )
    meta_pid_gains: tuple[float, float, float] = key(
        "the meta PID's gains [kp, ki, kd] (meta lambda and eta)",
        (0.1, 0.01, 0.01),
        source="OmniSafe 0.5 CPPOPID (Stooke et al. 2020)",
    )
    meta_pid_ema: float = key(
        "the meta PID's error and cost EMAs (OmniSafe: 0.95)",
        0.95,
        within="[0, 1)",
        source="OmniSafe 0.5 CPPOPID",
    )
    meta_critic_epochs: int = key(
        "the meta cost critic's regression epochs per meta-iteration on the meta-policy's own "
        "rollouts, pooled over the meta-batch (the paper); 0: one first-order gradient step on "
        "the adapted policies' rollouts",
        0,
        within="[0, inf)",
    )
    prefit_critics: bool = key("fit both critics on the first rollout before any step", False)
    pretrain_updates_per_epoch: int = key(
        "pretraining: 0 one update per rollout (as many env steps as C-MAML), 1 one per epoch",
        0,
        (0, 1),
    )
    finetune_lambda: str = key(
        "fine-tuning's multiplier: carry the initialisation's, or reset it to lambda_init",
        "carry",
        ("carry", "reset"),
    )
    finetune_cost_margin: float = key(
        "fine-tuning's multiplier aims at (1 - margin) d; runs are judged against d "
        "(docs/safety-development.md)",
        0.0,
        within="[0, 1)",
    )
    outer_kl: float = key(
        "trust-region: the outer step's KL bound on the meta-policy", 0.01, within="(0, 1)"
    )
    meta_multiplier_max: float | None = key(
        "the meta lambda's and eta's upper bound (null: 100 for a PID, unbounded for ascent); "
        "a PID's integral is clamped there too",
        None,
        within="(0, inf)",
    )
    meta_tasks: str = key(
        "the tasks meta-training draws from: train (every non-held-out task) or meta-train "
        "(without the validation tasks)",
        "train",
        ("train", "meta-train"),
    )
    meta_cost_margin: float = key(
        "meta-training's margin: the meta lambda, eta and the inner multiplier aim at "
        "(1 - margin) d",
        0.0,
        within="[0, 1)",
    )
    finetune_rl: dict = key(
        "RLConfig fields fine-tuning sets on top of the inner loop's, merged key by key (not "
        "the profile's own: algo, d, batch, seed)",
        factory=dict,
    )
    rl: dict = key(
        "the inner loop's RLConfig fields, nested (not the profile's own); an entry may carry "
        "its source: {pid_kp: {value: 0.5, source: ...}}",
        factory=dict,
    )
    # Levers of the meta-objective (docs/findings.md)
    meta_cost_adv: str = key(
        "the cost advantages in the meta-gradients: centred as GAE gives them, or "
        "standardised like the reward's",
        "centre",
        ("centre", "standardise"),
    )
    inner_obs_norm: str = key(
        "the inner steps' observation normaliser: adapt (each step moves it) or meta (they "
        "keep theta's, so the outer gradient is under theta's)",
        "adapt",
        ("adapt", "meta"),
    )
    meta_gradient: str = key(
        "the outer gradient: first-order; e-maml (plus meta_explore_coef x the pre-update "
        "sampling term); hessian (MAML's second-order term through the first inner step); "
        "full (both)",
        "first-order",
        ("first-order", "e-maml", "hessian", "full"),
    )
    meta_explore_coef: float = key("e-maml's weight on the sampling term", 1.0, within="[0, inf)")
    probe_steps: int = key(
        "the adaptability probe after meta-training: k = 1..probe_steps (0: none)",
        0,
        within="[0, inf)",
    )
    probe_seeds: int = key("the probe's seeds per task", 3, within="[1, inf)")
    probe_tasks: str = key(
        "the probe's task set ('': the validation tasks where meta-training leaves them out, "
        "else the held-out ones)",
        "",
    )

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
    try:  # every key by its type, range or choices (fieldspec: the metadata of its field)
        check_fields(prof)
    except ValueError as e:
        raise ValueError(f"profile {path}: {e}") from None
    if prof.probe_tasks:
        # env/ loads MuJoCo on import: a profile loads without it unless it names a task set
        from cmaml_ros.env.tasks import TASK_SETS

        if prof.probe_tasks not in TASK_SETS:
            raise ValueError(
                f"profile {path}: probe_tasks must be one of {', '.join(TASK_SETS)} or empty"
            )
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
