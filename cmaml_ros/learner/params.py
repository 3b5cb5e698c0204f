"""The learner node's parameters: one dataclass, declared from its fields (default, type,
description, range, choices); config/learner_node.yaml and docs/reference.md are generated
from it."""

from __future__ import annotations

from dataclasses import dataclass

from cmaml_ros.meta.variants import VARIANTS
from cmaml_ros.rl.config import PAPER_COST_LIMIT
from cmaml_ros.ros.params import param
from cmaml_ros.ros.sched import TIME_SLICE_US


@dataclass
class LearnerParams:
    """The learner's ROS parameters: declared from these fields (default, type, description,
    range, choices) and read back into one typed object (`ros.params.declare`);
    config/learner_node.yaml and docs/reference.md are generated from them."""

    mode: str = param(
        "finetune",
        "what the learner does (deploying a policy is the deploy node's: deploy_node)",
        choices=("meta-train", "finetune"),
    )
    namespaces: list = param([""], "sim namespaces ('' = root)")
    suite: str = param("env2", "the sims' task suite")
    goal_lidar: bool = param(False, "must match the sims")
    init: str = param("random", "run dir / init checkpoint / random")
    algo: str = param("trpo-lag", "finetune: the inner optimiser", choices=("trpo-lag", "cpo"))
    cost_limit: float = param(PAPER_COST_LIMIT, "d", lo=0.0)
    steps_per_update: int = param(2000, "env steps per sim per update", lo=1)
    updates: int = param(5, "number of updates; 0 = until Ctrl-C", lo=0)
    action: bool = param(
        False,
        "finetune: serve goals of the Finetune action on `finetune` (task, updates; feedback "
        "per update; cancel saves) instead of making `updates` updates at start",
    )
    signing_key: str = param(
        "",
        "an Ed25519 private key (cmaml-ros keys new) to sign every published policy and every "
        "checkpoint written with",
    )
    trusted_keys: str = param(
        "",
        "a file of trusted public keys: `init` must carry a signature by one of them ('': "
        "any valid checkpoint)",
    )
    out: str = param(
        "",
        "checkpoints and logs ('': a new runs/learner_YYYY_MM_DD-HH_MM_SS each run, as "
        "rosbag2 names its bags)",
    )
    resume: bool = param(
        False,
        "continue the run whose checkpoint is in `out` (false: such an `out` is refused; "
        "true without a checkpoint: a fresh run; needs `out`)",
    )
    timeout_s: float = param(5.0, "how long to wait for a sim frame")
    seed: int = param(0, "sampling seed")
    meta_algo: str = param("cmaml-trpo-lag", "meta-train: the algorithm", choices=tuple(VARIANTS))
    profile: str = param("smoke", "meta-train: profile name or YAML")
    finetune_profile: str = param(
        "",
        "finetune: adapt by this profile's fine-tuning rule (its multiplier and gains, cost "
        "margin, prefit critics), e.g. safe-quick; '' = plain TRPO-Lag settings",
    )
    meta_iterations: int = param(0, "meta-train: iterations (0 = the profile's)")
    discover_s: float = param(
        2.0, "namespaces ['*']: how long to look on the graph for nodes named sim"
    )
    min_sims: int = param(
        0,
        "namespaces ['*']: stop looking as soon as this many sims are found (0: look for all "
        "of discover_s)",
        lo=0,
    )
    act_during_update: str = param(
        "auto",
        "keep driving the sims while an update runs: auto (when a sim is realtime), true, false",
        choices=("auto", "true", "false"),
    )
    realtime_priority: int = param(
        0, "SCHED_FIFO priority of the acting loop, 1..99 (0: off; refused: a warning)", lo=0, hi=99
    )
    time_slice_us: int = param(
        TIME_SLICE_US,
        "the acting loop's fair-scheduler time slice in us, 100..100000 (Linux >= 6.12, no "
        "privilege needed; the update process keeps the kernel's): the loop may preempt "
        "CPU-bound work when it wakes (no effect measured here: docs/ros.md); 0: the kernel's",
    )
    trace: str = param(
        "", "write a per-tick trace (frames taken, commands sent, the update) to this CSV"
    )
    update_in: str = param(
        "process",
        "where an update runs while the sims are driven: process (its own, so it never takes "
        "the GIL from the acting loop) or thread",
        choices=("process", "thread"),
    )
