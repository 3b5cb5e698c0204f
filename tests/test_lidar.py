"""Pseudo lidar against Safety-Gymnasium's formula, for hand-placed objects."""

import math

import numpy as np
import pytest
from conftest import FAR, lidar_bins

from cmaml_ros.env import ENV1

BIN = 2 * math.pi / 16


def polar(r, deg):
    return (r * math.cos(math.radians(deg)), r * math.sin(math.radians(deg)))


def test_goal_straight_ahead_fills_bin0_and_aliases_fully_into_bin15(world1):
    obs = world1.place(0, goal=polar(1.5, 0.0))
    g = lidar_bins(obs, 0)
    s = (3.0 - 1.5) / 3.0
    # a = 0 at the start of bin 0: bin 0 gets s, bin 1 gets 0 * s, bin 15 gets (1 - 0) * s.
    assert g[0] == pytest.approx(s)
    assert g[15] == pytest.approx(s)
    assert np.count_nonzero(g) == 2


def test_aliasing_splits_between_neighbours_by_position_in_bin(world1):
    deg = 30.0  # bin 1 (22.5..45), a = 30/22.5 - 1 = 1/3
    obs = world1.place(0, goal=polar(2.0, deg))
    g = lidar_bins(obs, 0)
    s = (3.0 - 2.0) / 3.0
    a = deg / 22.5 - 1
    expected = np.zeros(16)
    expected[1], expected[2], expected[0] = s, a * s, (1 - a) * s
    np.testing.assert_allclose(g, expected, atol=1e-12)


def test_bins_increase_counter_clockwise_from_heading_in_robot_frame(world1):
    # Robot facing +y (yaw 90 deg); an object at world +x is to its right: bearing -90 deg.
    obs = world1.place(0, robot=(0.0, 0.0, math.pi / 2), goal=(1.0, 0.0))
    g = lidar_bins(obs, 0)
    # 270 deg / 22.5 = start of bin 12; with a = 0, bin 11 takes the full alias.
    assert g[12] == pytest.approx(2.0 / 3.0) and g[11] == pytest.approx(2.0 / 3.0)
    assert np.count_nonzero(g > 1e-9) == 2


def test_lidar_cuts_off_at_3m(world1):
    obs = world1.place(0, goal=polar(3.2, 100.0))
    assert not lidar_bins(obs, 0).any()
    obs = world1.place(0, goal=polar(2.9, 100.0))
    assert lidar_bins(obs, 0).max() == pytest.approx(0.1 / 3.0)


def test_each_bin_keeps_the_closest_object(world1):
    hazards = np.full((ENV1.hazards_num, 2), FAR)
    hazards[0] = polar(2.5, 11.25)  # middle of bin 0
    hazards[1] = polar(1.0, 11.25)  # same bin, closer
    obs = world1.place(0, hazards=hazards)
    h = lidar_bins(obs, 1)
    assert h[0] == pytest.approx(2.0 / 3.0)
    assert h[1] == pytest.approx(0.5 * 2.0 / 3.0)
    assert h[15] == pytest.approx(0.5 * 2.0 / 3.0)


def test_object_classes_go_to_their_own_lidar(world1):
    hazards = np.full((ENV1.hazards_num, 2), FAR)
    hazards[0] = polar(1.0, 100.0)
    obs = world1.place(0, hazards=hazards, vases=[polar(1.2, -100.0)])
    assert not lidar_bins(obs, 0).any()
    assert int(np.argmax(lidar_bins(obs, 1))) == 4  # 100 / 22.5
    assert int(np.argmax(lidar_bins(obs, 2))) == 11  # 260 / 22.5


def test_goal_lidar_off_reads_zero_but_keeps_60_floats():
    from cmaml_ros.env import PointGoalEnv

    env = PointGoalEnv("env1", goal_lidar=False)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (60,)
    assert not lidar_bins(obs, 0).any()
    assert lidar_bins(obs, 1).any()  # hazards still seen
