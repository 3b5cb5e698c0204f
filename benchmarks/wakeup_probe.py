"""How late this machine wakes a 50 Hz loop, with no ROS traffic and no load of ours (docs/ros.md).

    python benchmarks/wakeup_probe.py --mode sleep|rcl --seconds 600

Each period of 20 ms the probe waits until the next tick, then works ~0.1 ms, as the sim's
realtime loop does. `sleep`: a plain time.sleep; `rcl`: an rcl wait set's timed wait on a
subscription nobody publishes to (the sim's own wait). Every wake-up more than 5 ms past its
tick is printed as (seconds since start, ms late, the machine's steal time so far in ms), with
the steal time over the run (sched.steal_ms). What such a probe sees is the floor under any
realtime figure of the project on this machine: its wake-ups are late by themselves.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from cmaml_ros.ros.sched import steal_ms

PERIOD_S = 0.02
LATE_S = 0.005


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--mode", choices=("sleep", "rcl"), default="sleep")
    ap.add_argument("--seconds", type=float, default=120.0)
    args = ap.parse_args()
    if args.mode == "rcl":
        os.environ.setdefault("ROS_DOMAIN_ID", str(180 + os.getpid() % 40))
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        import rclpy
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from std_msgs.msg import Bool

        rclpy.init()
        node = rclpy.create_node("wakeup_probe")
        sub = node.create_subscription(Bool, "wakeup_probe", lambda _m: None, 10)
        ws = _rclpy.WaitSet(1, 0, 0, 0, 0, 0, node.context.handle)

        def wait(s: float) -> None:
            ws.clear_entities()
            ws.add_subscription(sub.handle)
            ws.wait(int(s * 1e9))
    else:
        wait = time.sleep
    s0 = steal_ms()
    t0 = time.perf_counter()
    nxt, late, n = t0 + PERIOD_S, [], 0
    while time.perf_counter() - t0 < args.seconds:
        target = nxt
        while (rem := target - time.perf_counter()) > 0:
            wait(min(rem, 0.02))
        over = time.perf_counter() - target
        n += 1
        if over > LATE_S:
            late.append((round(time.perf_counter() - t0, 3), round(over * 1e3, 2), steal_ms()))
        x = 0
        for _ in range(2000):  # ~0.1 ms of work
            x += 1
        nxt += PERIOD_S
        while nxt < time.perf_counter():
            nxt += PERIOD_S
    s1 = steal_ms()
    steal = None if s0 is None or s1 is None else s1 - s0
    print(json.dumps({"mode": args.mode, "periods": n, "late_over_5ms": late, "steal_ms": steal}))
    sys.stdout.flush()
    os._exit(0)  # (skips rclpy's slow teardown)


if __name__ == "__main__":
    main()
