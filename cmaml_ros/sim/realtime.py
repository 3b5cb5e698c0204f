"""The realtime sim's clock and its command watchdog (ROS-free).

The realtime loop steps once per tick on the newest command; a tick with none new holds the
last one (late), and a step that ran past its period skips the slots it took (overruns). With
no fresh command for `cmd_timeout_s` the watchdog brakes every robot to zero velocity, as
robot drivers and ros2_control's controllers stop after a command timeout.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np


def next_slot(tick: float, now: float, period: float) -> tuple[float, int]:
    """The realtime loop's next tick after the one at `tick`, and the slots skipped: when a
    step ran past its period, the slots it took are skipped (overruns) rather than stepped
    back to back on a command that cannot be fresh yet; the sim's time then falls behind
    the wall clock by as many periods."""
    nxt = tick + period
    if now <= nxt:
        return nxt, 0
    skipped = int((now - nxt) // period) + 1
    return nxt + skipped * period, skipped


def brake_actions(world) -> np.ndarray:
    """Actions that stop every robot: forward force against its forward speed (saturating
    above 5 cm/s, proportional below), the yaw servo at zero rate."""
    yaw = world.robot_pose[:, 2]
    vel = world.qvel[:, 0:2]
    forward = vel[:, 0] * np.cos(yaw) + vel[:, 1] * np.sin(yaw)
    return np.column_stack([np.clip(-forward / 0.05, -1.0, 1.0), np.zeros_like(forward)])


class Watchdog:
    """The realtime actions: the last command, or the brake once no fresh command came for
    the timeout (0: never); logged once per stop and once when commands resume."""

    def __init__(self, timeout_s: Callable[[], float], log, counts: dict):
        self._timeout_s, self.log, self.counts = timeout_s, log, counts
        self.braking = False

    def actions(self, since_command_s: float, last_action: np.ndarray, world) -> np.ndarray:
        timeout = float(self._timeout_s())
        if timeout > 0 and since_command_s > timeout:
            if not self.braking:
                self.braking = True
                self.counts["cmd_timeouts"] += 1
                self.log.warning(
                    f"no fresh command for {timeout:g} s: braking every robot to zero velocity"
                )
            return brake_actions(world)
        if self.braking:
            self.braking = False
            self.log.info("commands resumed: driving again")
        return last_action


def behind(counts: dict, window: tuple[float, dict], now: float, hz: float) -> str | None:
    """Over the window since (t0, counts then): why the realtime loop is behind (it kept
    less than 95% of rate_hz, skipped slots, or more than 10% of its ticks brought no fresh
    command while someone commands at all), with the figures; None when it kept up."""
    t0, c0 = window
    if now <= t0:
        return None
    rate = (counts["steps"] - c0["steps"]) / (now - t0)
    ticks = max(1, counts["steps"] - c0["steps"])
    late = counts["late"] - c0["late"]
    skipped = counts["overruns"] - c0["overruns"]
    commanded = late < ticks  # late ticks matter when someone commands at all
    if rate < 0.95 * hz or skipped or (commanded and late > 0.1 * ticks):
        return (
            f"realtime: {rate:.1f} Hz of {hz:g} over the last {now - t0:.1f} s, "
            f"{skipped} slot(s) skipped by overruns, {late} of {ticks} ticks without a "
            "fresh command"
        )
    return None
