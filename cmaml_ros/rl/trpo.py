"""The second-order core shared by TRPO, TRPO-Lag and CPO.

- `FisherVectorProduct`: F v for the policy at its current parameters, where F is the
  Hessian of the mean KL(pi_old || pi) of diagonal Gaussians. Analytically,
  F = J^T diag(1 / sigma^2) J / N for the mean network (J: Jacobian of the means) and
  2 I for the log-stds, so F v costs one forward-mode and one reverse-mode pass (no double
  backward).
- `conjugate_gradient`: solves F x = g.
- `backtracking_line_search`: shrinks a proposed step until an acceptance test passes.
- `cpo_step`: the CPO step from (g, b, c) and the solves H^-1 g, H^-1 b, with all cases.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import torch

from cmaml_ros.rl.nets import GaussianPolicy, diag_gaussian_kl


def policy_params(policy: GaussianPolicy) -> list[torch.nn.Parameter]:
    """The parameters TRPO steps: mean network, then log-std (this order is the flat layout)."""
    return [*policy.mean_net.parameters(), policy.log_std]


def flat_params(policy: GaussianPolicy) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in policy_params(policy)])


@torch.no_grad()
def set_flat_params(policy: GaussianPolicy, flat: torch.Tensor) -> None:
    i = 0
    for p in policy_params(policy):
        n = p.numel()
        p.copy_(flat[i : i + n].view_as(p))
        i += n


def flat_grad(
    value: torch.Tensor, policy: GaussianPolicy, retain_graph: bool = False
) -> torch.Tensor:
    grads = torch.autograd.grad(
        value, policy_params(policy), retain_graph=retain_graph, allow_unused=True
    )
    return torch.cat(
        [
            (torch.zeros_like(p) if g is None else g).reshape(-1)
            for g, p in zip(grads, policy_params(policy), strict=True)
        ]
    )


class FisherVectorProduct:
    """v -> (F + damping I) v at the policy's current parameters, for normalised obs.

    The mean network is a chain of Linear and Tanh layers (`nets.mlp`), so J v (forward
    mode) and J^T u (reverse mode) are written out as matmuls over the stored activations:
    no autograd graph, no double backward.
    """

    def __init__(self, policy: GaussianPolicy, obs_norm: torch.Tensor, damping: float = 0.1):
        self.damping = damping
        self.layers = list(policy.mean_net)
        if not all(isinstance(m, torch.nn.Linear | torch.nn.Tanh) for m in self.layers):
            raise TypeError("FisherVectorProduct needs a mean network of Linear and Tanh layers")
        self.linears = [m for m in self.layers if isinstance(m, torch.nn.Linear)]
        # Forward pass once: the input of every layer and the output of every Tanh.
        self.inputs: list[torch.Tensor] = []
        with torch.no_grad():
            h = obs_norm
            for m in self.layers:
                self.inputs.append(h)
                h = m(h)
        self.n_mean = sum(p.numel() for lin in self.linears for p in (lin.weight, lin.bias))
        self.weight = torch.exp(-2.0 * policy.log_std.detach()) / obs_norm.shape[0]  # 1/(N sigma^2)

    def _split(self, v: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        out, i = [], 0
        for lin in self.linears:
            w_n, b_n = lin.weight.numel(), lin.bias.numel()
            out.append((v[i : i + w_n].view_as(lin.weight), v[i + w_n : i + w_n + b_n]))
            i += w_n + b_n
        return out

    def __call__(self, v: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            dparams = iter(self._split(v[: self.n_mean]))
            # Forward mode: tangent of each layer's output.
            dh = None
            for m, x in zip(self.layers, self.inputs, strict=True):
                if isinstance(m, torch.nn.Linear):
                    dw, db = next(dparams)
                    t = x @ dw.T + db
                    dh = t if dh is None else t + dh @ m.weight.T
                else:  # tanh: output y = tanh(x); dy = (1 - y^2) dx
                    dh = dh * (1.0 - torch.tanh(x).square())
            g = dh * self.weight  # diag(1 / sigma^2) / N
            # Reverse mode: J^T g.
            grads: list[torch.Tensor] = []
            for m, x in zip(reversed(self.layers), reversed(self.inputs), strict=True):
                if isinstance(m, torch.nn.Linear):
                    grads.append(g.sum(0))  # bias
                    grads.append((g.T @ x).reshape(-1))  # weight
                    g = g @ m.weight
                else:
                    g = g * (1.0 - torch.tanh(x).square())
            fv_mean = torch.cat(grads[::-1])
            fv_log_std = 2.0 * v[self.n_mean :]
            return torch.cat([fv_mean, fv_log_std]) + self.damping * v


def conjugate_gradient(
    avp: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    iters: int = 15,
    tol: float = 1e-10,
) -> torch.Tensor:
    """Approximately solve A x = b for SPD A given only v -> A v."""
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = torch.dot(r, r)
    for _ in range(iters):
        if rr < tol:
            break
        ap = avp(p)
        alpha = rr / (torch.dot(p, ap) + 1e-12)
        x += alpha * p
        r -= alpha * ap
        rr_new = torch.dot(r, r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def mean_kl(
    policy: GaussianPolicy,
    obs_norm: torch.Tensor,
    old_mean: torch.Tensor,
    old_log_std: torch.Tensor,
):
    mean, log_std = policy.dist_params(obs_norm)
    return diag_gaussian_kl(old_mean, old_log_std, mean, log_std).mean()


def backtracking_line_search(
    policy: GaussianPolicy,
    step: torch.Tensor,
    accept: Callable[[], tuple[bool, dict]],
    max_steps: int = 15,
    decay: float = 0.8,
) -> tuple[int, float, dict]:
    """Try theta_old + decay^k * step for k = 0..max_steps-1 until `accept()` says yes.

    Leaves the policy at the accepted parameters (or at theta_old if none was accepted).
    Returns (number of the accepted try, 1-based, or 0; the step fraction taken; last stats).
    """
    theta_old = flat_params(policy)
    frac = 1.0
    stats: dict = {}
    for k in range(max_steps):
        set_flat_params(policy, theta_old + frac * step)
        ok, stats = accept()
        if ok:
            return k + 1, frac, stats
        frac *= decay
    set_flat_params(policy, theta_old)
    return 0, 0.0, stats


@dataclass
class CpoStep:
    direction: torch.Tensor
    case: (
        int  # 0 infeasible recovery, 1 infeasible w/ feasible part, 2 partly feasible, 3/4 feasible
    )
    lambda_star: float
    nu_star: float
    A: float
    B: float


def cpo_step(
    g: torch.Tensor,
    b: torch.Tensor,
    c: float,
    x: torch.Tensor,
    p: torch.Tensor,
    q: float,
    target_kl: float,
) -> CpoStep:
    """The CPO step (Achiam et al. 2017, appendix 10.2; OmniSafe's case numbering).

    Solves max_d g.d s.t. c + b.d <= 0 and d.H.d / 2 <= target_kl, given the ascent
    gradient g, the cost gradient b, x = H^-1 g, p = H^-1 b and q = g.H^-1.g; c < 0 means
    the constraint currently holds. The paper states the dual for min_d g.d; for the ascent
    form its r is -g.H^-1.b, which is `r_min` below (the optimum is checked against brute
    force in tests/test_rl_math.py).
    """
    delta = target_kl
    r = float(torch.dot(g, p))
    s = float(torch.dot(b, p))
    if float(torch.dot(b, b)) <= 1e-6 and c < 0:
        case, A, B = 4, 0.0, 0.0
    else:
        A = q - r * r / s
        B = 2 * delta - c * c / s
        if c < 0 and B < 0:
            case = 3  # the whole trust region is feasible
        elif c < 0 <= B:
            case = 2  # feasible now; the constraint boundary cuts the trust region
        elif c >= 0 and B >= 0:
            case = 1  # infeasible now, but part of the trust region is feasible
        else:
            case = 0  # no feasible point in the trust region: recover
    if case in (3, 4):
        alpha = math.sqrt(2 * delta / (q + 1e-8))
        return CpoStep(alpha * x, case, 1.0 / alpha, 0.0, A, B)
    if case == 0:
        nu = math.sqrt(2 * delta / (s + 1e-8))
        return CpoStep(-nu * p, case, 0.0, nu, A, B)

    r_min = -r

    def proj(v: float, lo: float, hi: float) -> float:
        return max(lo, min(hi, v))

    # Lambda_a: the constraint is active (nu > 0, lambda c - r_min > 0); Lambda_b: it is not.
    if c < 0:
        a_lo, a_hi, b_lo, b_hi = 0.0, r_min / c, r_min / c, math.inf
    else:
        bound = max(0.0, r_min / c) if c > 0 else 0.0
        a_lo, a_hi, b_lo, b_hi = bound, math.inf, 0.0, bound
    lam_a = proj(math.sqrt(max(A, 0.0) / B) if B > 0 else 0.0, a_lo, a_hi)
    lam_b = proj(math.sqrt(q / (2 * delta)), b_lo, b_hi)

    def f_a(lam):
        return -0.5 * (A / (lam + 1e-8) + B * lam) - r_min * c / (s + 1e-8)

    def f_b(lam):
        return -0.5 * (q / (lam + 1e-8) + 2 * delta * lam)

    lam = lam_a if f_a(lam_a) >= f_b(lam_b) else lam_b
    nu = max(0.0, lam * c - r_min) / (s + 1e-8)
    return CpoStep((x - nu * p) / (lam + 1e-8), case, lam, nu, A, B)
