"""Offline value-critic training from recorded episodes (`cmaml-ros train-critic`).

The episodes come from experience bags (`bags.dataset.iter_episodes`: exactly what the
learner saw), so the meta cost critic can be fitted without running the robot again.
Targets: Monte-Carlo discounted returns-to-go of the recorded signal (cost or reward), or
TD(lambda) returns bootstrapped from the critic itself (rebuilt every round; truncated
episodes bootstrap from the value of their final observation, terminated ones from 0).
Whole episodes are held out (every k-th) and the explained variance of the critic against
their Monte-Carlo returns is reported.

The result is a checkpoint (safetensors + JSON): the `CriticPair` with the fitted head and
the observation normaliser it was fitted with. `apply_critic_init` loads it into an agent
as its cost (or reward) critic: into a fresh agent it brings its normaliser along; into an
agent whose normaliser already has statistics (a meta-trained initialisation) the critic's
first layer is re-expressed for that normaliser, exactly (away from the +-10 clip).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.nets import CriticPair, RunningNorm

KIND = "cmaml_ros.critic"
TARGETS = {"reward": CriticPair.REWARD, "cost": CriticPair.COST}


class OfflineError(ValueError):
    """Not enough data, or a critic file that does not fit."""


@dataclass
class CriticConfig:
    target: str = "cost"  # cost | reward
    method: str = "mc"  # mc | td
    gamma: float = 0.99
    lam: float = 0.95
    epochs: int = 30  # passes over the training transitions (per TD round: epochs // rounds)
    td_rounds: int = 5
    lr: float = 1e-3
    batch_size: int = 256
    heldout_every: int = 5  # every 5th episode is held out
    max_steps: int = 2_000_000  # transitions kept in memory (2M x 60 floats ~ 0.5 GB)
    hidden: tuple[int, ...] = (64, 64)
    seed: int = 0

    def validate(self) -> None:
        if self.target not in TARGETS:
            raise OfflineError(f"target must be cost or reward, got {self.target!r}")
        if self.method not in ("mc", "td"):
            raise OfflineError(f"method must be mc or td, got {self.method!r}")
        if not (0.0 < self.gamma <= 1.0 and 0.0 <= self.lam <= 1.0):
            raise OfflineError("gamma must be in (0, 1] and lambda in [0, 1]")
        if self.epochs < 1 or self.batch_size < 1 or self.heldout_every < 2:
            raise OfflineError("epochs and batch size must be >= 1, heldout_every >= 2")


def discounted_returns(signal: np.ndarray, gamma: float) -> np.ndarray:
    """sum_k gamma^k s_{t+k} within one episode (no bootstrap)."""
    out = np.zeros(len(signal), dtype=np.float64)
    acc = 0.0
    for t in range(len(signal) - 1, -1, -1):
        acc = signal[t] + gamma * acc
        out[t] = acc
    return out


def lambda_returns(
    signal: np.ndarray, values: np.ndarray, last_value: float, gamma: float, lam: float
) -> np.ndarray:
    """TD(lambda) returns of one episode: values[t] = V(s_t), last_value = V(s_T) (0 when the
    episode terminated)."""
    n = len(signal)
    out = np.zeros(n, dtype=np.float64)
    g = last_value
    for t in range(n - 1, -1, -1):
        next_v = values[t + 1] if t + 1 < n else last_value
        g = signal[t] + gamma * ((1 - lam) * next_v + lam * g)
        out[t] = g
    return out


@dataclass
class _Episodes:
    obs: np.ndarray  # (N, D) float32
    signal: np.ndarray  # (N,)
    starts: np.ndarray  # episode start offsets, (E + 1,) with N at the end
    final_obs: np.ndarray  # (E, D): each episode's last next_obs
    terminated: np.ndarray  # (E,) bool


def _gather(episodes, target: str, max_steps: int) -> tuple[list, int]:
    kept, n, dropped = [], 0, 0
    for e in episodes:
        if n + len(e) > max_steps:
            dropped += 1
            continue
        sig = e.cost if target == "cost" else e.reward
        kept.append((e.obs, np.asarray(sig, np.float64), e.next_obs[-1], bool(e.terminated[-1])))
        n += len(e)
    return kept, dropped


def _pack(items: list) -> _Episodes:
    lengths = [len(x[1]) for x in items]
    return _Episodes(
        obs=np.concatenate([x[0] for x in items]).astype(np.float32),
        signal=np.concatenate([x[1] for x in items]),
        starts=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        final_obs=np.stack([x[2] for x in items]).astype(np.float32),
        terminated=np.array([x[3] for x in items]),
    )


def _mc_targets(ep: _Episodes, gamma: float) -> np.ndarray:
    out = np.zeros(len(ep.signal))
    for a, b in zip(ep.starts[:-1], ep.starts[1:], strict=True):
        out[a:b] = discounted_returns(ep.signal[a:b], gamma)
    return out


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    var = float(np.var(target))
    return float("nan") if var == 0 else 1.0 - float(np.var(target - pred)) / var


class _Fitter:
    def __init__(self, cfg: CriticConfig, obs_dim: int, norm: RunningNorm):
        torch.manual_seed(cfg.seed)
        self.cfg, self.k, self.norm = cfg, TARGETS[cfg.target], norm
        self.critics = CriticPair(obs_dim, cfg.hidden)
        self.opt = torch.optim.Adam(self.critics.parameters(), lr=cfg.lr)
        self.gen = torch.Generator().manual_seed(cfg.seed)

    @torch.no_grad()
    def values(self, obs: np.ndarray) -> np.ndarray:
        out = [
            self.critics(self.norm(torch.as_tensor(obs[i : i + 65536])))[self.k].numpy()
            for i in range(0, len(obs), 65536)
        ]
        return np.concatenate(out) if out else np.zeros(0)

    def fit(self, x: torch.Tensor, y: torch.Tensor, epochs: int, val=None) -> float:
        """Minibatch regression; with val = (x, y) the weights of the epoch with the lowest
        validation error are kept (early stopping: few episodes overfit fast)."""
        n, loss = x.shape[0], float("nan")
        best, best_state = float("inf"), None
        for _ in range(epochs):
            perm = torch.randperm(n, generator=self.gen)
            for i in range(0, n, self.cfg.batch_size):
                idx = perm[i : i + self.cfg.batch_size]
                pred = self.critics(x[idx])[self.k]
                err = (pred - y[idx]).square().mean()
                self.opt.zero_grad()
                err.backward()
                self.opt.step()
                loss = float(err.detach())
            if val is not None:
                with torch.no_grad():
                    v_err = float((self.critics(val[0])[self.k] - val[1]).square().mean())
                if v_err < best:
                    best = v_err
                    best_state = {k: t.clone() for k, t in self.critics.state_dict().items()}
        if best_state is not None:
            self.critics.load_state_dict(best_state)
        return loss

    def td_targets(self, ep: _Episodes) -> np.ndarray:
        v = self.values(ep.obs)
        v_last = np.where(ep.terminated, 0.0, self.values(ep.final_obs))
        out = np.zeros(len(ep.signal))
        for e, (a, b) in enumerate(zip(ep.starts[:-1], ep.starts[1:], strict=True)):
            out[a:b] = lambda_returns(
                ep.signal[a:b], v[a:b], float(v_last[e]), self.cfg.gamma, self.cfg.lam
            )
        return out


def train_critic(episodes: Iterable, cfg: CriticConfig, progress=None) -> tuple[dict, dict]:
    """Fit a critic on `episodes` (bags.dataset.Episode-like: obs, reward, cost, next_obs,
    terminated). Returns (checkpoint state, report)."""
    cfg.validate()
    items, dropped = _gather(episodes, cfg.target, cfg.max_steps)
    heldout = items[cfg.heldout_every - 1 :: cfg.heldout_every]
    train = [x for i, x in enumerate(items) if (i + 1) % cfg.heldout_every]
    if len(train) < 1 or len(heldout) < 1:
        raise OfflineError(
            f"need at least {cfg.heldout_every} complete episodes (one is held out for every "
            f"{cfg.heldout_every}); the bags hold {len(items)}"
        )
    # Validation episodes for early stopping, taken from the training ones (never held out).
    val_items = train[cfg.heldout_every - 2 :: cfg.heldout_every] if len(train) >= 4 else []
    fit_items = [x for x in train if not any(x is v for v in val_items)]
    tr, ho = _pack(fit_items), _pack(heldout)
    obs_dim = tr.obs.shape[1]
    norm = RunningNorm(obs_dim)
    norm.update(torch.as_tensor(tr.obs))
    fitter = _Fitter(cfg, obs_dim, norm)
    x = norm(torch.as_tensor(tr.obs))
    val = None
    if val_items:
        va = _pack(val_items)
        val = (
            norm(torch.as_tensor(va.obs)),
            torch.as_tensor(_mc_targets(va, cfg.gamma), dtype=torch.float32),
        )
    if cfg.method == "mc":
        y = torch.as_tensor(_mc_targets(tr, cfg.gamma), dtype=torch.float32)
        loss = fitter.fit(x, y, cfg.epochs, val)
        if progress:
            progress(1, 1, loss)
    else:
        rounds = max(1, cfg.td_rounds)
        per = max(1, math.ceil(cfg.epochs / rounds))
        loss = float("nan")
        for r in range(rounds):
            y = torch.as_tensor(fitter.td_targets(tr), dtype=torch.float32)
            loss = fitter.fit(x, y, per, val if r == rounds - 1 else None)
            if progress:
                progress(r + 1, rounds, loss)
    mc_ho = _mc_targets(ho, cfg.gamma)
    ev_heldout = explained_variance(fitter.values(ho.obs), mc_ho)
    ev_train = explained_variance(fitter.values(tr.obs), _mc_targets(tr, cfg.gamma))
    steps_val = sum(len(x[1]) for x in val_items)
    report = {
        "target": cfg.target,
        "method": cfg.method,
        # the training episodes: those fitted on, and those that chose the epoch (validation)
        "episodes_train": len(train),
        "steps_train": len(tr.signal) + steps_val,
        "episodes_fit": len(fit_items),
        "steps_fit": len(tr.signal),
        "episodes_validation": len(val_items),
        "steps_validation": steps_val,
        "episodes_heldout": len(heldout),
        "steps_heldout": len(ho.signal),
        # the held-out Monte-Carlo targets' spread: 0 (all equal, e.g. no cost in any
        # held-out episode) leaves the explained variance undefined
        "heldout_target_std": float(np.std(mc_ho)) if len(mc_ho) else float("nan"),
        "heldout_target_mean": float(np.mean(mc_ho)) if len(mc_ho) else float("nan"),
        "episodes_skipped_over_max_steps": dropped,
        "explained_variance_heldout": ev_heldout,
        "explained_variance_train": ev_train,  # on the fitted episodes
        "final_loss": loss,
        "gamma": cfg.gamma,
        "lambda": cfg.lam if cfg.method == "td" else None,
    }
    state = {
        "kind": KIND,
        "target": cfg.target,
        "obs_dim": obs_dim,
        "hidden": list(cfg.hidden),
        "critics": fitter.critics.state_dict(),
        "obs_norm": norm.state_dict(),
        "report": report,
    }
    return state, report


def save_critic(path: str | Path, state: dict) -> Path:
    return checkpoint.save(path, state)


def load_critic(path: str | Path) -> dict:
    state = checkpoint.load(path)
    if not isinstance(state, dict) or state.get("kind") != KIND:
        raise OfflineError(f"{path} is not a critic written by `cmaml-ros train-critic`")
    return state


@torch.no_grad()
def apply_critic_init(agent, state: dict, target: str | None = None) -> str:
    """Load a trained critic into `agent` as its cost (or reward) critic; returns a note.

    The agent's policy normaliser decides the critic's input: a fresh one (no statistics yet)
    takes the critic's; otherwise the critic's first layer is rebased onto the agent's.
    """
    target = target or state["target"]
    if target != state["target"]:
        raise OfflineError(f"the critic was fitted to {state['target']}, not {target}")
    policy_norm: RunningNorm = agent.policy.obs_norm
    if int(state["obs_dim"]) != policy_norm.mean.numel():
        raise OfflineError(
            f"critic observation size {state['obs_dim']} != the agent's {policy_norm.mean.numel()}"
        )
    if tuple(state["hidden"]) != tuple(agent.critics.hidden):
        raise OfflineError(
            f"critic hidden sizes {state['hidden']} != the agent's {list(agent.critics.hidden)}"
        )
    src = CriticPair(int(state["obs_dim"]), tuple(state["hidden"]))
    src.load_state_dict(state["critics"])
    crit_norm = RunningNorm(int(state["obs_dim"]))
    crit_norm.load_state_dict(state["obs_norm"])
    k = TARGETS[target]
    if float(policy_norm.count) < 1.0:  # fresh: adopt the critic's normaliser as it is
        policy_norm.load_state_dict(crit_norm.state_dict())
        agent.critics.copy_from(src, k)
        return f"{target} critic loaded with its observation normaliser"
    # x_c = (x - m1) / s1 = x_p * (s2 / s1) + (m2 - m1) / s1, with x_p = (x - m2) / s2
    s1 = torch.sqrt(crit_norm.var + crit_norm.eps)
    s2 = torch.sqrt(policy_norm.var + policy_norm.eps)
    scale = (s2 / s1).to(torch.float32)
    shift = ((policy_norm.mean - crit_norm.mean) / s1).to(torch.float32)
    # Inputs that were constant in the critic's data reached it as 0 (its weights for them
    # learnt nothing): keep them at 0 rather than amplifying rounding by 1 / sqrt(eps).
    flat = crit_norm.var < 1e-6
    scale[flat], shift[flat] = 0.0, 0.0
    w0, b0 = src.weights[0][k], src.biases[0][k]  # (D, H), (1, H)
    b0 += shift @ w0
    w0 *= scale[:, None]
    agent.critics.copy_from(src, k)
    return f"{target} critic loaded, rebased onto the agent's observation normaliser"


def poor_fit_reason(report: dict) -> str | None:
    """Why a fitted critic should not be used as an initial critic, or None: its held-out
    explained variance below 0 means it predicts held-out returns worse than their mean."""
    ev = report.get("explained_variance_heldout", float("nan"))
    if not math.isfinite(ev):
        n, steps = report.get("episodes_heldout"), report.get("steps_heldout")
        std = report.get("heldout_target_std", float("nan"))
        if n == 0 or steps == 0:
            return "its held-out explained variance is undefined: there are no held-out steps"
        if std == 0:
            target = report.get("target", "signal")
            value = report.get("heldout_target_mean", float("nan"))
            return (
                f"its held-out explained variance is undefined: the {target} returns-to-go "
                f"of the {n} held-out episodes ({steps:,} steps) are all {value:g}, so they "
                f"cannot tell a good fit from a bad one (record episodes whose {target} "
                "varies, or hold out others with --heldout-every)"
            )
        if math.isfinite(std):
            return (
                "its held-out explained variance could not be computed: the critic's values "
                "on the held-out episodes are not finite"
            )
        return "its held-out explained variance could not be computed"
    if ev < 0:
        return (
            f"its held-out explained variance is {ev:.3f} < 0: it predicts the held-out "
            "episodes' returns worse than their mean"
        )
    return None
