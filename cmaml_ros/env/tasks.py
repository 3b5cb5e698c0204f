"""Task suites: the layout seeds whose goal lies inside the robot's forward arc.

The paper keeps, for each environment, "all seeds within this arc in the seed range of 0 to
300": the goal's bearing from the robot's initial heading is within +-70 degrees (a
140-degree arc). Each suite splits its tasks deterministically into meta-train and held-out
(fine-tuning) tasks: the paper's fine-tuning tasks (122, 233) are always held out, and each
other seed is held out when a salted SHA-256 of (suite, seed) falls below `heldout_fraction`.
The rule looks at one seed at a time, so a seed's side never changes when others do.

The task sets of the protocol:
- `train`: every non-held-out task (what meta-training used before validation existed);
- `validation`: carved out of `train` by a second salted hash (`validation_fraction`); all
  tuning happens here; `meta_train` = `train` without them;
- `heldout`: the development set (tuned on in earlier rounds: not evidence any more);
- `test`: the in-arc seeds of `test_seed_range`, outside the suite's seed range: fresh
  layouts, run once on a frozen protocol;
- `test2`: the in-arc seeds of `test2_seed_range`, as fresh as `test` was, for a protocol
  frozen after `test` had been run (a test set is evidence only the first time);
- `safety-test`: the in-arc seeds of `safety_test_seed_range`, for the safety layer's frozen
  run (issue 47), as fresh again;
- `test3` and `safety-test2`: the in-arc seeds of `test3_seed_range` and
  `safety_test2_seed_range`, fresh again, for the frozen runs after those (issues 45, 47).
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass

from cmaml_ros.env.config import WorldConfig, suite_config
from cmaml_ros.env.layout import sample_layout


class UnknownTaskError(ValueError):
    """A task id that is not in the suite."""


# The named task sets and the TaskSuite field each reads ("dev" is the held-out set's other
# name). One table, so the CLI's --tasks names and task_set() cannot drift apart.
_TASK_SET_FIELDS = {
    "heldout": "heldout",
    "dev": "heldout",
    "validation": "validation",
    "test": "test",
    "test2": "test2",
    "safety-test": "safety_test",
    "test3": "test3",
    "safety-test2": "safety_test2",
    "train": "train",
    "meta-train": "meta_train",
    "all": "seeds",
}
TASK_SETS = tuple(_TASK_SET_FIELDS)

# The task sets of fresh layouts: a study that runs any of their tasks must be frozen first.
FRESH_SETS = ("test", "test2", "safety-test", "test3", "safety-test2")


@dataclass(frozen=True)
class TaskSuite:
    name: str
    seeds: tuple[int, ...]
    train: tuple[int, ...]
    heldout: tuple[int, ...]
    validation: tuple[int, ...] = ()
    test: tuple[int, ...] = ()
    test2: tuple[int, ...] = ()
    safety_test: tuple[int, ...] = ()
    test3: tuple[int, ...] = ()
    safety_test2: tuple[int, ...] = ()

    @property
    def meta_train(self) -> tuple[int, ...]:
        """The training tasks without the validation tasks."""
        held = set(self.validation)
        return tuple(s for s in self.train if s not in held)

    def task_set(self, name: str) -> tuple[int, ...]:
        """A named task set: train, meta-train, validation, heldout (= dev), test, test2,
        safety-test, test3, safety-test2, all."""
        if name not in _TASK_SET_FIELDS:
            raise UnknownTaskError(f"unknown task set {name!r}; one of {', '.join(TASK_SETS)}")
        tasks = getattr(self, _TASK_SET_FIELDS[name])
        if not tasks:
            raise UnknownTaskError(f"suite {self.name!r} has no {name} tasks")
        return tasks

    @property
    def count(self) -> int:
        return len(self.seeds)

    def check(self, task: int) -> int:
        """`task` as an int if it is one of the suite's seeds, else a clear error."""
        if isinstance(task, bool) or not hasattr(task, "__index__"):
            raise UnknownTaskError(f"task id must be an int seed, got {task!r}")
        task = int(task)
        if task not in self._members and task not in self.fresh_members:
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

    @functools.cached_property
    def fresh_members(self) -> frozenset[int]:
        """Every task of the FRESH_SETS (outside the suite's own seed range)."""
        return frozenset(t for name in FRESH_SETS for t in getattr(self, _TASK_SET_FIELDS[name]))

    def as_dict(self) -> dict:
        return {
            "suite": self.name,
            "count": self.count,
            "seeds": list(self.seeds),
            "train": list(self.train),
            "heldout": list(self.heldout),
            "validation": list(self.validation),
            "meta_train": list(self.meta_train),
            "test": list(self.test),
            "test2": list(self.test2),
            "safety_test": list(self.safety_test),
            "test3": list(self.test3),
            "safety_test2": list(self.safety_test2),
        }


def in_arc(cfg: WorldConfig, seed: int) -> bool:
    return abs(sample_layout(cfg, seed).goal_bearing_deg) <= cfg.arc_half_angle_deg


def _hash_below(salt: str, cfg: WorldConfig, seed: int, fraction: float) -> bool:
    digest = hashlib.sha256(f"{salt}:{cfg.name}:{seed}".encode()).digest()
    return int.from_bytes(digest[:8], "big") / 2**64 < fraction


def is_heldout(cfg: WorldConfig, seed: int) -> bool:
    return seed in cfg.paper_heldout_seeds or _hash_below(
        cfg.split_salt, cfg, seed, cfg.heldout_fraction
    )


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
    validation = tuple(
        s
        for s in train
        if s not in cfg.paper_heldout_seeds
        and _hash_below(cfg.validation_salt, cfg, s, cfg.validation_fraction)
    )
    test = _in_arc_range(cfg, cfg.test_seed_range)
    test2 = _in_arc_range(cfg, cfg.test2_seed_range)
    safety_test = _in_arc_range(cfg, cfg.safety_test_seed_range)
    test3 = _in_arc_range(cfg, cfg.test3_seed_range)
    safety_test2 = _in_arc_range(cfg, cfg.safety_test2_seed_range)
    return TaskSuite(
        cfg.name, seeds, train, heldout, validation, test, test2, safety_test, test3, safety_test2
    )


def _in_arc_range(cfg: WorldConfig, seed_range: tuple[int, int] | None) -> tuple[int, ...]:
    """The in-arc seeds of an inclusive range (a fresh test set); none for None."""
    if seed_range is None:
        return ()
    lo, hi = seed_range
    return tuple(s for s in range(lo, hi + 1) if in_arc(cfg, s))


def task_suite(suite: str | WorldConfig) -> TaskSuite:
    """The tasks of a suite (computed once per process, about 0.3 s)."""
    cfg = suite_config(suite)
    # The split and the arc do not depend on lidar settings: share one suite per layout.
    return _suite(cfg.replace(goal_lidar=True) if not cfg.goal_lidar else cfg)
