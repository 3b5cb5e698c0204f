"""An action-conditioned safety critic, trained offline: Q_risk(s, a) = P(a cost event within
the next H steps | state s, action a now).

Why a probability of a cost event within H steps, not the discounted cost over H: a filter
compares the risk of the commanded action with a threshold, and a probability has a meaning
a threshold can be set by (a chance), is judged on held-out data by a calibration curve and
ROC AUC (both defined for binary events), and does not depend on how costs are scaled. The
cost per step here is an indicator (a hazard or vase contact), so "an event within H" loses
little of the signal.

Labels come from recorded episodes (bags.dataset.Episode: obs_k, the command a_k answering
it, the cost of that action): y_k = 1 if any cost in steps k..k+H-1 of the same episode (an
episode ending sooner leaves the window short: what it saw). Whole episodes are held out
(every k-th), and the critic is judged on them: ROC AUC, the Brier score against the constant
predictor's (the training base rate), and a calibration table. A critic that does no better
than that constant predictor is refused (`poor_risk_reason`).

Files: safetensors + JSON (rl/checkpoint.py), with the world they were trained for (its name,
observation size, lidar layout): a filter refuses a critic of another world.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.nets import RunningNorm

KIND = "cmaml_ros.risk_critic"


class RiskError(ValueError):
    """Not enough data, a file that is not a risk critic, or a critic for another world."""


@dataclass
class RiskConfig:
    horizon: int = 10  # H: steps ahead a cost event counts
    epochs: int = 20
    lr: float = 1e-3
    batch_size: int = 512
    heldout_every: int = 5  # every 5th episode is held out
    max_steps: int = 2_000_000
    hidden: tuple[int, ...] = (64, 64)
    seed: int = 0
    calibration_bins: int = 10
    # "mlp": one net on the whole observation; "bins": one small net shared by every lidar
    # direction, its outputs pooled (BinRiskCritic)
    arch: str = "mlp"
    # "episode": every k-th episode is held out (its layouts were also trained on); "task":
    # every k-th layout's episodes are, so the held-out figures are a new layout's
    heldout_by: str = "episode"

    def validate(self) -> None:
        if not isinstance(self.horizon, int) or self.horizon < 1:
            raise RiskError(f"horizon must be an int >= 1, got {self.horizon!r}")
        if not isinstance(self.heldout_every, int) or self.heldout_every < 2:
            raise RiskError(f"heldout_every must be an int >= 2, got {self.heldout_every!r}")
        if not (self.epochs >= 1 and self.lr > 0 and self.batch_size >= 1):
            raise RiskError("epochs, lr and batch_size must be positive")
        if self.arch not in ARCHS:
            raise RiskError(f"arch must be one of {', '.join(ARCHS)}, got {self.arch!r}")
        if self.heldout_by not in ("episode", "task"):
            raise RiskError(f"heldout_by must be episode or task, got {self.heldout_by!r}")


def _mlp(width: int, hidden: tuple[int, ...]) -> nn.Sequential:
    """tanh layers of `hidden` widths on `width` inputs, then one logit."""
    layers = []
    for h in hidden:
        layers += [nn.Linear(width, h), nn.Tanh()]
        width = h
    return nn.Sequential(*layers, nn.Linear(width, 1))


class RiskCritic(nn.Module):
    """logit Q_risk(s, a): an MLP on [normalised obs, action] (tanh, as the project's critics)."""

    def __init__(self, obs_dim: int, act_dim: int = 2, hidden: tuple[int, ...] = (64, 64)):
        super().__init__()
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, tuple(hidden)
        self.obs_norm = RunningNorm(obs_dim)
        self.net = _mlp(obs_dim + act_dim, self.hidden)

    @classmethod
    def for_world(cls, obs_dim: int, hidden, num_bins: int) -> RiskCritic:
        """The critic for observations of `obs_dim` floats (ARCHS' one constructor)."""
        return cls(obs_dim, 2, hidden)

    def logit(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        x = torch.cat([self.obs_norm(obs.float()), act.float().clamp(-1.0, 1.0)], dim=-1)
        return self.net(x).squeeze(-1)

    @torch.no_grad()
    def risk(self, obs, act) -> np.ndarray:
        """P(cost event within H | s, a) for batches of obs (N, D) and actions (N, 2)."""
        o = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
        a = torch.as_tensor(np.asarray(act), dtype=torch.float32)
        return torch.sigmoid(self.logit(o, a)).numpy().astype(np.float64)

    @torch.no_grad()
    def platt_(self, a: float, b: float) -> None:
        """Fold a Platt scaling (a * logit + b) into the last layer."""
        self.net[-1].weight *= a
        self.net[-1].bias.mul_(a).add_(b)


class BinRiskCritic(RiskCritic):
    """logit Q_risk(s, a) as a soft maximum over the lidar's directions of one small net that
    every direction shares: its inputs are that direction's hazard and vase readings and its
    two neighbours', the direction itself (cos, sin), the robot's own motion (velocimeter and
    gyro, normalised) and the action. A danger is where an object is, relative to the robot,
    its motion and its command: the same wherever the layout puts the object. A net on the
    whole observation can also learn the layouts it was trained on (their lidar patterns and
    headings) and did (docs/safety.md, `scripts/risk_layouts.py`); this one sees no more than
    one direction at a time, and no heading."""

    SENSORS = slice(3, 9)  # velocimeter, gyro (env.config.OBS_SENSOR_NAMES order)

    def __init__(self, obs_dim: int, act_dim: int = 2, hidden=(64, 64), num_bins: int = 16):
        nn.Module.__init__(self)
        if obs_dim != 12 + 3 * num_bins:
            raise RiskError(f"obs of {obs_dim} floats is not 4 sensors and 3 lidars of {num_bins}")
        self.obs_dim, self.act_dim, self.hidden = obs_dim, act_dim, tuple(hidden)
        self.num_bins = num_bins
        self.obs_norm = RunningNorm(obs_dim)
        angle = 2 * math.pi * (torch.arange(num_bins, dtype=torch.float32) + 0.5) / num_bins
        self.register_buffer("direction", torch.stack([angle.cos(), angle.sin()], dim=1))
        self.net = _mlp(6 + 2 + 6 + act_dim, self.hidden)
        # the Platt scaling applies to the pooled logit (a soft maximum is not linear in the
        # directions' outputs, so it cannot be folded into the last layer as the MLP's is)
        self.register_buffer("platt", torch.tensor([1.0, 0.0]))

    @classmethod
    def for_world(cls, obs_dim: int, hidden, num_bins: int) -> BinRiskCritic:
        return cls(obs_dim, 2, hidden, num_bins)

    @torch.no_grad()
    def platt_(self, a: float, b: float) -> None:
        self.platt.copy_(torch.tensor([a * float(self.platt[0]), a * float(self.platt[1]) + b]))

    def logit(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        obs, nb = obs.float(), self.num_bins
        # the lidars read in [0, 1] (1 - distance / max): used as they are, so that every
        # direction's inputs share one scale
        objects = torch.stack([obs[:, 12 + nb : 12 + 2 * nb], obs[:, 12 + 2 * nb :]], dim=-1)
        near = torch.cat([objects.roll(1, 1), objects, objects.roll(-1, 1)], dim=-1)  # (N, nb, 6)
        own = torch.cat([self.obs_norm(obs)[:, self.SENSORS], act.float().clamp(-1.0, 1.0)], -1)
        x = torch.cat(
            [near, self.direction.expand(len(obs), nb, 2), own[:, None].expand(-1, nb, -1)], -1
        )
        pooled = torch.logsumexp(self.net(x).squeeze(-1), dim=1)
        return self.platt[0] * pooled + self.platt[1]


ARCHS = {"mlp": RiskCritic, "bins": BinRiskCritic}


def _every_kth(items: list, k: int, start: int, by_task: bool) -> tuple[list, list, int]:
    """(every k-th of `items` from index `start`, the rest, how many units there were): the
    units are the items themselves, or with `by_task` their layouts in the order first met,
    so that a layout's episodes go all one way."""
    if by_task:
        units = list(dict.fromkeys(x[3] for x in items))
        out = set(units[start::k])
        keys = [x[3] for x in items]
    else:
        units = list(range(len(items)))
        out = set(units[start::k])
        keys = units
    picked = [x for x, key in zip(items, keys, strict=True) if key in out]
    return picked, [x for x, key in zip(items, keys, strict=True) if key not in out], len(units)


def event_labels(cost: np.ndarray, horizon: int) -> np.ndarray:
    """y_k = 1 if any of cost[k], ..., cost[k + H - 1] is > 0 (within the episode)."""
    hit = (np.asarray(cost) > 0).astype(np.int64)
    csum = np.concatenate([[0], np.cumsum(hit)])
    k = np.arange(len(hit))
    return (csum[np.minimum(k + horizon, len(hit))] - csum[k] > 0).astype(np.float32)


def roc_auc(score: np.ndarray, label: np.ndarray) -> float:
    """The probability that a random positive scores above a random negative (ties: half);
    NaN with no positive or no negative. (The rank statistic written out: no scikit-learn
    for one formula.)"""
    score, label = np.asarray(score, dtype=np.float64), np.asarray(label) > 0.5
    n_pos, n_neg = int(label.sum()), int((~label).sum())
    if n_pos == 0 or n_neg == 0:
        return math.nan
    order = np.argsort(score, kind="mergesort")
    ranks = np.empty(len(score), dtype=np.float64)
    s = score[order]
    i = 0
    while i < len(s):  # average ranks over ties
        j = i
        while j + 1 < len(s) and s[j + 1] == s[i]:
            j += 1
        ranks[order[i : j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return float((ranks[label].sum() - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg))


def roc_points(score: np.ndarray, label: np.ndarray, points: int = 50) -> list[list[float]]:
    """[false-positive rate, true-positive rate] at `points` thresholds spanning the scores
    (for the ROC figure; roc_auc is the exact area)."""
    score, label = np.asarray(score, dtype=np.float64), np.asarray(label) > 0.5
    n_pos, n_neg = max(int(label.sum()), 1), max(int((~label).sum()), 1)
    out = [[1.0, 1.0]]
    for t in np.quantile(score, np.linspace(0, 1, points)):
        flagged = score > t
        out.append(
            [float((flagged & ~label).sum() / n_neg), float((flagged & label).sum() / n_pos)]
        )
    out.append([0.0, 0.0])
    return out


def plot_risk_report(report: dict, path: str | Path) -> Path:
    """The held-out calibration curve and ROC curve of a risk critic's report, as a PNG."""
    # matplotlib loads only for the figure (the critic itself does not need it)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # (after the backend is chosen)

    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 4), dpi=110)
    cal = [c for c in report["calibration_heldout"] if c["n"]]
    a.plot([0, 1], [0, 1], color="k", ls=":", lw=1, label="calibrated")
    a.plot([c["predicted"] for c in cal], [c["observed"] for c in cal], "o-", label="critic")
    for c in cal:
        a.annotate(str(c["n"]), (c["predicted"], c["observed"]), fontsize=6, alpha=0.6)
    a.set(xlabel="predicted risk", ylabel="observed event rate", xlim=(0, 1), ylim=(0, 1))
    a.set_title(f"calibration (held-out, H = {report['horizon']})", fontsize=9)
    a.legend(fontsize=7)
    roc = np.array(report["roc_heldout"])
    b.plot([0, 1], [0, 1], color="k", ls=":", lw=1, label="chance")
    b.plot(roc[:, 0], roc[:, 1], label=f"critic, AUC {report['roc_auc_heldout']:.3f}")
    b.set(xlabel="false-positive rate", ylabel="true-positive rate", xlim=(0, 1), ylim=(0, 1))
    b.set_title("ROC (held-out)", fontsize=9)
    b.legend(fontsize=7, loc="lower right")
    for ax in (a, b):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def calibration(prob: np.ndarray, label: np.ndarray, bins: int) -> list[dict]:
    """Per bin of predicted probability: its range, count, mean prediction and event rate."""
    edges = np.linspace(0.0, 1.0, bins + 1)
    idx = np.clip(np.digitize(prob, edges[1:-1]), 0, bins - 1)
    out = []
    for b in range(bins):
        m = idx == b
        out.append(
            {
                "lo": float(edges[b]),
                "hi": float(edges[b + 1]),
                "n": int(m.sum()),
                "predicted": float(prob[m].mean()) if m.any() else math.nan,
                "observed": float(label[m].mean()) if m.any() else math.nan,
            }
        )
    return out


def _arrays(episodes, horizon: int, max_steps: int):
    items, total = [], 0
    for ep in episodes:
        n = len(ep.cost)
        if n == 0 or total + n > max_steps:
            continue
        obs = np.asarray(ep.obs, dtype=np.float32)
        act = np.asarray(ep.action, dtype=np.float32)
        if obs.shape[0] != n or act.shape != (n, 2):
            raise RiskError(f"an episode's obs, actions and costs disagree in length ({n})")
        if not (np.isfinite(obs).all() and np.isfinite(act).all()):
            raise RiskError("an episode holds non-finite observations or actions")
        items.append((obs, act, event_labels(ep.cost, horizon), getattr(ep, "task", None)))
        total += n
    return items


def _pack(items):
    return (
        np.concatenate([x[0] for x in items]),
        np.concatenate([x[1] for x in items]),
        np.concatenate([x[2] for x in items]),
    )


def train_risk_critic(episodes: Iterable, cfg: RiskConfig, world: dict) -> tuple[dict, dict]:
    """Fit Q_risk on `episodes`; `world`: the world it is for (`world_signature`). Returns
    (checkpoint state, report with the held-out ROC AUC, Brier scores and calibration)."""
    cfg.validate()
    items = _arrays(episodes, cfg.horizon, cfg.max_steps)
    k, by_task = cfg.heldout_every, cfg.heldout_by == "task"
    # held out: every k-th episode, or every k-th layout's episodes (a new layout's figures)
    held, train, units = _every_kth(items, k, k - 1, by_task)
    if not train or not held:
        if by_task:
            raise RiskError(
                f"need episodes of at least {k} layouts to hold one in {k} out; the bags hold "
                f"{units}: record more tasks or hold out episodes (--heldout-by episode)"
            )
        raise RiskError(
            f"need at least {k} episodes (one in {k} is held out); the bags hold {len(items)}"
        )
    # a calibration fold from the training episodes (the held-out ones stay untouched for
    # the report): the epoch kept and the Platt scaling are chosen on it. Calibrating on the
    # training data itself, as this did first, left the critic overconfident on new
    # episodes (predicted 0.99 where 35% of held-out steps preceded an event, bags of the
    # gate switched off, docs/safety.md). Held out by layout, the fold is other layouts too:
    # it scales for a new one
    calib, fit, units = _every_kth(train, k, k - 2, by_task)
    if units < k:
        calib, fit = [], train
    obs, act, y = _pack(fit)
    h_obs, h_act, h_y = _pack(held)
    if obs.shape[1] != world["obs_dim"]:
        raise RiskError(f"the episodes' observations have {obs.shape[1]} floats, not the world's")
    torch.manual_seed(cfg.seed)
    critic = ARCHS[cfg.arch].for_world(obs.shape[1], cfg.hidden, world["lidar_num_bins"])
    critic.obs_norm.update(torch.as_tensor(obs))
    opt = torch.optim.Adam(critic.net.parameters(), lr=cfg.lr)
    base = float(y.mean())
    # class weights: events are rare; without them the fit learns the base rate
    pos_weight = torch.tensor((1.0 - base) / base if 0 < base < 1 else 1.0)
    loss_fn = nn.BCEWithLogitsLoss(pos_weight=pos_weight)
    o_t, a_t, y_t = (torch.as_tensor(x) for x in (obs, act, y))
    c_o, c_a, c_y = (torch.as_tensor(x) for x in _pack(calib or fit))
    gen = torch.Generator().manual_seed(cfg.seed)
    n = len(y)
    best, best_loss, epochs_run = None, math.inf, 0
    for epoch in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        for i in range(0, n, cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            loss = loss_fn(critic.logit(o_t[idx], a_t[idx]), y_t[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        # the epoch whose Platt-scaled log loss on the calibration fold is lowest
        with torch.no_grad():
            logits = critic.logit(c_o, c_a).numpy()
        scale = fit_platt(logits, c_y.numpy())
        ll = _log_loss(scale[0] * logits + scale[1], c_y.numpy())
        if ll < best_loss:
            best_loss, epochs_run = ll, epoch + 1
            best = ({k_: v.clone() for k_, v in critic.state_dict().items()}, scale)
    # the class weights shift the logits and the fit sharpens them: one slope and offset
    # (Platt scaling) on the calibration fold make the output a probability again
    state_dict, (a, b) = best
    critic.load_state_dict(state_dict)
    critic.platt_(a, b)
    p = critic.risk(h_obs, h_act)
    base_brier = float(np.mean((base - h_y) ** 2))
    report = {
        "horizon": cfg.horizon,
        "episodes_train": len(train),
        "episodes_heldout": len(held),
        "steps_train": int(n),
        "steps_calibration": len(c_y) if calib else 0,
        "epochs_kept": epochs_run,
        "steps_heldout": len(h_y),
        "heldout_by": cfg.heldout_by,
        "layouts_train": len({x[3] for x in train}),
        "layouts_heldout": len({x[3] for x in held}),
        "arch": cfg.arch,
        "event_rate_train": base,
        "event_rate_heldout": float(h_y.mean()),
        "roc_auc_heldout": roc_auc(p, h_y),
        "brier_heldout": float(np.mean((p - h_y) ** 2)),
        "brier_constant_heldout": base_brier,
        "calibration_heldout": calibration(p, h_y, cfg.calibration_bins),
        "roc_heldout": roc_points(p, h_y),
    }
    state = {
        "kind": KIND,
        "world": world,
        "horizon": cfg.horizon,
        "obs_dim": int(obs.shape[1]),
        "hidden": list(cfg.hidden),
        "arch": cfg.arch,
        "critic": critic.state_dict(),
        "report": report,
    }
    return state, report


def _log_loss(logits: np.ndarray, y: np.ndarray) -> float:
    z = np.asarray(logits, dtype=np.float64)
    return float(np.mean(np.logaddexp(0.0, z) - y * z))


def fit_platt(logits: np.ndarray, y: np.ndarray, iters: int = 100) -> tuple[float, float]:
    """(a, b) minimising the log loss of sigmoid(a * logit + b): Platt scaling, by Newton
    steps on the two parameters (damped: halved while a step does not lower the loss)."""
    x = np.asarray(logits, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    w = np.array([1.0, 0.0])
    loss = _log_loss(w[0] * x + w[1], y)
    for _ in range(iters):
        p = 1.0 / (1.0 + np.exp(-(w[0] * x + w[1])))
        g = np.array([np.sum((p - y) * x), np.sum(p - y)]) / len(x)
        r = p * (1 - p)
        h = np.array([[np.sum(r * x * x), np.sum(r * x)], [np.sum(r * x), np.sum(r)]]) / len(x)
        try:
            step = np.linalg.solve(h + 1e-9 * np.eye(2), g)
        except np.linalg.LinAlgError:
            break
        t = 1.0
        while t > 1e-4:
            cand = w - t * step
            new = _log_loss(cand[0] * x + cand[1], y)
            if new <= loss:
                break
            t /= 2
        if t <= 1e-4:  # no step lowers the loss: at the optimum
            break
        gained = loss - new
        w, loss = cand, new
        if gained < 1e-12:
            break
    return float(w[0]), float(w[1])


def poor_risk_reason(report: dict) -> str | None:
    """Why a risk critic must not be saved, or None: one that ranks held-out steps no better
    than chance (ROC AUC <= 0.5) or predicts them no better than the constant base rate
    (Brier score not below the constant predictor's) does no better than a constant."""
    auc = report.get("roc_auc_heldout", math.nan)
    if not math.isfinite(auc):
        return (
            "the held-out episodes hold no cost event (or only events), so no ranking can be "
            "judged: record episodes that meet hazards"
        )
    if auc <= 0.5:
        return f"its held-out ROC AUC is {auc:.3f} <= 0.5: it ranks risk no better than chance"
    if report["brier_heldout"] >= report["brier_constant_heldout"]:
        return (
            f"its held-out Brier score {report['brier_heldout']:.4f} is not below the constant "
            f"predictor's {report['brier_constant_heldout']:.4f}: it does no better than the "
            "base rate"
        )
    return None


def world_signature(cfg) -> dict:
    """What a risk critic must match to be used in a world (env.config.WorldConfig)."""
    return {
        "suite": cfg.name,
        "obs_dim": int(cfg.obs_dim),
        "lidar_num_bins": int(cfg.lidar_num_bins),
        "lidar_max_dist_m": float(cfg.lidar_max_dist_m),
        "goal_lidar": bool(cfg.goal_lidar),
    }


def save_risk_critic(path: str | Path, state: dict) -> Path:
    return checkpoint.save(path, state)


def load_risk_critic(path: str | Path, world: dict | None = None) -> RiskCritic:
    """The critic in `path`; with `world`, refused unless it was trained for that world."""
    state = checkpoint.load(path)
    if not isinstance(state, dict) or state.get("kind") != KIND:
        raise RiskError(f"{path} is not a risk critic written by `cmaml-ros train-critic`")
    if world is not None and state.get("world") != world:
        raise RiskError(
            f"{path} was trained for another world ({state.get('world')}), not this one ({world})"
        )
    arch = state.get("arch", "mlp")  # critics written before there was a choice: one MLP
    if arch not in ARCHS:
        raise RiskError(f"{path}: unknown critic architecture {arch!r}")
    bins = (state.get("world") or {}).get("lidar_num_bins", 16)
    critic = ARCHS[arch].for_world(int(state["obs_dim"]), tuple(state["hidden"]), int(bins))
    critic.load_state_dict(state["critic"])
    critic.horizon = int(state["horizon"])
    return critic
