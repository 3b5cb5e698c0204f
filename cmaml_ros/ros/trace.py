"""A per-tick trace of a realtime loop: where a missed tick's time went (docs/ros.md, the realtime study).

Each row is (process, kind, stamp, t, a, b): `t` is time.perf_counter(), which on Linux is
CLOCK_MONOTONIC, one clock for every process on the machine, so the sim's and the learner's
rows can be joined on the frame stamp. The sim writes per tick `tick` (t: the tick's
scheduled time, a: when its step started, b: 1 if a fresh command came in its window) and
`pub` (t: the frame published), and per command `cmd_in` (t: received, a: its latency in
ms); the learner writes `frame` (t: the frame taken from DDS), `cmd_out` (t: its command
published) and `mark` (stamp: 0, a: a label's code, see MARKS) around its update; both write
`gc` for a garbage collection of GC_MIN_MS or more. The sim also writes `late` for a step
that started half a period or more after its tick (t: when its loop came round, a: its 1 Hz
stats in ms, b: how far past the tick its wait returned, ms), `service` for services and
parameters of 1 ms or more after a step (t: start, a: ms), and `steal` (t: when it
saw the machine's steal time grow, a: by how many ms; sched.steal_ms) where the kernel
reports it: time a hypervisor kept this machine's CPUs, which no process here can prevent.
`analyse` (and `scripts/trace_misses.py`) says, for each missed tick, which leg was late.

Rows are kept in memory for at most FLUSH_S seconds, then written (a line-buffered CSV would
write in the loop itself): the buffer is bounded by the rate, and a crash loses at most that.
"""

from __future__ import annotations

import bisect
import csv
import gc
import itertools
import statistics
import time
from collections import Counter
from pathlib import Path

from cmaml_ros.ros.sched import steal_ms

FLUSH_S = 1.0
MAX_ROWS = 100_000  # a flush is forced beyond this: the buffer stays bounded at any rate
GC_MIN_MS = 0.5
# A stall the hypervisor causes between two ticks is accounted at the guest's next scheduler
# tick and seen by the sim when it has stepped at its next tick (or the one after): steal
# seen from one period before a missed tick to STEAL_AFTER periods after it is put on it.
STEAL_AFTER = 1.25
MARKS = {"update_start": 1, "update_end": 2, "loaded": 3, "saved": 4, "published": 5}
FIELDS = ("process", "kind", "stamp", "t", "a", "b")


class TickTrace:
    def __init__(self, path: str | Path, process: str):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.process = process
        self._f = open(self.path, "w", newline="")
        self._w = csv.writer(self._f)
        self._w.writerow(FIELDS)
        self._rows: list[tuple] = []
        self._flushed = time.monotonic()
        self._steal = steal_ms()

    def row(self, kind: str, stamp: int, t: float, a: float = 0.0, b: float = 0.0) -> None:
        self._rows.append((self.process, kind, stamp, f"{t:.6f}", f"{a:.6f}", f"{b:.6f}"))
        if len(self._rows) >= MAX_ROWS:
            self.flush()

    def steal(self) -> None:
        """A `steal` row if the machine's steal time grew since the last call (~7 us)."""
        now = steal_ms()
        if now is not None and self._steal is not None and now > self._steal:
            self.row("steal", 0, time.perf_counter(), now - self._steal)
        self._steal = now

    def mark(self, label: str) -> None:
        self.row("mark", 0, time.perf_counter(), MARKS[label])

    def maybe_flush(self) -> None:
        """Write the rows kept, at most every FLUSH_S (call it where the loop has time)."""
        if time.monotonic() - self._flushed >= FLUSH_S:
            self.flush()

    def flush(self) -> None:
        rows, self._rows = self._rows, []  # (rows appended by another thread meanwhile stay)
        self._w.writerows(rows)
        self._f.flush()
        self._flushed = time.monotonic()

    def close(self) -> None:
        if not self._f.closed:
            self.flush()
            self._f.close()


def open_trace(path: str, process: str) -> TickTrace | None:
    """A trace at `path`, or None for '' (off). Garbage collections of this process longer
    than GC_MIN_MS are traced too (`gc`: stamp = generation, t = start, a = ms)."""
    if not path:
        return None
    trace = TickTrace(path, process)
    started: list[float] = [0.0]

    def on_gc(phase: str, info: dict) -> None:
        if phase == "start":
            started[0] = time.perf_counter()
        elif (ms := 1e3 * (time.perf_counter() - started[0])) >= GC_MIN_MS:
            trace.row("gc", int(info["generation"]), started[0], ms)

    gc.callbacks.append(on_gc)
    return trace


PHASES = {  # the learner's phase after each mark
    MARKS["update_start"]: "update process",
    MARKS["loaded"]: "loading / checkpoint",
    MARKS["saved"]: "callbacks (policy, metrics)",
    MARKS["published"]: "asking the sims' mode",
    MARKS["update_end"]: "collecting",
}


def _read(path: Path) -> list[tuple[str, int, float, float, float]]:
    with open(path, newline="") as f:
        r = csv.DictReader(f)
        return [
            (x["kind"], int(x["stamp"]), float(x["t"]), float(x["a"]), float(x["b"])) for x in r
        ]


def analyse(out: Path, window: tuple[float, float] | None = None) -> dict:
    """The missed ticks of out/sim.csv and out/learner.csv (ticks scheduled in `window`, if
    given): for each, the legs of the frame the tick before published (sim: it went out
    after the tick it was due for; out: published -> taken by the learner; learner: taken ->
    its command published; back: published -> received by the sim), the worst of them
    ('lost': its command never reached the sim), the learner's phase when it took that frame
    and the steal time the sim saw around it (STEAL_AFTER); the steps that started half a
    period late or more (the sim's own stalls) with theirs."""
    sim, learner = _read(out / "sim.csv"), _read(out / "learner.csv")
    ticks = sorted((t, stamp, a, b) for k, stamp, t, a, b in sim if k == "tick")

    def first(rows, kind: str) -> dict[int, float]:  # stamp -> the time of its first row
        got: dict[int, float] = {}
        for k, stamp, t, _a, _b in rows:
            if k == kind:
                got.setdefault(stamp, t)
        return got

    pub, cmd_in = first(sim, "pub"), first(sim, "cmd_in")
    frame, cmd_out = first(learner, "frame"), first(learner, "cmd_out")
    marks = sorted((t, int(a)) for k, _s, t, a, _b in learner if k == "mark")
    steals = sorted((t, a) for k, _s, t, a, _b in sim if k == "steal")
    steal_t = [t for t, _ in steals]

    gaps = sorted(b[0] - a[0] for a, b in itertools.pairwise(ticks))
    period = statistics.median(gaps) if gaps else 0.0

    def steal_near(t: float) -> float:
        lo = bisect.bisect_left(steal_t, t - period)
        hi = bisect.bisect_right(steal_t, t + STEAL_AFTER * period)
        return round(sum(a for _t, a in steals[lo:hi]), 1)

    mark_t = [t for t, _ in marks]

    def phase(t: float) -> str:
        i = bisect.bisect_right(mark_t, t) - 1
        return "collecting" if i < 0 else PHASES[marks[i][1]]

    def ms(x: float | None) -> float | None:
        return None if x is None else round(1e3 * x, 3)

    misses = []
    n_ticks = 0
    for j in range(1, len(ticks)):
        t_sched, _stamp, started, fresh = ticks[j]
        if window is not None and not window[0] <= t_sched <= window[1]:
            continue
        n_ticks += 1
        if fresh > 0.5:
            continue
        prev = ticks[j - 1][1]  # the frame the tick before published: its command was due
        p = pub.get(prev)
        f, c, i = frame.get(prev), cmd_out.get(prev), cmd_in.get(prev)
        legs = {
            "sim": ms(p - t_sched) if p is not None and p > t_sched else 0.0,
            "out": ms(f - p) if f is not None and p is not None else None,
            "learner": ms(c - f) if c is not None and f is not None else None,
            "back": ms(i - c) if i is not None and c is not None else None,
        }
        known = {k: v for k, v in legs.items() if v is not None}
        misses.append(
            {
                "t": round(t_sched, 6),
                "stamp": prev,
                "legs_ms": legs,
                "late_by_ms": ms(i - t_sched) if i is not None else None,
                "step_started_late_ms": ms(started - t_sched),
                "worst": max(known, key=known.get) if i is not None else "lost",
                "learner_phase": phase(f if f is not None else t_sched),
                "steal_ms": steal_near(t_sched),
            }
        )
    # Steps that started half a period or more after their tick (the sim's own stalls: an
    # overrun skips the slots such a step takes), with the steal time around them.
    late = {stamp: (t, a, b) for k, stamp, t, a, b in sim if k == "late"}
    service = {stamp: a for k, stamp, _t, a, _b in sim if k == "service"}

    def where(t_sched: float, stamp: int, prev: int) -> dict:
        """The sim's loop before a late step (its `late` row, with the tick's stamp): when
        it came round after the previous step, its 1 Hz stats, how far past the tick its
        wait returned, and the services after the previous step (if 1 ms or more)."""
        if stamp not in late:
            return {}
        top, top_ms, wait_ms = late[stamp]
        return {
            "loop_top_after_tick_ms": ms(top - t_sched),
            "stats_ms": round(top_ms, 3),
            "wait_returned_after_tick_ms": round(wait_ms, 3),
            "previous_service_ms": round(service.get(prev, 0.0), 3),
        }

    late_starts = [
        {
            "t": round(t, 6),
            "started_late_ms": ms(a - t),
            "steal_ms": steal_near(t),
            **where(t, stamp, prev[1]),
        }
        for prev, (t, stamp, a, _b) in itertools.pairwise(ticks)
        if period > 0 and a - t >= period / 2 and (window is None or window[0] <= t <= window[1])
    ]
    in_window = [
        a for t, a in steals if window is None or window[0] - period <= t <= window[1] + period
    ]
    return {
        "ticks": n_ticks,
        "missed": len(misses),
        "missed_with_steal": sum(m["steal_ms"] > 0 for m in misses),
        "steal_ms": round(sum(in_window), 1),
        "steal_events": len(in_window),
        "by_leg": dict(Counter(m["worst"] for m in misses)),
        "by_phase": dict(Counter(m["learner_phase"] for m in misses)),
        "misses": misses,
        "late_starts": late_starts,
    }
