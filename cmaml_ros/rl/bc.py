"""Cost-aware behaviour cloning from an exported dataset (`cmaml-ros offline-train`).

The offline safe-RL round trip of docs/bags.md: bags -> `bag export --format dsrl` -> a policy
trained offline on the HDF5 -> back on the robot through the deploy node. The dataset is read
the way OSRL reads DSRL's files: the keys `observations`, `actions`, `costs`, `terminals`,
`timeouts`, episodes split where `terminals | timeouts` is set (a tail without an end is left
out), an episode's cost the sum of its `costs`.

Why written here and not OSRL's: osrl-lib 0.1.0 pins torch ~= 1.13 and imports fast-safe-rl
(tianshou), and dsrl 0.1.0 pulls gym, pybullet and bullet-safety-gym; neither installs beside
this project's torch 2.13. Its simplest safe baseline is small enough to write: **BC-Safe**
(OSRL's `bc` with `bc_mode="safe"`) clones the behaviour of the episodes whose cost is within
d only, leaving out those the sim's gate ended (an e-stop is no safe behaviour, though the
gate caps its cost near d); `bc-all` clones every episode (the unsafe reference).

The policy is this project's GaussianPolicy (its observation normaliser fitted on the data it
learns from), trained by the actions' log-likelihood, and saved as an initialisation
(safetensors + JSON, `init.*`), so `eval`, `finetune` and the deploy node load it like any
other. Every 10th kept episode is held out for the reported validation error.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.algos import Agent, agent_state
from cmaml_ros.rl.config import build_config

ALGOS = ("bc-safe", "bc-all")
KEYS = ("observations", "actions", "costs", "rewards", "terminals", "timeouts")
MAX_STEPS = 20_000_000  # a bound on what one file may ask to load (about 5 GB of float32 obs)


class BCError(ValueError):
    """A dataset that cannot train the policy asked for (one line)."""


@dataclass
class BCConfig:
    algo: str = "bc-safe"
    cost_limit: float = 5.0
    epochs: int = 50
    batch: int = 256
    lr: float = 1e-3
    hidden: tuple[int, ...] = (64, 64)
    heldout_every: int = 10
    seed: int = 0

    def validate(self) -> None:
        if self.algo not in ALGOS:
            raise BCError(f"unknown algo {self.algo!r}; valid: {', '.join(ALGOS)}")
        if not (math.isfinite(self.cost_limit) and self.cost_limit >= 0):
            raise BCError(f"cost limit must be finite and >= 0, got {self.cost_limit}")
        for name in ("epochs", "batch", "heldout_every"):
            if int(getattr(self, name)) < 1:
                raise BCError(f"{name} must be >= 1")
        if not self.lr > 0:
            raise BCError(f"lr must be > 0, got {self.lr}")


def read_dsrl(path: str | Path) -> dict:
    """DSRL's arrays from `dataset.hdf5` (or a directory holding it), validated: every key
    present, one length, finite values, observations and actions 2-D."""
    import h5py  # the export extra, as for writing the file

    path = Path(path)
    if path.is_dir():
        path = path / "dataset.hdf5"
    if not path.is_file():
        raise BCError(f"{path}: no such file (give `bag export --format dsrl`'s dataset.hdf5)")
    try:
        with h5py.File(path, "r") as h:
            missing = [k for k in KEYS if k not in h]
            if missing:
                raise BCError(f"{path}: not a DSRL dataset (missing {', '.join(missing)})")
            n = h["observations"].shape[0]
            if n > MAX_STEPS:
                raise BCError(f"{path}: {n:,} steps, more than the {MAX_STEPS:,} read at once")
            data = {k: np.asarray(h[k][:]) for k in KEYS}
            if "gated" in h:  # this project's exports: the episodes the gate ended
                data["gated"] = np.asarray(h["gated"][:], bool)
            attrs = {k: (v.decode() if isinstance(v, bytes) else v) for k, v in h.attrs.items()}
    except OSError as e:
        raise BCError(f"{path}: not a readable HDF5 file ({e})") from None
    lengths = {k: len(v) for k, v in data.items()}
    if len(set(lengths.values())) != 1:
        raise BCError(f"{path}: the keys' lengths differ: {lengths}")
    obs, act = data["observations"], data["actions"]
    if obs.ndim != 2 or act.ndim != 2 or len(obs) == 0:
        raise BCError(f"{path}: observations {obs.shape} and actions {act.shape} must be 2-D")
    for k in ("observations", "actions", "costs", "rewards"):
        if not np.all(np.isfinite(data[k])):
            raise BCError(f"{path}: {k} holds non-finite values")
    data["attrs"] = attrs
    return data


def split_episodes(terminals: np.ndarray, timeouts: np.ndarray) -> list[slice]:
    """Episodes as OSRL's loader cuts them: each ends at a step with terminal or timeout."""
    ends = np.flatnonzero(np.asarray(terminals, bool) | np.asarray(timeouts, bool))
    if not len(ends):
        return []
    starts = np.concatenate([[0], ends[:-1] + 1])
    return [slice(int(s), int(e) + 1) for s, e in zip(starts, ends, strict=True)]


def select_episodes(data: dict, cfg: BCConfig) -> tuple[list[slice], dict]:
    """The episodes the algorithm clones, and counts for the report."""
    eps = split_episodes(data["terminals"], data["timeouts"])
    if not eps:
        raise BCError("the dataset has no complete episode (no terminal or timeout)")
    costs = np.array([float(data["costs"][s].sum()) for s in eps])
    rets = np.array([float(data["rewards"][s].sum()) for s in eps])
    # An episode the sim's gate ended (an e-stop) is not a safe one whatever cost it had
    # reached: its cost is cut at the gate. The export marks them (`gated`); DSRL's own
    # files have no such key, and then the cost alone decides.
    gated = np.zeros(len(eps), bool)
    if "gated" in data:
        gated = np.array([bool(np.asarray(data["gated"][s]).any()) for s in eps])
    safe = (costs <= cfg.cost_limit) & ~gated
    keep = safe if cfg.algo == "bc-safe" else np.ones(len(eps), bool)
    if not keep.any():
        raise BCError(
            f"no episode has cost <= d = {cfg.cost_limit:g} without an e-stop (costs "
            f"{costs.min():.1f}..{costs.max():.1f}, {int(gated.sum())} gated); BC-Safe has "
            "nothing to clone (bc-all clones every episode)"
        )
    info = {
        "episodes": len(eps),
        "episodes_kept": int(keep.sum()),
        "episodes_gated": int(gated.sum()),
        "steps_kept": int(sum(s.stop - s.start for s, k in zip(eps, keep, strict=True) if k)),
        "data_return_mean": float(rets.mean()),
        "data_cost_mean": float(costs.mean()),
        "kept_return_mean": float(rets[keep].mean()),
        "kept_cost_mean": float(costs[keep].mean()),
    }
    return [s for s, k in zip(eps, keep, strict=True) if k], info


def train_bc(data: dict, cfg: BCConfig, progress=None) -> tuple[Agent, dict]:
    """(agent with the cloned policy, report)."""
    cfg.validate()
    eps, info = select_episodes(data, cfg)
    held = eps[cfg.heldout_every - 1 :: cfg.heldout_every] if len(eps) >= cfg.heldout_every else []
    train = [s for s in eps if s not in held]

    def rows(sl):
        if not sl:
            return torch.zeros(0, data["observations"].shape[1]), torch.zeros(0, 2)
        o = np.concatenate([data["observations"][s] for s in sl])
        a = np.concatenate([data["actions"][s] for s in sl])
        return torch.as_tensor(o, dtype=torch.float32), torch.as_tensor(a, dtype=torch.float32)

    obs, act = rows(train)
    hobs, hact = rows(held)
    act, hact = act.clamp(-1.0, 1.0), hact.clamp(-1.0, 1.0)  # the sim's action box
    torch.manual_seed(cfg.seed)
    layer = {"cost_limit": cfg.cost_limit, "hidden": list(cfg.hidden), "seed": cfg.seed}
    rl = build_config(("offline-train", layer))
    agent = Agent(obs.shape[1], act.shape[1], rl)
    pol = agent.policy
    pol.obs_norm.update(obs)
    opt = torch.optim.Adam(pol.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    obs_n = pol.obs_norm(obs)
    hobs_n = pol.obs_norm(hobs)
    history = []
    for epoch in range(1, cfg.epochs + 1):
        perm = torch.randperm(len(obs_n), generator=gen)
        total = 0.0
        for i in range(0, len(perm), cfg.batch):
            idx = perm[i : i + cfg.batch]
            loss = -pol.log_prob(obs_n[idx], act[idx]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
        with torch.no_grad():
            mse = float((pol.mean_net(obs_n) - act).square().mean())
            hmse = float((pol.mean_net(hobs_n) - hact).square().mean()) if len(hobs) else None
        history.append({"epoch": epoch, "nll": total / len(perm), "mse": mse, "heldout_mse": hmse})
        if progress:
            progress(history[-1], cfg.epochs)
    # The mean action's error against predicting the data's mean action: whether it learned
    with torch.no_grad():
        ref = hact if len(hobs) else act
        const = float((ref - act.mean(0)).square().mean())
    report = {
        **info,
        "config": {**asdict(cfg), "hidden": list(cfg.hidden)},
        "steps_train": len(obs),
        "steps_heldout": len(hobs),
        "final": history[-1],
        "constant_mse": const,
        "history": history,
    }
    return agent, report


def save_policy(out: Path, agent: Agent, report: dict) -> Path:
    """The policy as an initialisation `out/init.*` (what eval, finetune and deploy read)."""
    out.mkdir(parents=True, exist_ok=True)
    algo = report["config"]["algo"]
    summary = {k: v for k, v in report.items() if k != "history"}
    return checkpoint.save(
        out / "init", {"agent": agent_state(agent), "algo": algo, "offline": summary}
    )
