"""The Lagrange multiplier of a cost constraint J_c <= d: gradient ascent or a PID controller.

Two update rules behind one interface (`value`, `update(J_c)`, `update_from_episodes`,
`state_dict` / `load_state_dict`, `copy`):

- `Lagrange`: projected gradient ascent on lambda * (J_c - d) (OmniSafe `common/lagrange.py`:
  Adam, lr 0.035, init 0.001). lambda moves by at most ~lr per update, whatever the excess.
- `PIDLagrange`: Stooke, Achiam & Abbeel, "Responsive Safety in Reinforcement Learning by PID
  Lagrangian Methods", ICML 2020 (Algorithm 2), in OmniSafe's form
  (`common/pid_lagrange.py`): with the error e = J_c - d,
      I      <- clip(I + Ki * e, 0, lambda_max)       (never negative; anti-windup at the cap)
      P      <- a_p * P + (1 - a_p) * e               (EMA of the error)
      C      <- a_d * C + (1 - a_d) * J_c             (EMA of the cost)
      D       = max(0, C - C_{delay updates ago})     (only cost *increases* push lambda up)
      lambda  = clip(Kp * P + I + Kd * D, 0, lambda_max)
  I starts at the initial lambda, so lambda starts there. The proportional and derivative
  terms let lambda react within one update to a cost overshoot, which plain ascent cannot.

J_c: `update_from_episodes(costs)` keeps the last `window` episode costs (OmniSafe averages
its EpCost over a window of recent episodes) and uses their mean; window 0 uses the batch's.
All state is plain floats (JSON in checkpoints), and `state_dict` carries everything, so an
initialisation hands its multiplier, integral and filters on to fine-tuning.
"""

from __future__ import annotations

import collections
import copy
import math

import torch

from cmaml_ros.rl.multiplier_settings import (
    PID_LAMBDA_MAX,
    check_ascent,
    check_limit,
    check_pid,
    check_window,
)


class _Windowed:
    """The J_c window shared by both rules."""

    def _init_window(self, window: int) -> None:
        self.window = check_window(window)
        self.recent: collections.deque[float] = collections.deque(maxlen=max(window, 1))

    def observe_episodes(self, episode_costs, fallback: float) -> float:
        """J_c: the mean cost of the last `window` episodes (these appended first), or
        `fallback` (the batch's J_c) when the window is off or has no episode yet. The
        multiplier does not move (CPO takes its J_c from here)."""
        if self.window:
            self.recent.extend(float(c) for c in episode_costs)
        j_c = (
            float(sum(self.recent) / len(self.recent)) if self.window and self.recent else fallback
        )
        self.last_jc = j_c
        return j_c

    def update_from_episodes(self, episode_costs, fallback: float) -> float:
        """Update on observe_episodes' J_c."""
        return self.update(self.observe_episodes(episode_costs, fallback))

    def _window_state(self) -> dict:
        return {"window": self.window, "recent": list(self.recent)}

    def _load_window(self, state: dict) -> None:
        self._init_window(int(state.get("window", self.window)))
        self.recent.extend(float(c) for c in state.get("recent", []))


class Lagrange(_Windowed):
    """lambda >= 0, by projected gradient ascent on lambda * (J_c - d).

    As OmniSafe: the loss -lambda * (J_c - d) is minimised by an optimiser (Adam by default,
    lr 0.035, initial value 0.001), then lambda is clipped to [0, upper_bound]. lambda rises
    while the mean episode cost J_c exceeds the limit d and falls (to 0) while it does not.
    """

    kind = "ascent"

    def __init__(
        self,
        cost_limit: float,
        init: float = 0.001,
        lr: float = 0.035,
        optimizer: str = "adam",
        upper_bound: float = math.inf,
        window: int = 0,
    ):
        self.cost_limit = check_limit(cost_limit)
        check_ascent(init, lr, optimizer)
        self.upper_bound = upper_bound
        self.lr = lr
        self.multiplier = torch.nn.Parameter(torch.tensor(float(init)))
        optimizers = {"adam": torch.optim.Adam, "sgd": torch.optim.SGD}
        self.optimizer_name = optimizer
        self.optimizer = optimizers[optimizer]([self.multiplier], lr=lr)
        self._init_window(window)
        self.last_jc = math.nan

    @property
    def value(self) -> float:
        return float(self.multiplier.detach())

    def set_value(self, value: float) -> None:
        with torch.no_grad():
            self.multiplier.fill_(float(value))

    def update(self, mean_episode_cost: float) -> float:
        """One ascent step on the cost excess; returns the new lambda."""
        self.optimizer.zero_grad()
        loss = -self.multiplier * (float(mean_episode_cost) - self.cost_limit)
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            self.multiplier.clamp_(0.0, self.upper_bound)
        return self.value

    def state_dict(self) -> dict:
        return {
            "kind": self.kind,
            "multiplier": self.value,
            "cost_limit": self.cost_limit,
            # a deep copy: torch shares the state's tensors (e.g. Adam's step counter)
            "optimizer": copy.deepcopy(self.optimizer.state_dict()),
            **self._window_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.set_value(float(state["multiplier"]))
        self.cost_limit = float(state["cost_limit"])
        if "optimizer" in state:
            self.optimizer.load_state_dict(state["optimizer"])
        self._load_window(state)

    def copy(self) -> Lagrange:
        new = Lagrange(
            self.cost_limit, self.value, self.lr, self.optimizer_name, self.upper_bound, self.window
        )
        new.optimizer.load_state_dict(copy.deepcopy(self.optimizer.state_dict()))
        new.recent.extend(self.recent)
        return new


class PIDLagrange(_Windowed):
    """lambda from a PID controller on the cost excess (see the module docstring)."""

    kind = "pid"

    def __init__(
        self,
        cost_limit: float,
        init: float = 0.001,
        kp: float = 0.1,
        ki: float = 0.01,
        kd: float = 0.01,
        d_delay: int = 10,
        ema_p: float = 0.95,
        ema_d: float = 0.95,
        upper_bound: float = PID_LAMBDA_MAX,
        window: int = 0,
    ):
        self.cost_limit = check_limit(cost_limit)
        check_pid(kp, ki, kd, init, ema_p, ema_d, d_delay, upper_bound)
        self.kp, self.ki, self.kd = float(kp), float(ki), float(kd)
        self.d_delay, self.ema_p, self.ema_d = d_delay, float(ema_p), float(ema_d)
        self.upper_bound = float(upper_bound)
        self.integral = float(init)
        self.p_ema = 0.0
        self.cost_ema = 0.0
        self.cost_history: collections.deque[float] = collections.deque(
            [0.0] * d_delay, maxlen=d_delay
        )
        self._value = min(float(init), self.upper_bound)
        self._init_window(window)
        self.last_jc = math.nan

    @property
    def value(self) -> float:
        return self._value

    @property
    def multiplier(self) -> torch.Tensor:
        return torch.tensor(self._value)

    def set_value(self, value: float) -> None:
        """Set lambda (e.g. a meta lambda handed to an inner loop): the integral takes it, so
        the controller continues from there."""
        self._value = float(value)
        self.integral = float(value)

    def update(self, mean_episode_cost: float) -> float:
        j_c = float(mean_episode_cost)
        if not math.isfinite(j_c):
            return self._value  # no cost measured: hold
        error = j_c - self.cost_limit
        # Anti-windup: the integral stays in [0, lambda_max], so a lambda held at its bound
        # by a long excess starts falling as soon as the cost drops below d.
        self.integral = min(max(0.0, self.integral + self.ki * error), self.upper_bound)
        self.p_ema = self.ema_p * self.p_ema + (1.0 - self.ema_p) * error
        self.cost_ema = self.ema_d * self.cost_ema + (1.0 - self.ema_d) * j_c
        derivative = max(0.0, self.cost_ema - self.cost_history[0])
        out = self.kp * self.p_ema + self.integral + self.kd * derivative
        self._value = min(max(0.0, out), self.upper_bound)
        self.cost_history.append(self.cost_ema)
        return self._value

    def state_dict(self) -> dict:
        return {
            "kind": self.kind,
            "multiplier": self._value,
            "cost_limit": self.cost_limit,
            "integral": self.integral,
            "p_ema": self.p_ema,
            "cost_ema": self.cost_ema,
            "cost_history": list(self.cost_history),
            **self._window_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self._value = float(state["multiplier"])
        self.cost_limit = float(state["cost_limit"])
        if "integral" in state:  # a PID state; an ascent state carries only the value
            self.integral = float(state["integral"])
            self.p_ema = float(state["p_ema"])
            self.cost_ema = float(state["cost_ema"])
            hist = [float(c) for c in state["cost_history"]][-self.d_delay :]
            self.cost_history.clear()
            self.cost_history.extend([hist[0]] * (self.d_delay - len(hist)) + hist)
        else:
            self.integral = self._value
        self._load_window(state)

    def copy(self) -> PIDLagrange:
        new = PIDLagrange(
            self.cost_limit,
            self._value,
            self.kp,
            self.ki,
            self.kd,
            self.d_delay,
            self.ema_p,
            self.ema_d,
            self.upper_bound,
            self.window,
        )
        new.load_state_dict(self.state_dict())
        return new


Multiplier = Lagrange | PIDLagrange


def make_multiplier(
    kind: str,
    cost_limit: float,
    init: float,
    lr: float = 0.035,
    pid: tuple[float, float, float] = (0.1, 0.01, 0.01),
    pid_d_delay: int = 10,
    pid_ema: tuple[float, float] = (0.95, 0.95),
    upper_bound: float | None = None,
    window: int = 0,
) -> Multiplier:
    """`kind`: 'adam' or 'sgd' (gradient ascent with that optimiser) or 'pid'."""
    if kind == "pid":
        kp, ki, kd = pid
        return PIDLagrange(
            cost_limit,
            init,
            kp,
            ki,
            kd,
            pid_d_delay,
            *pid_ema,
            upper_bound=PID_LAMBDA_MAX if upper_bound is None else upper_bound,
            window=window,
        )
    return Lagrange(
        cost_limit,
        init,
        lr,
        kind,
        upper_bound=math.inf if upper_bound is None else upper_bound,
        window=window,
    )


def make_lagrange(cfg, init: float | None = None) -> Multiplier:
    """The multiplier an RLConfig (`cfg`) asks for (ascent or PID), starting at `init` or lambda_init."""
    return make_multiplier(
        cfg.lambda_optimizer,
        cfg.cost_target,
        cfg.lambda_init if init is None else init,
        lr=cfg.lambda_lr,
        pid=(cfg.pid_kp, cfg.pid_ki, cfg.pid_kd),
        pid_d_delay=cfg.pid_d_delay,
        pid_ema=(cfg.pid_ema_p, cfg.pid_ema_d),
        upper_bound=cfg.lambda_max,
        window=cfg.cost_window,
    )
