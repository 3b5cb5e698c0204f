"""The policy's observation from standard sensor topics, for robots and simulators that do
not publish our `step` message: imu, velocimeter, magnetometer and the three lidar scans
(the topic contract's types), matched by stamp within a bounded tolerance.

A frame is anchored on an `imu` message; every other topic must have a message whose stamp
is within `tolerance_s` of it (the nearest one is taken). Buffers are bounded per topic; a
frame whose messages do not validate (`msgs_py.convert.observation_from`) is counted and
skipped."""

from __future__ import annotations

import collections
import time

import numpy as np
from geometry_msgs.msg import Vector3Stamped
from sensor_msgs.msg import Imu, LaserScan, MagneticField

from cmaml_ros.msgs_py import contract as C
from cmaml_ros.msgs_py.convert import MessageError, observation_from, stamp_ns
from cmaml_ros.ros.session import STOP, Inbox, StopRequested

SENSOR_TYPES = {
    C.IMU: Imu,
    C.VELOCIMETER: Vector3Stamped,
    C.MAGNETOMETER: MagneticField,
    **dict.fromkeys(C.LIDAR_TOPICS, LaserScan),
}
MAX_BUFFERED = 64  # messages kept per topic (bounded memory)


class SensorObserver:
    def __init__(self, node, namespace: str = "", tolerance_s: float = 0.005):
        if not 0 <= tolerance_s < 1:
            raise ValueError(f"tolerance_s must be in [0, 1), got {tolerance_s}")
        ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self.tolerance_ns = round(tolerance_s * 1e9)
        self.inbox = Inbox(node)
        for topic, typ in SENSOR_TYPES.items():
            self.inbox.subscribe(topic, typ, f"{ns}/{topic}", C.STEP_QOS)
        self.buf = {t: collections.deque(maxlen=MAX_BUFFERED) for t in SENSOR_TYPES}
        self.bad_frames = 0

    def matched(self) -> bool:
        """Whether every sensor subscription has matched a publisher."""
        return all(sub.get_publisher_count() > 0 for sub in self.inbox.subs)

    def _take(self, timeout_s: float) -> None:
        for topic, msg in self.inbox.wait(timeout_s):
            self.buf[topic].append((stamp_ns(msg), msg))

    def _nearest(self, topic: str, stamp: int):
        best = min(self.buf[topic], key=lambda sm: abs(sm[0] - stamp), default=None)
        return best[1] if best is not None and abs(best[0] - stamp) <= self.tolerance_ns else None

    def frame_after(self, after_ns: int, timeout_s: float) -> tuple[int, np.ndarray] | None:
        """(stamp, observation) of the oldest complete frame newer than after_ns, or None
        when none is complete within timeout_s."""
        end = time.monotonic() + timeout_s
        while True:
            for stamp, imu in sorted(self.buf[C.IMU], key=lambda sm: sm[0]):
                if stamp <= after_ns:
                    continue
                msgs = {C.IMU: imu}
                for topic in SENSOR_TYPES:
                    if topic != C.IMU and (m := self._nearest(topic, stamp)) is not None:
                        msgs[topic] = m
                if len(msgs) < len(SENSOR_TYPES):
                    continue  # its other messages may be on their way
                try:
                    return stamp, observation_from(msgs)
                except MessageError:
                    self.bad_frames += 1
                    after_ns = stamp
            if STOP.requested:
                raise StopRequested
            left = end - time.monotonic()
            if left <= 0:
                return None
            self._take(min(0.05, left))
