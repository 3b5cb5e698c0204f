"""The per-tick trace of a realtime loop and its reading (ros/trace.py): real CSV files."""

from __future__ import annotations

from cmaml_ros.ros.trace import MARKS, TickTrace, analyse

PERIOD = 0.02


def _write(tmp_path, back_late_at: int, sim_late_at: int, lost_at: int):
    """Ten ticks 20 ms apart; a command 2 ms after each frame, except: the one for the frame
    of tick back_late_at comes back 25 ms late, the frame of tick sim_late_at goes out 22 ms
    after its tick (the sim overran), and the command for lost_at's frame never comes."""
    sim, learner = (
        TickTrace(tmp_path / "sim.csv", "sim"),
        TickTrace(tmp_path / "learner.csv", "learner"),
    )
    fresh_next = True
    learner.row("mark", 0, 99.0, MARKS["update_start"])  # before every row: in its update
    for k in range(10):
        t = 100.0 + k * PERIOD
        stamp = (k + 1) * 1000
        sim.row("tick", stamp, t, t + 0.0001, 1.0 if fresh_next else 0.0)
        p = t + (0.022 if k == sim_late_at else 0.0005)
        sim.row("pub", stamp, p)
        learner.row("frame", stamp, p + 0.0005)
        learner.row("cmd_out", stamp, p + 0.001)
        back = 0.025 if k == back_late_at else 0.001
        if k != lost_at:
            sim.row("cmd_in", stamp, p + 0.001 + back, 1e3 * (0.001 + back))
        arrival = p + 0.001 + back
        fresh_next = k != lost_at and arrival <= t + PERIOD
    sim.close()
    learner.close()


def test_each_missed_tick_is_put_on_the_leg_that_was_late(tmp_path):
    _write(tmp_path, back_late_at=2, sim_late_at=5, lost_at=7)
    rep = analyse(tmp_path)
    tr = TickTrace(tmp_path / "m.csv", "learner")
    tr.mark("saved")  # (a mark is a row at the time it is made)
    tr.close()
    assert ",mark,0," in (tmp_path / "m.csv").read_text()
    assert rep["ticks"] == 9  # (the first tick has no tick before it)
    assert rep["missed"] == 3
    worst = {m["stamp"]: m["worst"] for m in rep["misses"]}
    assert worst == {3000: "back", 6000: "sim", 8000: "lost"}
    lost = next(m for m in rep["misses"] if m["stamp"] == 8000)
    assert lost["legs_ms"]["back"] is None and lost["late_by_ms"] is None
    assert rep["by_phase"] == {"update process": 3}
    # a window leaves the ticks outside it out
    assert analyse(tmp_path, (100.0 + 3.5 * PERIOD, 200.0))["missed"] == 2


def test_the_buffer_is_written_every_flush_and_at_close(tmp_path):
    tr = TickTrace(tmp_path / "x.csv", "sim")
    tr.row("tick", 1, 1.0)
    assert "tick" not in (tmp_path / "x.csv").read_text(), "kept in memory until a flush"
    tr.flush()
    tr.row("tick", 2, 2.0)
    tr.close()
    lines = (tmp_path / "x.csv").read_text().splitlines()
    assert lines[0] == "process,kind,stamp,t,a,b" and len(lines) == 3


def test_a_step_that_overran_skips_the_slots_it_took():
    from cmaml_ros.sim.node import next_slot

    assert next_slot(1.0, 1.005, 0.02) == (1.02, 0)  # on time: the next slot
    assert next_slot(1.0, 1.02, 0.02) == (1.02, 0)  # (just in time)
    nxt, skipped = next_slot(1.0, 1.021, 0.02)  # ran 1 ms into the next slot: skip it
    assert skipped == 1 and abs(nxt - 1.04) < 1e-12
    nxt, skipped = next_slot(1.0, 1.075, 0.02)  # three slots taken
    assert skipped == 3 and abs(nxt - 1.08) < 1e-12


def test_steal_time_is_put_on_the_misses_and_late_steps_it_was_near(tmp_path):
    _write(tmp_path, back_late_at=2, sim_late_at=5, lost_at=7)
    # a hypervisor stall seen 10 ms after tick 6 (the tick the sim's overrun made miss): put
    # on that miss, not on tick 8's (two periods on) nor tick 3's
    rows = (tmp_path / "sim.csv").read_text()
    (tmp_path / "sim.csv").write_text(rows + f"sim,steal,0,{100.0 + 6 * PERIOD + 0.01},20.0,0\n")
    rep = analyse(tmp_path)
    steal = {m["stamp"]: m["steal_ms"] for m in rep["misses"]}
    assert steal == {3000: 0.0, 6000: 20.0, 8000: 0.0}, "only the miss it was near"
    assert rep["missed_with_steal"] == 1 and rep["steal_ms"] == 20.0 and rep["steal_events"] == 1
    assert rep["late_starts"] == [], "every step started on its tick"


def test_a_steal_row_is_written_only_when_the_machines_steal_time_grew(tmp_path, monkeypatch):
    import cmaml_ros.ros.trace as trace

    clock = iter([100.0, 100.0, 130.0])
    monkeypatch.setattr(trace, "steal_ms", lambda: next(clock))
    tr = TickTrace(tmp_path / "s.csv", "sim")  # reads 100
    tr.steal()  # 100: no row
    tr.steal()  # 130: a row of 30 ms
    tr.close()
    rows = [r for r in (tmp_path / "s.csv").read_text().splitlines() if ",steal," in r]
    assert len(rows) == 1 and rows[0].split(",")[4] == "30.000000"


def test_steal_ms_reads_this_machines_counter():
    from cmaml_ros.ros.sched import steal_ms

    a = steal_ms()
    assert a is None or a >= 0.0
    b = steal_ms()
    assert a is None or b >= a


def test_a_late_step_says_where_its_loop_was(tmp_path):
    """Ticks 20 ms apart; the step of tick 3 starts 15 ms late: the services after tick
    2's step took 30 ms, so its loop came round 12 ms after its tick and its wait returned
    at once (the `service` and `late` rows the sim writes)."""
    sim = TickTrace(tmp_path / "sim.csv", "sim")
    for k in range(6):
        t, stamp = 100.0 + k * PERIOD, (k + 1) * 1000
        late = k == 3
        sim.row("tick", stamp, t, t + (0.015 if late else 0.0001), 1.0)
        if k == 2:
            sim.row("service", stamp, t + 0.0005, 30.0)
        if late:
            sim.row("late", stamp, t + 0.012, 0.2, 14.0)
    sim.close()
    TickTrace(tmp_path / "learner.csv", "learner").close()
    rep = analyse(tmp_path)
    assert rep["missed"] == 0
    (ls,) = rep["late_starts"]
    assert ls["started_late_ms"] == 15.0 and ls["steal_ms"] == 0
    assert ls["loop_top_after_tick_ms"] == 12.0 and ls["stats_ms"] == 0.2
    assert ls["wait_returned_after_tick_ms"] == 14.0 and ls["previous_service_ms"] == 30.0
