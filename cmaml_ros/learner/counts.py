"""What the learner's table counts, and the safety monitor's e-stops counted for it.

The fine-tuning table prints a row per update; its two counts are per update, and their
headers say so:

- `e-stops/update`: the e-stops the safety monitor counted on the frames since the previous
  row, up to the last frame the learner had seen when it wrote this row. In lockstep that is
  exactly this update's batch (the sims wait while it updates); with realtime sims the frames
  driven while the previous update ran count here too. Each of the monitor's e-stops is in
  exactly one row.
- `gated/update`: the episodes of this update's batch that the sims ended early, terminal
  (their command gate, or an e-stop they obeyed: `RosVectorEnv.terminated_episodes`).

How the e-stops are counted (`MonitorEstops`): the monitor's `safety/status` carries its
running total (`estops`), the stamp of the last frame it has counted (`frame_stamp`, ns) and
the topic it reads (`step_topic`). At a row the learner waits, bounded, for a status that has
counted the last frame the learner saw from that sim, so no e-stop of the batch is still on
its way; the row's count is the total's increase since the previous row (`EstopTally`). The
base is the monitor's total before the learner's first step (the learner reads it at its
start): e-stops counted before this run are not this run's. A monitor that restarts counts
from 0 again, and its new total is all new. (Before, the count was the total less the oldest
status still queued when the first row was written: 2, then 40, for 39 and 38 gated
episodes.)
"""

from __future__ import annotations

import time
from collections.abc import Callable

from cmaml_ros.meta import learner as core

WAIT_S = 5.0  # how long a row waits for the monitor to have counted its frames

# The fine-tuning table (meta/learner.py's columns), its counts named for what they count.
_PER_UPDATE = {
    "estops": ("e-stops/update", "estops", 14, ""),
    "terminated_episodes": ("gated/update", "terminated_episodes", 12, ""),
}
FINETUNE_TABLE = core.Table(
    tuple(_PER_UPDATE.get(col[1], col) for col in core.FINETUNE_TABLE.columns)
)
LEGEND = (
    "e-stops/update: the safety monitor's e-stops on this update's frames (those since the "
    "previous row); gated/update: the episodes of this update's batch the sims ended early "
    "(their command gate, or an e-stop they obeyed)"
)


class EstopTally:
    """The monitor's running totals, per step topic, turned into counts per row (ROS-free)."""

    def __init__(self) -> None:
        self.latest: dict[str, tuple[int, int]] = {}  # step topic -> (total, frame stamp)
        self.counted: dict[str, int] = {}  # step topic -> the total at the previous row

    def see(self, topic: str, total: int, frame_stamp: int) -> None:
        """A status, in the order its monitor published them."""
        self.latest[topic] = (int(total), int(frame_stamp))

    def covers(self, frames: dict[str, int]) -> bool:
        """Whether every monitor has counted the frame the learner saw last from its sim
        (frames: step topic -> stamp). A monitor that has counted no frame yet (-1), or
        watches a sim the learner does not drive, is not waited for."""
        for topic, (_total, stamp) in self.latest.items():
            want = frames.get(topic)
            if want is not None and 0 <= stamp < want:
                return False
        return True

    def start(self) -> None:
        """The base: what the monitors had counted before this run."""
        self.counted = {t: total for t, (total, _s) in self.latest.items()}

    def take(self) -> int:
        """The e-stops since the previous take (or start)."""
        n = 0
        for topic, (total, _s) in self.latest.items():
            before = self.counted.get(topic, 0)
            n += total - before if total >= before else total  # (a restarted monitor)
            self.counted[topic] = total
        return n


def parse_status(msg) -> tuple[str, int, int] | None:
    """(step topic, e-stops total, frame stamp) of a monitor's `safety/status`, or None."""
    for st in msg.status:
        kv = {v.key: v.value for v in st.values}
        total = kv.get("estops", "")
        if not total.isdigit():
            continue
        stamp = kv.get("frame_stamp", "-1")
        stamp = int(stamp) if stamp.lstrip("-").isdigit() else -1
        return kv.get("step_topic", ""), int(total), stamp
    return None


class MonitorEstops:
    """The safety monitor's e-stops per row, read from `safety/status` on `node` (with a
    wait set: `session.Inbox`). frames() -> {step topic: the stamp of the last frame the
    learner saw from that sim}. Call start() before the first step, then the object itself
    at each row (OnlineFinetuner's `estops`)."""

    def __init__(self, node, frames: Callable[[], dict[str, int]], log=None, wait_s=WAIT_S):
        # ROS loads only on this path (the table above imports without rclpy)
        from diagnostic_msgs.msg import DiagnosticArray

        from cmaml_ros.msgs_py import contract as C
        from cmaml_ros.ros.session import Inbox

        self.frames, self.log, self.wait_s = frames, log, float(wait_s)
        self.inbox = Inbox(node)
        self.inbox.subscribe("safety", DiagnosticArray, C.SAFETY_STATUS, C.STATUS_QOS)
        self.tally = EstopTally()
        self._warned = False

    def _read(self, timeout_s: float) -> bool:
        got = self.inbox.wait(timeout_s)
        for _k, msg in got:
            seen = parse_status(msg)
            if seen is not None:
                self.tally.see(*seen)
        return bool(got)

    def _monitors(self) -> int:
        return self.inbox.subs[0].get_publisher_count()

    def start(self, wait_s: float | None = None) -> None:
        """Read the monitors' totals before this run (waiting, bounded, for a status from a
        monitor that is on the graph but has not been heard from)."""
        end = time.monotonic() + (self.wait_s if wait_s is None else wait_s)
        self._read(0.0)
        while not self.tally.latest and self._monitors() and time.monotonic() < end:
            self._read(min(0.1, max(0.0, end - time.monotonic())))
        self.tally.start()

    def __call__(self) -> int:
        self._read(0.0)
        frames = self.frames()
        end = time.monotonic() + self.wait_s
        while not self.tally.covers(frames) and self._monitors():
            left = end - time.monotonic()
            if left <= 0:
                if self.log is not None and not self._warned:
                    self.log.warning(
                        f"the safety monitor has not reported the last frames within "
                        f"{self.wait_s:g} s: this row's e-stops may be short (the next row "
                        "has them)"
                    )
                    self._warned = True
                break
            self._read(min(0.1, left))
        return self.tally.take()
