"""Policy, critics and observation normaliser.

The normaliser lives inside the policy (as buffers), so it travels with every copy and every
checkpoint of the policy: an adapted copy of a meta-policy sees the observations exactly as
the meta-policy does. Its statistics are frozen while an epoch is collected and updated once
after the epoch's update, so the log-probabilities recorded while acting are exactly the
ones the update recomputes.
"""

from __future__ import annotations

import math

import torch
from torch import nn

LOG_2PI = math.log(2 * math.pi)


class RunningNorm(nn.Module):
    """Running mean / variance of observations (float64, parallel-merge formula)."""

    def __init__(self, dim: int, clip: float = 10.0, eps: float = 1e-8):
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))
        self.clip = clip
        self.eps = eps
        self._cache: tuple[torch.Tensor, torch.Tensor] | None = None

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.numel())
        if x.shape[0]:
            self.merge(*self.batch_stats(x))

    @staticmethod
    def batch_stats(x: torch.Tensor) -> tuple[int, torch.Tensor, torch.Tensor]:
        x = x.reshape(x.shape[0], -1).to(torch.float64)
        return x.shape[0], x.mean(0), x.var(0, unbiased=False)

    @torch.no_grad()
    def merge(self, n: int, b_mean: torch.Tensor, b_var: torch.Tensor) -> None:
        """Fold in the statistics (count, mean, variance) of a batch seen elsewhere."""
        b_mean, b_var = b_mean.to(torch.float64), b_var.to(torch.float64)
        total = self.count + n
        delta = b_mean - self.mean
        self.mean += delta * n / total
        m2 = self.var * self.count + b_var * n + delta.square() * self.count * n / total
        self.var.copy_(m2 / total)
        self.count.copy_(total)
        self._cache = None

    def _load_from_state_dict(self, *args, **kwargs):
        super()._load_from_state_dict(*args, **kwargs)
        self._cache = None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self._cache is None:  # float32 shift and scale, rebuilt after each update
            inv_std = 1.0 / torch.sqrt(self.var + self.eps)
            self._cache = (self.mean.to(torch.float32), inv_std.to(torch.float32))
        shift, scale = self._cache
        return ((x.to(torch.float32) - shift) * scale).clamp_(-self.clip, self.clip)


def mlp(sizes: list[int], activation=nn.Tanh) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(activation())
    net = nn.Sequential(*layers)
    for i, m in enumerate(net):
        if isinstance(m, nn.Linear):  # orthogonal init, small last layer (as SB3 / OmniSafe)
            last = i == len(net) - 1
            nn.init.orthogonal_(m.weight, gain=0.01 if last else math.sqrt(2))
            nn.init.zeros_(m.bias)
    return net


class GaussianPolicy(nn.Module):
    """Diagonal Gaussian over actions: mean = MLP(normalised obs), state-independent log-std."""

    def __init__(
        self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (64, 64), log_std: float = 0.0
    ):
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, tuple(hidden)
        self.obs_norm = RunningNorm(obs_dim)
        self.mean_net = mlp([obs_dim, *hidden, act_dim])
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std)))

    def dist_params(self, obs_norm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-std for already-normalised observations (the log-std is a view of the
        parameter: `.clone()` it to keep the old distribution across an in-place step)."""
        return self.mean_net(obs_norm), self.log_std.expand(obs_norm.shape[0], -1)

    @torch.no_grad()
    def snapshot(self, obs_norm: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The current distribution's parameters, detached and copied (for KL to "old")."""
        mean, log_std = self.dist_params(obs_norm)
        return mean.clone(), log_std.clone()

    def log_prob(self, obs_norm: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        mean, log_std = self.dist_params(obs_norm)
        z = (act - mean) * torch.exp(-log_std)
        return -0.5 * (z.square() + LOG_2PI).sum(-1) - log_std.sum(-1)

    def entropy(self) -> torch.Tensor:
        return (0.5 * (1.0 + LOG_2PI) + self.log_std).sum()

    @torch.inference_mode()
    def act(self, obs: torch.Tensor, deterministic: bool = False, generator=None):
        """Actions for raw observations: (action, log_prob, normalised obs)."""
        obs_n = self.obs_norm(obs)
        mean = self.mean_net(obs_n)
        log_std = self.log_std.detach()
        # a = mean + std * eps, so z = (a - mean) / std is eps itself.
        eps = (
            torch.zeros_like(mean)
            if deterministic
            else torch.randn(mean.shape, generator=generator)
        )
        a = torch.addcmul(mean, torch.exp(log_std), eps)
        logp = -0.5 * (eps.square() + LOG_2PI).sum(-1) - log_std.sum()
        return a, logp, obs_n


def diag_gaussian_kl(
    mean_p: torch.Tensor, log_std_p: torch.Tensor, mean_q: torch.Tensor, log_std_q: torch.Tensor
) -> torch.Tensor:
    """KL(p || q) of diagonal Gaussians, per sample (summed over action dims)."""
    var_p, var_q = torch.exp(2 * log_std_p), torch.exp(2 * log_std_q)
    kl = log_std_q - log_std_p + (var_p + (mean_p - mean_q).square()) / (2 * var_q) - 0.5
    return kl.sum(-1)


class CriticPair(nn.Module):
    """The reward critic (index 0) and the cost critic (index 1), stored stacked.

    Two independent MLPs whose weights live in (2, ...) tensors, so one batched matmul per
    layer evaluates both and one optimiser step trains both: Adam is elementwise, so this is
    exactly two separately trained critics at half the Python overhead.
    """

    REWARD, COST = 0, 1

    def __init__(self, obs_dim: int, hidden: tuple[int, ...] = (64, 64)):
        super().__init__()
        self.obs_dim, self.hidden = obs_dim, tuple(hidden)
        sizes = [obs_dim, *hidden, 1]
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for i in range(len(sizes) - 1):
            self.weights.append(nn.Parameter(torch.empty(2, sizes[i], sizes[i + 1])))
            self.biases.append(nn.Parameter(torch.zeros(2, 1, sizes[i + 1])))
        for k in (0, 1):
            self.reset(k)

    @torch.no_grad()
    def reset(self, k: int) -> None:
        """Re-initialise one critic (e.g. a fresh reward critic for a new task)."""
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            gain = 1.0 if i == len(self.weights) - 1 else math.sqrt(2)
            m = torch.empty(w.shape[2], w.shape[1])
            nn.init.orthogonal_(m, gain=gain)
            w[k].copy_(m.T)
            b[k].zero_()

    @torch.no_grad()
    def copy_from(self, other: CriticPair, k: int) -> None:
        """Copy critic k of `other` into critic k of this pair."""
        for mine, theirs in zip(self.parameters(), other.parameters(), strict=True):
            mine[k].copy_(theirs[k])

    def forward(self, obs_norm: torch.Tensor) -> torch.Tensor:
        """(N, obs_dim) -> (2, N): reward values, cost values."""
        h = obs_norm.unsqueeze(0).expand(2, -1, -1)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, w)
            if i < last:
                h = torch.tanh(h)
        return h.squeeze(-1)

    @torch.no_grad()
    def clip_grad_norm_(self, max_norm: float) -> None:
        """Clip each critic's gradient norm separately (as two separate critics would be)."""
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        # Fast path: each critic's norm is at most the joint norm.
        if float(torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))) <= max_norm:
            return
        norms = torch.sqrt(sum(g.reshape(2, -1).square().sum(1) for g in grads))
        scale = torch.clamp(max_norm / (norms + 1e-6), max=1.0)
        for g in grads:
            g.mul_(scale.view(2, *([1] * (g.dim() - 1))))
