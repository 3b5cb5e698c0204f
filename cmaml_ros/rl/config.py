"""The safe RL hyper-parameters (`RLConfig`) and the algorithm names: no torch here, so the
CLI can take its defaults and choices from the dataclass without importing the optimisers."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

ALGOS = ("trpo", "trpo-lag", "cpo", "ppo", "ppo-lag")
CPO_UNITS = ("episode", "per-step", "horizon")  # CPO's constraint value c (rl/algos.py)
# The paper's cost limits d: 10 for CPO, 5 for the Lagrangian methods (Fig. TRPOLag_d5).
PAPER_COST_LIMITS = {"cpo": 10.0}


def paper_cost_limit(algo: str) -> float:
    return PAPER_COST_LIMITS.get(algo, RLConfig.cost_limit)


@dataclass
class RLConfig:
    """Hyper-parameters; defaults follow OmniSafe 0.5's TRPOLag / CPO / PPOLag configs."""

    algo: str = "trpo-lag"  # one of ALGOS
    cost_limit: float = 5.0  # d: the paper uses 5 for TRPO-Lag and 10 for CPO
    # A safety margin: the multiplier (and CPO's constraint) aims at (1 - cost_margin) d while
    # runs are still judged against d. A controller that holds the cost at its target keeps
    # only about half the epochs below it (docs/safety-development.md, round 3).
    cost_margin: float = 0.0
    num_envs: int = 20  # B: 20 envs x 1000 steps = one 1000-step episode per env per epoch
    steps_per_epoch: int = 20_000  # OmniSafe steps_per_epoch
    gamma: float = 0.99  # reward discount
    lam: float = 0.95  # GAE lambda, reward
    lam_c: float = 0.95  # GAE lambda, cost
    hidden: tuple[int, ...] = (64, 64)  # actor and critic MLPs, tanh
    log_std_init: float = 0.0  # state-independent log-std (OmniSafe GaussianLearningActor)
    target_kl: float = 0.01  # TRPO/CPO trust region
    cg_iters: int = 15  # conjugate gradient iterations
    cg_damping: float = 0.1  # F + damping * I
    fvp_subsample: int = 4  # every k-th sample in Fisher products (OmniSafe: 4 in CPO, 1 in TRPO)
    line_search_steps: int = 15  # TRPO backtracking tries (CPO: 20)
    line_search_decay: float = 0.8
    critic_lr: float = 1e-3  # Adam
    critic_iters: int = 10  # epochs over the batch per update
    critic_batch: int = 128  # minibatch size
    critic_l2: float = 0.001  # OmniSafe critic_norm_coef
    max_grad_norm: float = 40.0
    lambda_init: float = 0.001  # Lagrange multiplier (OmniSafe lagrange_cfgs)
    lambda_lr: float = 0.035
    lambda_optimizer: str = "adam"  # adam | sgd (gradient ascent) | pid (rl/lagrange.py)
    # PID Lagrangian gains (OmniSafe 0.5 CPPOPID defaults; Stooke et al. 2020)
    pid_kp: float = 0.1
    pid_ki: float = 0.01
    pid_kd: float = 0.01
    pid_d_delay: int = 10
    pid_ema_p: float = 0.95
    pid_ema_d: float = 0.95
    lambda_max: float | None = None  # None: unbounded for ascent, 100 for pid (OmniSafe)
    cost_window: int = 0  # J_c over the last n episodes (OmniSafe: a window); 0: this batch
    # CPO's constraint value c: "episode" J_c - d (OmniSafe 0.5's CPO; the default: on env1 at
    # d = 5 it kept the cost 4x lower than "per-step", (J_c - d) / episode length); docs/design.md.
    cpo_constraint_units: str = "episode"
    ppo_clip: float = 0.2  # PPO(-Lag)
    ppo_lr: float = 3e-4
    ppo_iters: int = 40  # OmniSafe PPOLag update_iters
    ppo_batch: int = 64
    ppo_target_kl: float = 0.02  # early stop of PPO epochs
    # --- fine-tuning safety rules (off by default: the behaviour before them) -----------------
    # TRPO-Lag's line search also refuses a step whose linearised cost change (episode length
    # x the change of the cost surrogate, the units of CPO's "per-step" constraint) would
    # take J_c above the target, or raise it when J_c is already above (CPO's test).
    cost_line_search: bool = False
    # The policy's log-std never exceeds this (bounded exploration): a loaded initialisation's
    # is clamped before its first rollout, and every update's after it; None: unbounded.
    log_std_max: float | None = None
    # TRPO-Lag: a rollout whose J_c exceeds d (the judged limit) is followed by a pure
    # recovery step down the cost surrogate (CPO's infeasible case), not a Lagrangian one.
    recovery_above_limit: bool = False
    seed: int = 0

    def validate(self) -> None:
        if self.algo not in ALGOS:
            raise ValueError(f"unknown algorithm {self.algo!r}; valid: {', '.join(ALGOS)}")
        if not math.isfinite(self.cost_limit) or self.cost_limit < 0:
            raise ValueError(f"cost limit must be a finite number >= 0, got {self.cost_limit}")
        if not 0.0 <= self.cost_margin < 1.0:
            raise ValueError(f"cost_margin must be in [0, 1), got {self.cost_margin!r}")
        if self.num_envs < 1 or self.steps_per_epoch < self.num_envs:
            raise ValueError(
                f"need num_envs >= 1 and steps_per_epoch >= num_envs, got {self.num_envs}, {self.steps_per_epoch}"
            )
        for name in ("gamma", "lam", "lam_c"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {v}")
        if not math.isfinite(self.log_std_init):
            raise ValueError(f"log_std_init must be finite, got {self.log_std_init}")
        if self.log_std_max is not None and not math.isfinite(self.log_std_max):
            raise ValueError(f"log_std_max must be finite or None, got {self.log_std_max}")
        if not self.target_kl > 0:
            raise ValueError(f"target_kl must be > 0, got {self.target_kl}")
        if self.lambda_optimizer not in ("adam", "sgd", "pid"):
            raise ValueError(
                f"lambda_optimizer must be adam, sgd or pid, got {self.lambda_optimizer!r}"
            )
        if self.cpo_constraint_units not in CPO_UNITS:
            raise ValueError(
                f"cpo_constraint_units must be one of {', '.join(CPO_UNITS)}, got {self.cpo_constraint_units!r}"
            )
        # torch loads only when this runs (the module imports without it)
        from cmaml_ros.rl.lagrange import make_lagrange

        make_lagrange(self)  # validates the multiplier's numbers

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
