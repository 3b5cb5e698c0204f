"""Experiment profiles (YAML, one file each under meta/profiles/): smoke, repro, paper."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import yaml

PROFILE_DIR = Path(__file__).parent / "profiles"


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
    outer_optimizer: str  # adam | sgd | reptile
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

    @property
    def steps_per_rollout(self) -> int:
        return self.num_envs * self.steps_per_env

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def available() -> list[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.yaml"))


def load_profile(name_or_path: str | Path, **overrides) -> Profile:
    """A profile by name (smoke, repro, paper) or YAML path; unknown or missing keys are errors."""
    path = Path(name_or_path)
    if not path.suffix:
        path = PROFILE_DIR / f"{name_or_path}.yaml"
    if not path.is_file():
        raise ValueError(f"unknown profile {name_or_path!r}; available: {', '.join(available())}")
    try:
        raw = yaml.safe_load(path.read_text())
    except yaml.YAMLError as e:
        raise ValueError(f"profile {path} is not valid YAML: {e}") from None
    if not isinstance(raw, dict):
        raise ValueError(f"profile {path} must be a mapping")
    values = {
        k: (v["value"] if isinstance(v, dict) and "value" in v else v) for k, v in raw.items()
    }
    values.update(overrides)
    names = {f.name for f in dataclasses.fields(Profile)}
    unknown, missing = sorted(set(values) - names), sorted(names - set(values))
    if unknown or missing:
        raise ValueError(f"profile {path}: unknown keys {unknown}, missing keys {missing}")
    prof = Profile(**values)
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
    if prof.outer_optimizer not in ("adam", "sgd", "reptile"):
        raise ValueError(f"profile {path}: outer_optimizer must be adam, sgd or reptile")
    if prof.cost_limit < 0:
        raise ValueError(f"profile {path}: cost_limit must be >= 0")
    return prof
