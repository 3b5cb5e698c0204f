"""Task suites: the layout seeds whose goal lies inside the robot's forward arc.

The paper keeps, for each environment, "all seeds within this arc in the seed range of 0 to
300": the goal's bearing from the robot's initial heading is within +-70 degrees (a
140-degree arc). Each suite splits its tasks deterministically into meta-train and held-out
(fine-tuning) tasks: the paper's fine-tuning tasks (122, 233) are always held out, and each
other seed is held out when a salted SHA-256 of (suite, seed) falls below `heldout_fraction`.
The rule looks at one seed at a time, so a seed's side never changes when others do.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass

from cmaml_ros.env.config import WorldConfig, suite_config
from cmaml_ros.env.layout import sample_layout


class UnknownTaskError(ValueError):
    """A task id that is not in the suite."""


@dataclass(frozen=True)
class TaskSuite:
    name: str
    seeds: tuple[int, ...]
    train: tuple[int, ...]
    heldout: tuple[int, ...]

    @property
    def count(self) -> int:
        return len(self.seeds)

    def check(self, task: int) -> int:
        """`task` as an int if it is one of the suite's seeds, else a clear error."""
        if isinstance(task, bool) or not hasattr(task, "__index__"):
            raise UnknownTaskError(f"task id must be an int seed, got {task!r}")
        task = int(task)
        if task not in self._members:
            near = sorted(self.seeds, key=lambda s: abs(s - task))[:5]
            raise UnknownTaskError(
                f"task {task} is not in suite {self.name!r} ({self.count} tasks: the seeds in "
                f"0..300 whose goal is within the 140-degree arc); nearest valid ids: "
                f"{sorted(near)}; list all with `cmaml-ros tasks --suite {self.name}`"
            )
        return task

    @functools.cached_property
    def _members(self) -> frozenset[int]:
        return frozenset(self.seeds)

    def as_dict(self) -> dict:
        return {
            "suite": self.name,
            "count": self.count,
            "seeds": list(self.seeds),
            "train": list(self.train),
            "heldout": list(self.heldout),
        }


def in_arc(cfg: WorldConfig, seed: int) -> bool:
    return abs(sample_layout(cfg, seed).goal_bearing_deg) <= cfg.arc_half_angle_deg


def is_heldout(cfg: WorldConfig, seed: int) -> bool:
    if seed in cfg.paper_heldout_seeds:
        return True
    digest = hashlib.sha256(f"{cfg.split_salt}:{cfg.name}:{seed}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2**64 < cfg.heldout_fraction


@functools.cache
def _suite(cfg: WorldConfig) -> TaskSuite:
    lo, hi = cfg.seed_range
    if cfg.arc_half_angle_deg >= 180.0:  # every bearing is inside: no layout to sample
        seeds = tuple(range(lo, hi + 1))
    else:
        seeds = tuple(s for s in range(lo, hi + 1) if in_arc(cfg, s))
    heldout = tuple(s for s in seeds if is_heldout(cfg, s))
    held = set(heldout)
    train = tuple(s for s in seeds if s not in held)
    return TaskSuite(name=cfg.name, seeds=seeds, train=train, heldout=heldout)


def task_suite(suite: str | WorldConfig) -> TaskSuite:
    """The tasks of a suite (computed once per process, about 0.3 s)."""
    cfg = suite_config(suite)
    # The split and the arc do not depend on lidar settings: share one suite per layout.
    return _suite(cfg.replace(goal_lidar=True) if not cfg.goal_lidar else cfg)
