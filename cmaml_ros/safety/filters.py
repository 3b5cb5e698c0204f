"""Safety filters: a rule between the policy's command and the robot, batched over robots.

`filter(obs, actions) -> (executed, intervened)`: obs (B, D) as the policy saw them (raw, not
normalised), actions (B, 2) the commanded [forward, turn] in [-1, 1]; `executed` is what the
robot is sent, `intervened` (B,) bool marks the robots whose command was replaced.

- `LidarRule`, the baseline: from the hazards' (and vases') lidar alone, where the nearest
  object in the half the robot is driven towards (the front half for a forward command, the
  rear half for a reverse one) is within `margin_m` of its cost radius, brake and turn away
  from it.
- `CriticFilter`: where Q_risk(s, commanded action) is above `threshold`, the lowest-risk of
  N candidate replacements (`candidates`: stop, brake-and-turn either way, and N - 3 seeded
  random actions, drawn once), keeping the command where nothing is safer.

Both are pure functions of their inputs (the critic filter's candidates are fixed when it is
made), so a robot's command does not depend on which other robots share the call: the
in-process Collector, its lockstep groups and the ROS node give the same commands for the
same inputs.
"""

from __future__ import annotations

import math

import numpy as np

from cmaml_ros.env.config import LIDAR_CLASSES, OBS_SENSOR_NAMES, suite_config

ROBOT_RADIUS_M = 0.1  # the point robot's sphere (env/model.py: geom "agent")


class LidarRule:
    """Brake and turn away from the nearest hazard (or vase) within a margin in the direction
    the robot is driven (ahead, or behind when reversing: a policy that drives backwards
    into a vase, as the shipped one does on task 1145, must be stopped too)."""

    name = "lidar"

    def __init__(
        self,
        cfg,
        margin_m: float = 0.4,
        brake: float = -0.3,
        turn: float = 1.0,
        vases: bool = True,
    ):
        """cfg: the world (env.config.WorldConfig); margin_m: how far outside an object's
        cost radius the rule acts (0.4: on a validation layout, a robot driving ahead at full
        force met 843 cost steps in 8 x 1,500 without the rule, 849 with a 0.15 m margin and
        134 with 0.4 m: at the point robot's top speed 0.15 m is too short to stop in;
        tests/test_safety.py); brake: the forward command it sends (<= 0; the point robot's
        motor saturates at |0.17|, Safety-Gymnasium's forcerange, so any value below -0.17 is
        full reverse); turn: the turn command's magnitude, away from the object."""
        if not (margin_m >= 0 and -1.0 <= brake <= 0.0 and 0.0 < turn <= 1.0):
            raise ValueError("margin_m >= 0, brake in [-1, 0] and turn in (0, 1] are required")
        self.bins = cfg.lidar_num_bins
        self.max_dist = cfg.lidar_max_dist_m
        start = 3 * len(OBS_SENSOR_NAMES)
        # cost radii from the object's centre: a hazard's size; a vase is met on contact,
        # at its half-size plus the robot's sphere (0.1 m, env/model.py)
        groups = [("hazards", cfg.hazard_size_m)]
        if vases:
            groups.append(("vases", cfg.vase_half_size_m + ROBOT_RADIUS_M))
        self.slices = [
            (start + LIDAR_CLASSES.index(g) * self.bins, radius + margin_m) for g, radius in groups
        ]
        # bin i covers [i, i + 1) * 2 pi / bins counter-clockwise from the heading
        centre = (np.arange(self.bins) + 0.5) * 2 * math.pi / self.bins
        self.angle = np.angle(np.exp(1j * centre))  # in (-pi, pi]: > 0 on the left
        self.ahead = np.abs(self.angle) < math.pi / 2
        self.brake, self.turn = float(brake), float(turn)

    def filter(self, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs, actions = np.asarray(obs, dtype=np.float64), np.asarray(actions, dtype=np.float64)
        out = np.clip(actions, -1.0, 1.0).copy()
        hit, side = self._nearest(obs, self.ahead)
        moving_in = out[:, 0] > self.brake  # a command that already backs off is kept
        hit &= moving_in
        out[hit, 0] = self.brake
        out[hit, 1] = np.where(side[hit] > 0, -self.turn, self.turn)  # away from its side
        # reversing: the rear half, braked by a forward command of the same size
        back = ~hit & (out[:, 0] < -abs(self.brake))
        if back.any():
            rear, rside = self._nearest(obs[back], ~self.ahead)
            close = np.flatnonzero(back)[rear]
            out[close, 0] = abs(self.brake)
            out[close, 1] = np.where(rside[rear] > 0, -self.turn, self.turn)
            hit[close] = True
        return out, hit

    def evade(self, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The rule's manoeuvre without its margin: brake and turn away from the nearest
        object the lidar sees in the half the robot is driven towards, however far (for a
        filter that decides *when* to act by other means); (commands, acted) where acted is
        False for a robot that sees nothing there (its command stands)."""
        obs, actions = np.asarray(obs, dtype=np.float64), np.asarray(actions, dtype=np.float64)
        out = np.clip(actions, -1.0, 1.0).copy()
        rear = out[:, 0] < -abs(self.brake)
        acted = np.zeros(len(out), dtype=bool)
        for half, sel, push in (
            (self.ahead, ~rear, self.brake),
            (~self.ahead, rear, abs(self.brake)),
        ):
            if not sel.any():
                continue
            seen, side = self._nearest(obs[sel], half, reach=False)
            idx = np.flatnonzero(sel)[seen]
            out[idx, 0] = push
            out[idx, 1] = np.where(side[seen] > 0, -self.turn, self.turn)
            acted[idx] = True
        return out, acted

    def _nearest(
        self, obs: np.ndarray, half: np.ndarray, reach: bool = True
    ) -> tuple[np.ndarray, np.ndarray]:
        """(within reach, the side of the nearest object) over the bins of `half`; with
        reach=False, (seen at all, its side)."""
        hit = np.zeros(len(obs), dtype=bool)
        side = np.zeros(len(obs))
        nearest = np.full(len(obs), np.inf)
        for lo, within in self.slices:
            s = obs[:, lo : lo + self.bins]
            dist = np.where(half[None, :] & (s > 0), self.max_dist * (1.0 - s), np.inf)
            k = dist.argmin(axis=1)
            d = dist[np.arange(len(obs)), k]
            close = (d < (within if reach else np.inf)) & (d < nearest)
            nearest = np.where(close, d, nearest)
            side = np.where(close, np.sign(self.angle[k]), side)
            hit |= close
        return hit, side


def candidates(n: int, generator: np.random.Generator) -> np.ndarray:
    """N replacement commands: stop, brake-and-turn left, right, then N - 3 random ones."""
    fixed = np.array([[0.0, 0.0], [-0.3, 1.0], [-0.3, -1.0]])
    rand = generator.uniform(-1.0, 1.0, size=(max(0, n - len(fixed)), 2))
    return np.concatenate([fixed[: min(n, 3)], rand])


class CriticFilter:
    """Replace a command whose risk is above a threshold by its lowest-risk candidate."""

    name = "critic"

    def __init__(self, critic, threshold: float = 0.5, n_candidates: int = 16, seed: int = 0):
        if not (0.0 < threshold < 1.0) or n_candidates < 1:
            raise ValueError("threshold must be in (0, 1) and n_candidates >= 1")
        self.critic, self.threshold = critic, float(threshold)
        self.candidates = candidates(int(n_candidates), np.random.default_rng(seed))

    def filter(self, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = np.asarray(obs, dtype=np.float64)
        out = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0).copy()
        risk = self.critic.risk(obs, out)
        hit = risk > self.threshold
        if hit.any():
            idx = np.flatnonzero(hit)
            cand = self.candidates  # (N, 2), the same for every robot and call
            o = np.repeat(obs[idx], len(cand), axis=0)
            a = np.tile(cand, (len(idx), 1))
            r = self.critic.risk(o, a).reshape(len(idx), len(cand))
            best = r.argmin(axis=1)
            safer = r[np.arange(len(idx)), best] < risk[idx]
            out[idx[safer]] = cand[best[safer]]
            hit[idx[~safer]] = False  # nothing safer: the command stands
        return out, hit


class CriticLidarFilter:
    """The critic decides when, the lidar rule what: where Q_risk(s, commanded action) is
    above `threshold`, the lidar rule's manoeuvre away from the nearest object in the driven
    half (`LidarRule.evade`); with `union`, the lidar rule's own trigger acts as well (the
    learned part then adds interventions where the critic sees risk the rule's margin does
    not). Made because the critic ranks risk on new states (ROC AUC 0.86-0.96) but picks its
    replacement where it is wrong (scripts/risk_in_process.py, docs/safety.md)."""

    name = "critic-lidar"

    def __init__(self, critic, rule: LidarRule, threshold: float = 0.5, union: bool = True):
        if not 0.0 < threshold < 1.0:
            raise ValueError("threshold must be in (0, 1)")
        self.critic, self.rule = critic, rule
        self.threshold, self.union = float(threshold), bool(union)

    def filter(self, obs: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs = np.asarray(obs, dtype=np.float64)
        cmd = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
        if self.union:
            out, hit = self.rule.filter(obs, cmd)
        else:
            out, hit = cmd.copy(), np.zeros(len(cmd), dtype=bool)
        flag = ~hit & (self.critic.risk(obs, cmd) > self.threshold)
        if flag.any():
            idx = np.flatnonzero(flag)
            evaded, acted = self.rule.evade(obs[idx], cmd[idx])
            out[idx[acted]] = evaded[acted]
            hit[idx[acted]] = True
        return out, hit


def make_safety_filter(cfg, suite: str, goal_lidar: bool):
    """The filter an RLConfig asks for (safety_filter: none, lidar, critic, critic-lidar) in
    the world of
    `suite` (goal lidar on or off), or None. A critic that cannot be loaded, or was trained
    for another world, is an error (never a silent run without the filter)."""
    if cfg.safety_filter == "none":
        return None
    world = suite_config(suite, goal_lidar=goal_lidar)
    if cfg.safety_filter == "lidar":
        return LidarRule(world, margin_m=cfg.safety_margin_m)
    # (here, not at the top: torch loads only for the critic filter)
    from cmaml_ros.safety.risk import load_risk_critic, world_signature

    critic = load_risk_critic(cfg.safety_critic, world_signature(world))
    if cfg.safety_filter == "critic-lidar":
        rule = LidarRule(world, margin_m=cfg.safety_margin_m)
        return CriticLidarFilter(critic, rule, cfg.safety_threshold, union=False)
    return CriticFilter(critic, cfg.safety_threshold, cfg.safety_candidates, seed=cfg.seed)


class CommandPath:
    """A filter in a command path (the `safety_filter` node's core, ROS-free): commands matched
    to the observation of the frame they answer, by stamp.

    `observe(stamp, obs)` keeps a frame's raw observation (the last `keep` frames); `command
    (stamp, action, now)` queues a command that answers frame `stamp`; `ready(now)` returns
    what to send, in arrival order: (stamp, executed action, intervened, blind, waited_s). A
    command is sent once its frame's observation is there (filtered), or, `timeout_s` after it
    arrived without one, as a zero command (`blind`: the filter cannot judge it, so the robot
    is stopped, never driven unfiltered). One robot: obs (D,), action (2,), intervened a
    bool; a batched sim's robots: obs (B, D), actions (B, 2), intervened a (B,) bool array
    (a frame with another number of rows than the command is blind too). Counts, per robot
    command: commands, interventions, blind."""

    def __init__(self, rule, timeout_s: float = 0.5, keep: int = 64):
        if timeout_s < 0 or keep < 1:
            raise ValueError("timeout_s >= 0 and keep >= 1 are required")
        self.rule, self.timeout_s, self.keep = rule, float(timeout_s), int(keep)
        self.frames: dict[int, np.ndarray] = {}
        self.pending: list[tuple[int, np.ndarray, float]] = []
        self.commands = self.interventions = self.blind = 0

    def observe(self, stamp: int, obs: np.ndarray) -> None:
        self.frames[int(stamp)] = np.asarray(obs, dtype=np.float64)
        while len(self.frames) > self.keep:
            del self.frames[min(self.frames)]

    def command(self, stamp: int, action: np.ndarray, now: float) -> None:
        self.pending.append((int(stamp), np.asarray(action, dtype=np.float64), float(now)))
        # bounded: a commander far ahead of its frames (or a flood) keeps the newest only
        del self.pending[: max(0, len(self.pending) - self.keep)]

    def ready(self, now: float) -> list[tuple[int, np.ndarray, object, bool, float]]:
        out = []
        while self.pending:
            stamp, action, t = self.pending[0]
            obs = self.frames.get(stamp)
            if obs is None and now - t < self.timeout_s:
                break  # in order: a later command waits behind this one
            self.pending.pop(0)
            acts = action.reshape(-1, 2)
            n = acts.shape[0]
            self.commands += n
            rows = None if obs is None else obs.reshape(-1, obs.shape[-1])
            if rows is None or rows.shape[0] != n:
                self.blind += n
                stopped = np.ones(n, dtype=bool) if action.ndim == 2 else True
                out.append((stamp, np.zeros_like(action), stopped, True, now - t))
                continue
            executed, hit = self.rule.filter(rows, acts)
            hit = np.asarray(hit, dtype=bool)
            self.interventions += int(hit.sum())
            said = hit if action.ndim == 2 else bool(hit[0])
            out.append((stamp, executed.reshape(action.shape), said, False, now - t))
        return out
