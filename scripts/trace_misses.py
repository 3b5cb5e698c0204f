"""Where the realtime sim's missed ticks come from: a traced realtime run, or the
traces of one, read back.

    python scripts/trace_misses.py run OUT [--b 1] [--seconds 120] [--busy] [--priority 0]
    python scripts/trace_misses.py read OUT

`run` drives the realtime sim with learner_node fine-tuning as `cmaml-ros bench ros` does
(bench/ros.py:_realtime), both nodes writing their per-tick traces (ros/trace.py) to OUT,
then reads them. For each missed tick (no fresh command in its window) inside the measured
window it follows the frame the sim published the tick before: sim (the frame went out after
the tick it was due for: the sim overran), out (published -> the learner took it), learner
(taken -> its command published), back (published -> the sim received it), and what the
learner was doing (collecting, or beside its update: in the update process, saving, the
callbacks). OUT/misses.json has every missed tick; a summary is printed.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from cmaml_ros.ros.trace import analyse


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("out", type=Path)
    r.add_argument("--b", type=int, default=1)
    r.add_argument("--seconds", type=float, default=120.0)
    r.add_argument("--busy", action="store_true", help="one CPU-bound process per core")
    r.add_argument("--priority", type=int, default=0, help="SCHED_FIFO of sim and learner")
    r.add_argument(
        "--slice-us", type=int, default=None, help="time_slice_us of sim and learner (ros/sched.py)"
    )
    rd = sub.add_parser("read")
    rd.add_argument("out", type=Path)
    args = ap.parse_args(argv)
    out: Path = args.out
    if args.cmd == "run":
        from cmaml_ros.bench.ros import _realtime, own_domain

        out.mkdir(parents=True, exist_ok=True)
        domain = own_domain()
        with tempfile.TemporaryDirectory(prefix="cmaml-trace-") as tmp:
            res = _realtime(
                domain, args.b, args.seconds, args.busy, tmp, args.priority, str(out),
                args.slice_us,
            )  # fmt: skip
        (out / "run.json").write_text(json.dumps(res, indent=1))
    else:
        missing = [n for n in ("run.json", "sim.csv", "learner.csv") if not (out / n).exists()]
        if missing:
            raise SystemExit(
                f"{out}: no {', '.join(missing)} (make them: trace_misses.py run {out})"
            )
    res = json.loads((out / "run.json").read_text())
    report = analyse(out, tuple(res["window_t"]))
    report["bench"] = {k: v for k, v in res.items() if k != "window_t"}
    (out / "misses.json").write_text(json.dumps(report, indent=1))
    print(
        f"B = {res['B']} {res['load']} priority {res['priority']}: the sim counted "
        f"{res['missed']} missed of {res['ticks']}; the trace {report['missed']} of "
        f"{report['ticks']} ticks"
    )
    print(f"worst leg: {report['by_leg']}; learner phase: {report['by_phase']}")
    print(
        f"steal time (the hypervisor kept the CPUs): {report['steal_ms']} ms in "
        f"{report['steal_events']} events; {report['missed_with_steal']} of the misses had some "
        "around them"
    )
    for m in report["late_starts"][:20]:
        where = {k: v for k, v in m.items() if k not in ("t", "started_late_ms", "steal_ms")}
        print(
            f"  a step started {m['started_late_ms']} ms after its tick, steal {m['steal_ms']} "
            f"ms, {where}"
        )
    for m in report["misses"][:40]:
        print(
            f"  t {m['t']:.3f} legs {m['legs_ms']} late by {m['late_by_ms']} ms, "
            f"{m['learner_phase']}, steal {m['steal_ms']} ms"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
