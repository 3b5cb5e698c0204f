"""The Lagrange multiplier of a cost constraint J_c <= d (OmniSafe `common/lagrange.py`)."""

from __future__ import annotations

import math

import torch


class Lagrange:
    """lambda >= 0, by projected gradient ascent on lambda * (J_c - d).

    As OmniSafe: the loss -lambda * (J_c - d) is minimised by an optimiser (Adam by default,
    lr 0.035, initial value 0.001), then lambda is clipped to [0, upper_bound]. lambda rises
    while the mean episode cost J_c exceeds the limit d and falls (to 0) while it does not.
    """

    def __init__(
        self,
        cost_limit: float,
        init: float = 0.001,
        lr: float = 0.035,
        optimizer: str = "adam",
        upper_bound: float = math.inf,
    ):
        if not math.isfinite(cost_limit) or cost_limit < 0:
            raise ValueError(f"cost limit d must be a finite number >= 0, got {cost_limit}")
        if init < 0 or lr <= 0:
            raise ValueError(f"lambda init must be >= 0 and lr > 0, got {init}, {lr}")
        self.cost_limit = float(cost_limit)
        self.upper_bound = upper_bound
        self.multiplier = torch.nn.Parameter(torch.tensor(float(init)))
        optimizers = {"adam": torch.optim.Adam, "sgd": torch.optim.SGD}
        if optimizer not in optimizers:
            raise ValueError(
                f"lambda optimizer must be one of {sorted(optimizers)}, got {optimizer!r}"
            )
        self.optimizer_name = optimizer
        self.optimizer = optimizers[optimizer]([self.multiplier], lr=lr)

    @property
    def value(self) -> float:
        return float(self.multiplier.detach())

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
            "multiplier": self.value,
            "cost_limit": self.cost_limit,
            "optimizer": self.optimizer.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        with torch.no_grad():
            self.multiplier.fill_(float(state["multiplier"]))
        self.cost_limit = float(state["cost_limit"])
        self.optimizer.load_state_dict(state["optimizer"])
