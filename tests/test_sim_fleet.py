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
