"""Lab results placed at their sample time on the trend's time axis (tse_hmi.lab_points)."""
from __future__ import annotations

import math

import pytest

from tse_hmi.lab_points import MAX_LAB_POINTS, ClockMap, LabPoints


def test_identity_clock_places_the_window_middle():
    lab = LabPoints(ClockMap(10, identity=True))
    p = lab.add_message([1000.0, 1050.0, 2.5, 800.0])
    assert p is not None and p.t == 1025.0 and p.melt_index == 2.5
    assert lab.window() == [{'t': 1025.0, 'mi': 2.5, 'viscosity': 800.0,
                             'sample_start_s': 1000.0, 'sample_end_s': 1050.0}]
    # a latched result delivered again is not a second point; NaN viscosity is None
    assert lab.add_message([1000.0, 1050.0, 2.5, 800.0]) is None and len(lab) == 1
    lab.add_message([2000.0, 2050.0, 3.0, math.nan])
    assert lab.window(1100.0)[0]['viscosity'] is None
    assert [q['t'] for q in lab.window(newest=1)] == [2025.0]


def test_sim_clock_at_ten_times_real_time_is_interpolated_not_offset():
    """Station on system time, line on a 10x sim clock: the frame time of a sample is read off
    the recorded pairs; an offset taken at arrival would be off by 9/10 of the delay."""
    cm = ClockMap(100)
    wall0 = 1.7e9
    for k in range(50):                     # one pair a wall second: sim runs 10 s per s
        cm.record(100.0 + 10.0 * k, wall0 + k)
    lab = LabPoints(cm)
    p = lab.add_message([200.0, 250.0, 2.0, 900.0])      # middle 225 s of sim time
    assert p.t == pytest.approx(wall0 + 12.5)
    assert cm.to_frame(100.0) == wall0 and cm.to_frame(590.0) == wall0 + 49
    # outside the recorded clock: not placed, and said so
    assert lab.add_message([10.0, 60.0, 2.0, 900.0]) is None
    assert lab.unplaced == 1 and 'outside the recorded clock' in lab.last_problem
    assert cm.to_frame(600.0) is None and cm.to_frame(math.nan) is None


def test_clock_map_bounded_and_restarts_when_the_clock_goes_back():
    cm = ClockMap(5)
    for k in range(10):
        cm.record(float(k), 100.0 + k)
    assert len(cm) == 5 and cm.to_frame(4.0) is None and cm.to_frame(7.5) == 107.5
    cm.record(7.0, 200.0)                   # clock back: a new map
    assert len(cm) == 1 and cm.to_frame(7.0) == 200.0
    cm.record(7.0, 201.0)                   # a repeated clock value adds nothing
    cm.record(math.inf, 202.0)
    assert len(cm) == 1
    with pytest.raises(ValueError):
        ClockMap(1)


def test_malformed_results_are_counted_and_the_points_bounded_and_ordered():
    lab = LabPoints(ClockMap(10, identity=True), maxlen=3)
    for bad in ([1.0, 2.0, 3.0], [50.0, 10.0, 2.0, 1.0], [0.0, 1.0, -2.0, 1.0]):
        assert lab.add_message(bad) is None
    assert lab.rejected == 3 and len(lab) == 0
    for start in (300.0, 100.0, 200.0, 400.0):   # out of sample order: kept in time order
        lab.add_message([start, start + 50.0, 2.0, 900.0])
    assert [p['t'] for p in lab.window()] == [225.0, 325.0, 425.0]
    assert MAX_LAB_POINTS == LabPoints(ClockMap(2)).__dict__['_points'].maxlen
