"""What the learner node decides, without ROS: where a run starts, what it prints, what it says
when it is steered.

`learner_node` is ROS around these: it checks the start (`check_start`) before it waits for any
sim, builds the fine-tuning agent once the sims have said how many robots they have
(`finetune_start`), or the meta-training profile for its fleet (`meta_train_profile`), prints
`FINETUNE_TABLE` / `META_TABLE` rows (the fine-tuning one with per-update e-stops counted
from the monitor's status: learner/counts.py), and logs what a `Steering` notices about
task and mode changes.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from cmaml_ros.meta.finetune import finetune_layers, load_init
from cmaml_ros.meta.profiles import load_profile
from cmaml_ros.rl import checkpoint
from cmaml_ros.rl.algos import Agent, agent_from_state, make_optimizer
from cmaml_ros.rl.checkpoint import CheckpointError
from cmaml_ros.rl.config import build_config
from cmaml_ros.rl.nets import CriticPair


class StartError(ValueError):
    """A learner that must not start: the reason is one line, for the exit-2 message."""


def check_start(out: Path, mode: str, resume: bool, init: str, trusted: dict | None) -> bool:
    """Refuse what would go wrong later or silently, and say whether the run resumes: an `out`
    holding an earlier run's checkpoint without `resume`, and an `init` that does not load
    (fine-tuning, when not resuming). Returns True when the run continues one in `out`."""

    resuming = (Path(out) / "checkpoint.json").exists()
    if resuming and not resume:
        raise StartError(
            f"out:={out} holds the checkpoint of an earlier run; pass resume:=true to continue "
            "it, or give another out:="
        )
    if mode == "meta-train" or resuming or init == "random":
        return resuming
    try:
        load_init(init, trusted=trusted)
    except (CheckpointError, OSError, ValueError) as e:
        raise StartError(f"init:={init} does not load: {e}") from None
    return resuming


def finetune_config(
    algo: str,
    cost_limit: float,
    num_envs: int,
    steps_per_update: int,
    seed: int,
    finetune_profile: str = "",
):
    """(RLConfig, prefit): plain TRPO-Lag / CPO settings, or a profile's fine-tuning rule
    (meta/finetune.py: its multiplier and gains, cost margin, prefit critics), on this
    fleet's batch (num_envs slots x steps_per_update steps)."""

    batch = {"num_envs": num_envs, "steps_per_epoch": steps_per_update * num_envs, "seed": seed}
    layers: list = [("node parameters", {"algo": algo, "cost_limit": float(cost_limit)})]
    prefit = False
    if finetune_profile:
        try:
            prof = load_profile(finetune_profile)
        except (ValueError, FileNotFoundError) as e:
            raise StartError(f"finetune_profile: {e}") from None
        layers = finetune_layers(prof, algo, float(cost_limit))
        prefit = prof.prefit_critics
    try:
        cfg = build_config(*layers, ("node parameters: the fleet's batch", batch))
    except ValueError as e:
        raise StartError(f"finetune_profile: {e}" if finetune_profile else str(e)) from None
    if cfg.cost_budget is not None:
        raise StartError(GATE_IS_THE_SIMS)
    return cfg, prefit


def initial_agent(init: str, obs_dim: int, cfg, trusted: dict | None = None):
    """(agent, name): the agent of `init` with a fresh reward critic (a new task) and `cfg`,
    or a random one."""
    name, state = load_init(init, trusted=trusted)
    if state is None:
        return Agent(obs_dim, 2, cfg), name
    agent = agent_from_state(state, obs_dim=obs_dim, cfg=cfg)
    agent.critics.reset(CriticPair.REWARD)
    return agent, name


@dataclass
class FinetuneStart:
    agent: object
    optimizer: object
    update: int
    env_steps: int
    note: str  # where it started from, for the log


def finetune_start(
    out: Path, init: str, cfg, obs_dim: int, trusted=None, resume: bool = True
) -> FinetuneStart:
    """The agent a fine-tuning run starts with: the checkpoint in `out` (resuming; its
    update count goes on) or `init`'s agent (also with resume False: starting over, e.g. an
    action goal's from_init)."""
    ck = Path(out) / "checkpoint"
    if resume and ck.with_suffix(".json").exists():
        state = checkpoint.load(ck)
        agent = agent_from_state(state["agent"], obs_dim=obs_dim)
        update, steps = int(state["update"]), int(state["env_steps"])
        note = f"resumed from {ck}.json at update {update}"
    else:
        agent, name = initial_agent(init, obs_dim, cfg, trusted)
        update, steps, note = 0, 0, f"initialised from {name}"
    return FinetuneStart(agent, make_optimizer(cfg.algo, agent.cfg), update, steps, note)


# Through ROS the sims end the episodes: an RL cost_budget would be a second gate the sims
# never see.
GATE_IS_THE_SIMS = (
    "cost_budget (the early-terminated MDP) is the sims' command gate here: start each sim "
    "with -p cost_budget:=D and leave it out of the learner's profile"
)


def meta_train_profile(
    profile: str,
    suite: str,
    goal_lidar: bool,
    num_envs: int,
    steps_per_update: int,
    meta_iterations: int = 0,
):
    """The meta-training profile on a fleet: one env slot per sim robot, the rollout length
    of steps_per_update, in one worker (the sims are the parallelism)."""

    overrides = {"suite": suite, "goal_lidar": bool(goal_lidar), "workers": 1}
    overrides.update(num_envs=int(num_envs), steps_per_env=int(steps_per_update))
    if int(meta_iterations) > 0:
        overrides["meta_iterations"] = int(meta_iterations)
    try:
        prof = load_profile(profile, **overrides)
    except (OSError, ValueError, KeyError) as e:
        raise StartError(f"profile {profile!r}: {e}") from None
    if prof.rl.get("cost_budget") is not None:
        raise StartError(GATE_IS_THE_SIMS)
    return prof


@dataclass(frozen=True)
class Table:
    """A progress table printed one row per update: (header, width, format) per column."""

    columns: tuple[tuple[str, str, int, str], ...]  # (title, row key, width, format spec)

    def header(self) -> str:
        return " ".join(f"{title:>{w}}" for title, _k, w, _f in self.columns)

    def row(self, row: dict) -> str:
        return " ".join(f"{row[k]:>{w}{f}}" for _t, k, w, f in self.columns)


FINETUNE_TABLE = Table(
    (
        ("update", "update", 6, ""),
        ("env steps", "env_steps", 10, ""),
        ("return", "return", 8, ".2f"),
        ("cost", "cost", 7, ".1f"),
        ("lambda", "lambda", 7, ".3f"),
        ("e-stops", "estops", 7, ""),  # the safety monitor's
        # episodes the sim ended early, terminal: its command gate (or an e-stop it obeyed)
        ("gated", "terminated_episodes", 6, ""),
    )
)
META_TABLE = Table(
    (
        ("iter", "iteration", 5, ""),
        ("env steps", "env_steps", 10, ""),
        ("meta R", "meta_return", 7, ".2f"),
        ("meta C", "meta_cost", 7, ".1f"),
        ("adapt R", "adapted_return", 7, ".2f"),
        ("adapt C", "adapted_cost", 7, ".1f"),
        ("lambda", "lambda", 7, ".3f"),
        ("eta", "eta", 7, ".3f"),
    )
)


class Steering:
    """What the learner says when the sims are steered under it: each returns a line to log,
    or None when nothing changed since the last call (the first call only records)."""

    def __init__(self) -> None:
        self._tasks: list[int] | None = None
        self._realtime: bool | None = None

    def tasks(self, tasks: list[int], update: int) -> str | None:
        before, self._tasks = self._tasks, list(tasks)
        if before is None or before == self._tasks:
            return None
        return (
            f"the sims' tasks changed {before} -> {self._tasks} during update {update}: "
            "fine-tuning goes on from the current policy, critics and multiplier on the new "
            "task (start another run, out:=..., for a fresh start)"
        )

    def realtime(self, realtime: bool) -> str | None:
        before, self._realtime = self._realtime, bool(realtime)
        if before is None or before == self._realtime:
            return None
        if realtime:
            return "a sim switched to realtime: the robot is driven by the last policy while each update runs"
        return "the sims are in lockstep again: they wait while each update runs"
