"""The Lagrange multiplier's settings, checked without torch: `RLConfig.validate` (the CLI,
profiles, study files: `experiment status` has no use for torch) and the multipliers
themselves (`rl/lagrange.py`, as they are built) check them with these functions."""

from __future__ import annotations

import math

ASCENT_OPTIMIZERS = ("adam", "sgd")
PID_LAMBDA_MAX = 100.0  # the PID controller's cap on lambda when lambda_max is not set


def check_limit(cost_limit: float) -> float:
    if not math.isfinite(cost_limit) or cost_limit < 0:
        raise ValueError(f"cost limit d must be a finite number >= 0, got {cost_limit}")
    return float(cost_limit)


def check_window(window: int) -> int:
    if not isinstance(window, int) or window < 0:
        raise ValueError(f"cost window must be an int >= 0 (episodes), got {window!r}")
    return window


def check_ascent(init: float, lr: float, optimizer: str) -> None:
    """Gradient ascent (`Lagrange`)."""
    if init < 0 or lr <= 0:
        raise ValueError(f"lambda init must be >= 0 and lr > 0, got {init}, {lr}")
    if optimizer not in ASCENT_OPTIMIZERS:
        raise ValueError(
            f"lambda optimizer must be one of {sorted(ASCENT_OPTIMIZERS)} or 'pid', "
            f"got {optimizer!r}"
        )


def check_pid(kp, ki, kd, init, ema_p, ema_d, d_delay, upper_bound) -> None:
    """The PID controller (`PIDLagrange`)."""
    for name, v in (("kp", kp), ("ki", ki), ("kd", kd), ("init", init)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"PID {name} must be a finite number >= 0, got {v}")
    for name, v in (("ema_p", ema_p), ("ema_d", ema_d)):
        if not 0.0 <= v < 1.0:
            raise ValueError(f"PID {name} must be in [0, 1), got {v}")
    if not isinstance(d_delay, int) or d_delay < 1:
        raise ValueError(f"PID d_delay must be an int >= 1, got {d_delay!r}")
    if not upper_bound > 0:
        raise ValueError(f"lambda_max must be > 0, got {upper_bound}")


def check_config(cfg) -> None:
    """What `lagrange.make_lagrange(cfg)` would refuse, in the order it would."""
    check_limit(cfg.cost_target)
    if cfg.lambda_optimizer == "pid":
        check_pid(
            cfg.pid_kp, cfg.pid_ki, cfg.pid_kd, cfg.lambda_init, cfg.pid_ema_p, cfg.pid_ema_d,
            cfg.pid_d_delay, PID_LAMBDA_MAX if cfg.lambda_max is None else cfg.lambda_max,
        )  # fmt: skip
    else:
        check_ascent(cfg.lambda_init, cfg.lambda_lr, cfg.lambda_optimizer)
    check_window(cfg.cost_window)
