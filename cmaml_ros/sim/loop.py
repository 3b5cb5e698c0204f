"""The sim's stepping loop: lockstep (one step per command) or realtime (one step per tick).

`run_loop(ports)` runs while `ports.running()`. It takes what it needs as `LoopPorts`, built
by the node (`sim/node.py`): no call back into the node but these, and no ROS here, so the
loop runs and is tested on the sim's ROS-free parts alone (tests/test_sim_fleet.py).
Services and parameters run after the steps, in the loop's idle time: in lockstep after
at most 20 commands or SERVICE_S, whichever comes first (or when none came), in realtime
after each tick's step, never between a tick and its step.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cmaml_ros.sim.realtime import next_slot

# Lockstep: services and parameters at least this often while commands come. 20 commands are
# 20 round trips with the client (its policy, both processes' DDS): ~0.5 s each 20 on a
# loaded 2-core machine, so a count alone let `param get` wait on the client's pace.
SERVICE_S = 0.1


@dataclass(frozen=True)
class LoopPorts:
    """What the loop takes from a sim."""

    num_envs: int
    mode: Callable[[], str]  # "lockstep" or "realtime", read each turn (a parameter)
    rate_hz: Callable[[], float]  # realtime's tick rate, read each tick
    commands: Callable[[float], list]  # the (B, 2) actions of each command within timeout_s
    step: Callable[[np.ndarray], None]  # one frame of every robot
    service_control: Callable[[], None]  # services, parameters, a requested reset
    every_second: Callable[[tuple, float], tuple]  # stats out; the next window (t0, counts)
    counts: dict  # steps, late, overruns, ... (the loop adds late ticks and skipped slots)
    brake: Callable[[float, np.ndarray], np.ndarray]  # realtime: the watchdog's actions
    stamp: Callable[[], int]  # the last frame's stamp (the trace's)
    running: Callable[[], bool]  # until SIGINT / SIGTERM (or the caller says stop)
    trace: object | None = None  # ros/trace.py's Trace, or None


def run_loop(sim: LoopPorts) -> None:
    next_tick = time.perf_counter()
    cmd_at = next_tick  # the last fresh command (the watchdog counts from the start)
    last_action = np.zeros((sim.num_envs, 2))
    idle = 0
    serviced = time.perf_counter()
    last_stats = time.monotonic()
    window = (last_stats, dict(sim.counts))
    trace = sim.trace
    while sim.running():
        top = time.perf_counter()
        if time.monotonic() - last_stats >= 1.0:
            last_stats = time.monotonic()
            window = sim.every_second(window, last_stats)
        top_done = time.perf_counter()
        if sim.mode() == "lockstep":
            got = sim.commands(0.02)
            for actions in got:  # one env step per command
                if actions is not None:
                    sim.step(actions)
                idle += 1
            # Services and parameters (~0.3 ms at B = 16) after the steps, while the client
            # works on the frame: after at most 20 commands or SERVICE_S, or when none came.
            if not got or idle >= 20 or time.perf_counter() - serviced >= SERVICE_S:
                sim.service_control()
                idle, serviced = 0, time.perf_counter()
            next_tick = time.perf_counter()
            continue
        # Realtime: step on the clock with the newest command; none new = late, hold the last.
        period = 1.0 / sim.rate_hz()
        fresh = False
        while (remaining := next_tick - time.perf_counter()) > 0 and sim.running():
            for actions in sim.commands(min(remaining, 0.02)):
                if actions is not None:
                    last_action, fresh = actions, True
        waited = time.perf_counter()
        if not fresh:
            sim.counts["late"] += 1
        else:
            cmd_at = waited
        action = sim.brake(waited - cmd_at, last_action)
        started = time.perf_counter()
        sim.step(action)
        stamp, serviced = sim.stamp(), time.perf_counter()
        sim.service_control()  # a reset asked for now applies before the next tick
        if trace is not None:  # stamp: the last frame this tick's step published
            done = time.perf_counter()
            trace.row("tick", stamp, next_tick, started, fresh)
            trace.steal()
            if started - next_tick >= period / 2:  # late: where its loop's time went
                trace.row("late", stamp, top, 1e3 * (top_done - top), 1e3 * (waited - next_tick))
            if done - serviced >= 1e-3:  # a long service call (a late loop's cause)
                trace.row("service", stamp, serviced, 1e3 * (done - serviced))
        next_tick, skipped = next_slot(next_tick, time.perf_counter(), period)
        sim.counts["overruns"] += skipped
