"""The sim's robots without topics (sim/fleet.py): what the e-stop does to a frame."""

from __future__ import annotations

import logging

import numpy as np

from cmaml_ros.msgs_py.convert import COL_CMD, COL_FIELDS, COL_HELD, COL_SLOT
from cmaml_ros.sim.fleet import Fleet


def _fleet(b=2):
    counts = {"steps": 0, "estop_steps": 0, "estop_ends": 0}
    fleet = Fleet(b, logging.getLogger("fleet"), counts)
    frame = fleet.reset("env2", False, [3] * b)
    assert frame.started == list(range(b)) and frame.rows[:, COL_SLOT].tolist() == list(range(b))
    return fleet, counts


def test_an_estop_that_ends_the_episode_makes_its_step_terminal_and_starts_the_next_unstopped():
    fleet, counts = _fleet()
    fleet.set_estop(True, robot=1)
    frame = fleet.step(np.full((2, 2), 0.5), estop_ends=True, budget=-1.0)
    assert [i for i, _info in frame.ended] == [1] and frame.ended[0][1]["estop"] is True
    assert (
        frame.rows[1, COL_FIELDS["terminated"]] == 1
        and frame.rows[0, COL_FIELDS["terminated"]] == 0
    )
    assert frame.rows[:, COL_HELD].tolist() == [0, 0]  # a terminal step is learned from
    assert frame.started == [1] and fleet.episodes.tolist() == [0, 1]
    assert not fleet.estop.any() and counts["estop_ends"] == 1 and counts["steps"] == 1
    fleet.close()


def test_an_estop_that_holds_keeps_the_robot_still_and_marks_its_steps_held():
    fleet, counts = _fleet()
    fleet.set_estop(True)  # every robot
    for _ in range(5):
        frame = fleet.step(np.ones((2, 2)), estop_ends=False, budget=-1.0)
    assert frame.rows[:, COL_HELD].tolist() == [1, 1] and not frame.ended
    assert np.allclose(fleet.env.world.qvel[:, 0:2], 0.0) and counts["estop_steps"] == 10
    # the row says the command received, not the zero the e-stop applied (held says that)
    assert frame.rows[:, COL_CMD : COL_CMD + 2].tolist() == [[1, 1], [1, 1]]
    fleet.set_estop(False)
    frame = fleet.step(np.array([[0.25, -0.5], [1.0, 0.0]]), estop_ends=False, budget=-1.0)
    assert frame.rows[:, COL_HELD].tolist() == [0, 0]
    assert frame.rows[:, COL_CMD : COL_CMD + 2].tolist() == [[0.25, -0.5], [1.0, 0.0]]
    fleet.close()


def _ports(fleet, counts, mode, commands, frames, stop_after, rate_hz=200.0, brake=None):
    """The loop's ports on the real fleet: its steps' frames kept, services counted."""
    from cmaml_ros.sim.loop import LoopPorts

    served = []
    ports = LoopPorts(
        num_envs=fleet.num_envs,
        mode=lambda: mode,
        rate_hz=lambda: rate_hz,
        commands=commands,
        step=lambda a: frames.append(fleet.step(a, estop_ends=True, budget=-1.0)),
        service_control=lambda: served.append(len(frames)),
        every_second=lambda window, now: (now, dict(counts)),
        counts=counts,
        brake=brake or (lambda _since, last: last),
        stamp=lambda: len(frames),
        running=lambda: len(frames) < stop_after,
    )
    return ports, served


def test_the_lockstep_loop_steps_once_per_command_in_order_and_serves_between():
    """sim/loop.py on the sim's ROS-free parts: every command is one step of every robot,
    in arrival order (each frame's rows carry the command received), and services run at
    least every 20 commands, never mid-command."""
    from cmaml_ros.sim.loop import run_loop

    fleet, _ = _fleet()
    counts = {"steps": 0, "estop_steps": 0, "estop_ends": 0, "late": 0, "overruns": 0}
    fleet.counts = counts
    rng = np.random.default_rng(3)
    sent = [rng.uniform(-1, 1, (2, 2)) for _ in range(70)]
    queue = list(sent)
    frames: list = []

    def commands(_timeout):  # up to 7 arrive at once, as a burst from the wait set would
        got, queue[:7] = queue[:7], []
        return got

    ports, served = _ports(fleet, counts, "lockstep", commands, frames, stop_after=len(sent))
    run_loop(ports)
    assert len(frames) == len(sent) == counts["steps"]
    for frame, a in zip(frames, sent, strict=True):
        assert np.allclose(frame.rows[:, COL_CMD : COL_CMD + 2], a)
    gaps = np.diff([0, *served])
    assert served and gaps.max() <= 21, served  # at most 20 commands (a burst's rest) apart
    fleet.close()


def test_the_realtime_loop_holds_the_last_command_and_counts_ticks_without_one():
    """Realtime: one step per tick; a tick with no fresh command is late and steps on the
    last one, through the watchdog's hand (here: the last command, no brake)."""
    from cmaml_ros.sim.loop import run_loop

    fleet, _ = _fleet()
    counts = {"steps": 0, "estop_steps": 0, "estop_ends": 0, "late": 0, "overruns": 0}
    fleet.counts = counts
    given = {3: np.full((2, 2), 0.5), 10: np.full((2, 2), -0.25)}  # fresh on these ticks
    frames: list = []

    def commands(_timeout):
        a = given.pop(len(frames), None)
        return [a] if a is not None else []

    ports, _ = _ports(fleet, counts, "realtime", commands, frames, stop_after=15)
    run_loop(ports)
    received = [f.rows[0, COL_CMD : COL_CMD + 2].tolist() for f in frames]
    assert received[:3] == [[0.0, 0.0]] * 3 and received[3:10] == [[0.5, 0.5]] * 7
    assert received[10:] == [[-0.25, -0.25]] * 5
    assert counts["late"] == 13 and counts["steps"] == 15
    fleet.close()
