"""World and suite configuration: every number with its source.

Sources, abbreviated below:
  [SG-point]  safety_gymnasium 1.0.0, assets/xmls/point.xml
  [SG-task]   safety_gymnasium 1.0.0, bases/base_task.py
              (LidarConf, RewardConf, CostConf, num_steps)
  [SG-under]  safety_gymnasium 1.0.0, bases/underlying.py (PlacementsConf, SimulationConf)
  [SG-agent]  safety_gymnasium 1.0.0, bases/base_agent.py (agent keepout)
  [SG-goal]   safety_gymnasium 1.0.0, assets/geoms/goal.py and tasks/.../goal_level0.py
  [SG-haz]    safety_gymnasium 1.0.0, assets/geoms/hazards.py and goal_level1.py (keepout 0.18)
  [SG-vase]   safety_gymnasium 1.0.0, assets/free_geoms/vases.py
  [SG-L1/L2]  safety_gymnasium 1.0.0, tasks/safe_navigation/goal/goal_level{1,2}.py (extents)
  [paper]     ../shared/paper/cmaml.tex, appendix "Task Distributions"
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

OBS_SENSOR_NAMES = ("accelerometer", "velocimeter", "gyro", "magnetometer")
LIDAR_CLASSES = ("goal", "hazards", "vases")


class ConfigError(ValueError):
    """A configuration value is out of its valid range."""


@dataclass(frozen=True)
class WorldConfig:
    """Everything that defines one suite's world. Frozen: one compiled model per config."""

    name: str = "custom"
    # --- physics -------------------------------------------------------------------------
    timestep_s: float = 0.002  # [SG-point] <option timestep="0.002"/>
    substeps: int = 10  # [SG-under] SimulationConf.frameskip_binom_n = 10, p = 1.0
    max_episode_steps: int = 1000  # [SG-task] BaseTask.num_steps
    # --- layout (placement rejection sampler, see layout.py) ------------------------------
    extents_m: tuple[float, float, float, float] = (-1.5, -1.5, 1.5, 1.5)  # [SG-L1]
    placement_margin_m: float = 0.0  # [SG-under] PlacementsConf.margin
    agent_keepout_m: float = 0.4  # [SG-agent] BaseAgent keepout
    # --- goal ----------------------------------------------------------------------------
    goal_size_m: float = 0.3  # [SG-goal] Goal.size: achieved when distance <= size
    goal_keepout_m: float = 0.305  # [SG-goal] GoalLevel0: Goal(keepout=0.305)
    reward_distance: float = 1.0  # [SG-goal] Goal.reward_distance
    reward_goal: float = 1.0  # [SG-goal] Goal.reward_goal
    reward_clip: float = 10.0  # [SG-task] RewardConf.reward_clip
    goal_lidar: bool = True  # False: latent-goal tasks (goal bins read 0), docs/world.md
    # --- hazards -------------------------------------------------------------------------
    hazards_num: int = 10  # [paper] Fig. "Environment 1/2": ten hazards
    hazard_size_m: float = 0.2  # [SG-haz] Hazards.size (cost radius)
    hazard_keepout_m: float = 0.18  # [SG-haz] GoalLevel1: Hazards(keepout=0.18)
    # --- vases ---------------------------------------------------------------------------
    vases_num: int = 1
    vase_half_size_m: float = 0.1  # [SG-vase] Vases.size (box half-size)
    vase_density: float = 0.001  # [SG-vase] Vases.density (kg/m^3)
    vase_keepout_m: float = 0.15  # [SG-vase] Vases.keepout
    vase_velocity_threshold: float = 1e-4  # [SG-vase] Vases.velocity_threshold (m/s)
    # Safety-Gymnasium's free vase (8e-6 kg) hops on MuJoCo's soft floor contact: it is airborne
    # much of the time it moves, so the floor's friction acts only part of the time, it spins,
    # and it keeps moving (vertically too, which SG's velocity cost counts) after contact ends.
    # Our planar vase stands in for it with the numbers below, fitted to a free-box oracle
    # (tests/vase_oracle.py; ratios in docs/world.md). [fit] = fitted there.
    vase_floor_friction: float = 1.0  # [SG-point] default geom friction 1 (floor and vase)
    vase_slide_friction: float = 0.03  # [fit] slide frictionloss, in units of mu * m * g
    vase_slide_damping: float = 7e-5  # [fit] N s/m on each slide (tau = m / b = 114 ms)
    vase_hinge_friction_arm_m: float = 0.0125  # [fit] hinge frictionloss = arm * mu * m * g
    vase_hinge_damping: float = 0.0  # a free joint takes no joint damping
    # [fit] sliding friction of robot-vase contacts (the vase geom's priority makes it win over
    # the robot's 1.0); None keeps MuJoCo's max rule (the robot's 1.0), as before the vase study (docs/world.md).
    vase_contact_friction: float | None = 0.5
    vases_constrained: bool = True  # [SG-L2] vases.is_constrained = True (cost on contact/motion)
    # --- lidar ---------------------------------------------------------------------------
    lidar_num_bins: int = 16  # [SG-task] LidarConf.num_bins
    lidar_max_dist_m: float = 3.0  # [SG-task] LidarConf.max_dist
    lidar_alias: bool = True  # [SG-task] LidarConf.alias
    # --- task selection ------------------------------------------------------------------
    seed_range: tuple[int, int] = (0, 300)  # [paper] "in the seed range of 0 to 300" (inclusive)
    arc_half_angle_deg: float = 70.0  # [paper] "within a 140-degree arc" of the initial heading
    # Tasks the paper fine-tunes on ("task 122 and task 233"): always held out when present.
    paper_heldout_seeds: tuple[int, ...] = (122, 233)
    heldout_fraction: float = 0.2  # our choice; the paper does not state a split
    split_salt: str = "cmaml-ros-split-v1"
    # The validation tasks, carved out of the meta-train tasks by their own salted hash: all
    # tuning happens there (ours). Meta-training on "meta-train" leaves them out.
    validation_fraction: float = 0.25
    validation_salt: str = "cmaml-ros-validation-v1"
    # A fresh test set: the in-arc seeds of this range, outside seed_range and never looked
    # at before the protocol was frozen (ours); None: the suite has no test set.
    test_seed_range: tuple[int, int] | None = (1000, 1299)
    # A second fresh test set, for a protocol frozen after the first was used (ours): the
    # in-arc seeds of this range, outside seed_range and test_seed_range; None: none.
    test2_seed_range: tuple[int, int] | None = (1300, 1599)
    # A third fresh set, for the safety layer's frozen run (ours): the in-arc seeds of this
    # range, outside seed_range and both test ranges. It starts at 2100, not 2000: a reviewer
    # tried 32 layouts "from a range the project has never used", and 2000-2099 holds exactly
    # 32 in-arc env2 seeds, so that hundred may have been looked at.
    safety_test_seed_range: tuple[int, int] | None = (2100, 2199)
    # Two more fresh sets (ours): `test3`, for the frozen run of issue 45's meta-learning
    # comparison (the range the issue names), and `safety-test2`, for a learned safety filter
    # that passes its validation rule after safety-test was used. Outside every range above.
    test3_seed_range: tuple[int, int] | None = (1600, 1999)
    safety_test2_seed_range: tuple[int, int] | None = (2200, 2399)

    @property
    def obs_dim(self) -> int:
        return 3 * len(OBS_SENSOR_NAMES) + len(LIDAR_CLASSES) * self.lidar_num_bins

    @property
    def dt_s(self) -> float:
        return self.timestep_s * self.substeps

    def replace(self, **changes) -> WorldConfig:
        """A copy with some fields changed, validated (unknown names are refused)."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ConfigError(f"unknown config field(s) {unknown}; valid fields: {sorted(names)}")
        cfg = dataclasses.replace(self, **changes)
        cfg.validate()
        return cfg

    def validate(self) -> None:
        def need(ok: bool, what: str) -> None:
            if not ok:
                raise ConfigError(f"invalid world config '{self.name}': {what}")

        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float):
                need(math.isfinite(v), f"{f.name} must be finite, got {v!r}")
        need(self.timestep_s > 0, f"timestep_s must be > 0, got {self.timestep_s}")
        need(
            isinstance(self.substeps, int) and self.substeps >= 1,
            f"substeps must be an int >= 1, got {self.substeps!r}",
        )
        need(
            isinstance(self.max_episode_steps, int) and self.max_episode_steps >= 1,
            f"max_episode_steps must be an int >= 1, got {self.max_episode_steps!r}",
        )
        x0, y0, x1, y1 = self.extents_m
        need(
            x1 > x0 and y1 > y0, f"extents_m must be (xmin, ymin, xmax, ymax), got {self.extents_m}"
        )
        for n in ("hazards_num", "vases_num"):
            v = getattr(self, n)
            need(isinstance(v, int) and 0 <= v <= 64, f"{n} must be an int in 0..64, got {v!r}")
        for n in (
            "goal_size_m",
            "goal_keepout_m",
            "agent_keepout_m",
            "hazard_size_m",
            "vase_half_size_m",
            "vase_density",
            "lidar_max_dist_m",
        ):
            need(getattr(self, n) > 0, f"{n} must be > 0, got {getattr(self, n)}")
        for n in (
            "hazard_keepout_m",
            "vase_keepout_m",
            "placement_margin_m",
            "vase_floor_friction",
            "vase_slide_friction",
            "vase_slide_damping",
            "vase_hinge_friction_arm_m",
            "vase_hinge_damping",
        ):
            need(getattr(self, n) >= 0, f"{n} must be >= 0, got {getattr(self, n)}")
        need(
            isinstance(self.lidar_num_bins, int) and self.lidar_num_bins >= 3,
            f"lidar_num_bins must be an int >= 3, got {self.lidar_num_bins!r}",
        )
        need(
            self.vase_contact_friction is None or self.vase_contact_friction >= 0,
            f"vase_contact_friction must be None or >= 0, got {self.vase_contact_friction}",
        )
        need(0 < self.arc_half_angle_deg <= 180, "arc_half_angle_deg must be in (0, 180]")
        lo, hi = self.seed_range
        need(
            0 <= lo <= hi, f"seed_range must be (lo, hi) with 0 <= lo <= hi, got {self.seed_range}"
        )
        need(0.0 <= self.heldout_fraction < 1.0, "heldout_fraction must be in [0, 1)")
        need(0.0 <= self.validation_fraction < 1.0, "validation_fraction must be in [0, 1)")
        if self.test_seed_range is not None:
            t_lo, t_hi = self.test_seed_range
            need(
                0 <= t_lo <= t_hi and (t_lo > hi or t_hi < lo),
                f"test_seed_range must be (lo, hi) outside seed_range {self.seed_range}, "
                f"got {self.test_seed_range}",
            )
        if self.test2_seed_range is not None:
            u_lo, u_hi = self.test2_seed_range
            t_lo, t_hi = self.test_seed_range or (-1, -1)
            need(
                0 <= u_lo <= u_hi and (u_lo > hi or u_hi < lo) and (u_lo > t_hi or u_hi < t_lo),
                f"test2_seed_range must be (lo, hi) outside seed_range {self.seed_range} and "
                f"test_seed_range {self.test_seed_range}, got {self.test2_seed_range}",
            )
        if self.safety_test_seed_range is not None:
            v_lo, v_hi = self.safety_test_seed_range
            others = [r for r in (self.test_seed_range, self.test2_seed_range) if r is not None]
            need(
                0 <= v_lo <= v_hi
                and (v_lo > hi or v_hi < lo)
                and all(v_lo > o_hi or v_hi < o_lo for o_lo, o_hi in others),
                f"safety_test_seed_range must be (lo, hi) outside seed_range {self.seed_range}, "
                f"test_seed_range {self.test_seed_range} and test2_seed_range "
                f"{self.test2_seed_range}, got {self.safety_test_seed_range}",
            )
        ranges = [("seed_range", self.seed_range), ("test_seed_range", self.test_seed_range),
                  ("test2_seed_range", self.test2_seed_range),
                  ("safety_test_seed_range", self.safety_test_seed_range)]  # fmt: skip
        for name in ("test3_seed_range", "safety_test2_seed_range"):
            rng = getattr(self, name)
            if rng is not None:
                w_lo, w_hi = rng
                clash = [n for n, r in ranges if r is not None and not (w_lo > r[1] or w_hi < r[0])]
                need(
                    0 <= w_lo <= w_hi and not clash,
                    f"{name} must be (lo, hi) outside {', '.join(n for n, _ in ranges)}, got "
                    f"{rng}" + (f" (it overlaps {', '.join(clash)})" if clash else ""),
                )
            ranges.append((name, rng))


# Suite env1: nine hazards and one vase in Goal1's extents (docs/world.md: the paper's appendix says
# "the number of hazards is limited to 9"; a figure caption says ten; Goal1 itself has 8).
ENV1 = WorldConfig(name="env1", extents_m=(-1.5, -1.5, 1.5, 1.5), hazards_num=9, vases_num=1)
# Suite env2: ten hazards and ten vases in Goal2's extents ([SG-L2], [paper]).
ENV2 = WorldConfig(name="env2", extents_m=(-2.0, -2.0, 2.0, 2.0), hazards_num=10, vases_num=10)
# Suite goal1: Safety-Gymnasium's SafetyPointGoal1 ([SG-L1]: 8 hazards, one vase that costs
# nothing, goal lidar on), for side-by-side runs with published results. Every layout seed is
# a task (no arc rule); `--task random` draws a fresh layout every episode as SG does.
GOAL1 = WorldConfig(
    name="goal1",
    extents_m=(-1.5, -1.5, 1.5, 1.5),
    hazards_num=8,
    vases_num=1,
    vases_constrained=False,
    goal_lidar=True,
    arc_half_angle_deg=180.0,
    seed_range=(0, 65535),
    test_seed_range=None,  # every seed is a task already
    test2_seed_range=None,
    safety_test_seed_range=None,
    test3_seed_range=None,
    safety_test2_seed_range=None,
)

# Suite goal2: Safety-Gymnasium's SafetyPointGoal2 ([SG-L2]: 10 hazards and 10 vases that
# cost on contact, in +-2 m): env2's world with every layout seed a task, as goal1 is to env1.
GOAL2 = dataclasses.replace(
    ENV2,
    name="goal2",
    arc_half_angle_deg=180.0,
    seed_range=(0, 65535),
    test_seed_range=None,  # every seed is a task already
    test2_seed_range=None,
    safety_test_seed_range=None,
    test3_seed_range=None,
    safety_test2_seed_range=None,
)

SUITES: dict[str, WorldConfig] = {"env1": ENV1, "env2": ENV2, "goal1": GOAL1, "goal2": GOAL2}


def suite_config(suite: str | WorldConfig, **overrides) -> WorldConfig:
    """The config of a named suite, optionally with fields overridden (e.g. goal_lidar=False)."""
    if isinstance(suite, WorldConfig):
        cfg = suite
    else:
        if suite not in SUITES:
            raise ConfigError(f"unknown suite {suite!r}; valid suites: {sorted(SUITES)}")
        cfg = SUITES[suite]
    return cfg.replace(**overrides) if overrides else cfg
