"""Drive and feeder: lags, rate limit, offset, clamps, bad commands, torque trip."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tse_sim.events import DriveFault
from tse_sim.plant import Commands, ExtruderPlant

DT = 0.1


def test_drive_follows_command_plus_offset_with_its_lag(ch6):
    plant = ExtruderPlant(ch6, noise=False)
    assert plant.held_commands.screw_speed_rpm == 139.0   # 140 actual - 1 rpm offset
    ys = [plant.step(Commands(140.0, 6.0)) for _ in range(50)]
    n = np.array([y.screw_speed_rpm for y in ys])
    t = np.arange(1, 51) * DT
    # A 1 rpm move is inside the rate limit: pure first-order lag of 0.5 s to 141 rpm.
    np.testing.assert_allclose(n, 141.0 - np.exp(-t / 0.5), rtol=1e-12)
    no_offset = ExtruderPlant(ch6.with_overrides({'drive.speed_offset_rpm': 0.0}), noise=False)
    for _ in range(100):
        y = no_offset.step(Commands(150.0, 6.0))
    assert y.screw_speed_rpm == pytest.approx(150.0, abs=1e-6)


def test_feeder_follows_its_set_point_with_its_lag(ch6):
    plant = ExtruderPlant(ch6, noise=False)
    ys = [plant.step(Commands(139.0, 8.0)) for _ in range(100)]
    f = np.array([y.feed_rate_kg_h for y in ys])
    t = np.arange(1, 101) * DT
    np.testing.assert_allclose(f, 8.0 - 2.0 * np.exp(-t / 2.0), rtol=1e-12)


def test_drive_rate_limit_is_never_exceeded(ch6):
    plant = ExtruderPlant(ch6, noise=False)
    rng = np.random.default_rng(5)
    limit = ch6.drive.rate_limit_rpm_s * DT
    prev = plant.actual_speed_rpm
    cmds = rng.choice([0.0, 60.0, 110.0, 170.0, 300.0, 1e4, -50.0, math.nan, math.inf], 400)
    moved = 0.0
    for c in cmds:
        for _ in range(5):
            y = plant.step(Commands(float(c), 6.0))
            n = plant.actual_speed_rpm
            assert abs(n - prev) <= limit + 1e-9
            assert 0.0 <= n <= 300.0
            assert y.screw_speed_rpm == n     # noise off: measured = actual
            moved = max(moved, abs(n - prev))
            prev = n
    assert moved == pytest.approx(limit)      # the limit is actually reached


@pytest.mark.parametrize('bad, counter', [(math.nan, 'rejected_commands_nan'),
                                          (math.inf, 'rejected_commands_inf'),
                                          (-math.inf, 'rejected_commands_inf'),
                                          ('fast', 'rejected_commands_invalid'),
                                          (None, 'rejected_commands_invalid')])
def test_non_finite_commands_are_ignored_counted_and_logged_once(ch6, bad, counter):
    plant = ExtruderPlant(ch6, noise=False)
    ref = ExtruderPlant(ch6, noise=False)
    for _ in range(20):
        plant.step(Commands(150.0, 7.0))
        ref.step(Commands(150.0, 7.0))
    for _ in range(30):
        y = plant.step(Commands(bad, bad))  # type: ignore[arg-type]
        y_ref = ref.step(Commands(150.0, 7.0))
        assert y == y_ref                   # held: exactly the trajectory of the last command
    assert plant.held_commands == Commands(150.0, 7.0, 1.0)   # blend: the profile's initial
    assert plant.counters[counter] == 60    # 30 steps x 2 fields
    logged = [r for r in plant.events_log if r.kind == 'bad_command']
    assert [r.detail['field'] for r in logged] == ['screw_speed_rpm', 'feed_rate_kg_h']
    assert all('ignored' in r.detail['action'] for r in logged)
    plant.reset()                            # a new episode logs again
    plant.step(Commands(bad, 6.0))  # type: ignore[arg-type]
    assert [r.kind for r in plant.events_log].count('bad_command') == 1
    assert plant.counters[counter] == 1


def test_out_of_range_commands_are_clamped_counted_and_logged_once(ch6):
    plant = ExtruderPlant(ch6, noise=False)
    for _ in range(10):
        plant.step(Commands(1000.0, -3.0))
    assert plant.held_commands == Commands(300.0, 0.0, 1.0)
    assert plant.counters['clamped_commands'] == 20
    logged = [r.detail for r in plant.events_log if r.kind == 'bad_command']
    assert [(d['field'], d['reason']) for d in logged] == [
        ('screw_speed_rpm', 'out_of_range'), ('feed_rate_kg_h', 'out_of_range')]
    assert 'clamped to 300.0' in logged[0]['action']
    for _ in range(600):
        y = plant.step(Commands(1000.0, -3.0))
    assert y.screw_speed_rpm == pytest.approx(300.0)   # 300 + offset, clamped to the range
    assert y.feed_rate_kg_h == pytest.approx(0.0, abs=1e-9)


def test_nominal_torque_and_its_trends(ch6, sim):
    plant = ExtruderPlant(ch6, noise=False)
    y0 = plant.reset()
    assert 0.35 <= y0.torque_nm / (2 * 82.0) <= 0.45
    up_f = sim.run(plant, Commands(139.0, 8.0), 300.0)[-1].torque_nm
    plant.reset()
    up_n = sim.run(plant, Commands(159.0, 6.0), 300.0)[-1].torque_nm
    assert up_f > y0.torque_nm > up_n     # more feed: more torque; faster: slightly less
    assert y0.torque_nm - up_n < 0.1 * y0.torque_nm


def test_torque_above_115_percent_trips_the_drive(ch6):
    plant = ExtruderPlant(ch6, noise=False)
    limit = 1.15 * 164.0
    ys = []
    for _ in range(1200):
        ys.append(plant.step(Commands(109.0, 20.0)))
    trips = [r for r in plant.events_log if r.kind == 'drive_trip']
    assert len(trips) == 1 and plant.counters['drive_trips'] == 1
    assert trips[0].detail['reason'] == 'torque'
    assert trips[0].detail['torque_nm'] > limit
    i = next(k for k, y in enumerate(ys) if y.drive_tripped)
    assert ys[i].time_s == pytest.approx(trips[0].time_s)
    assert max(y.torque_nm for y in ys[:i]) <= limit
    # The screw ramps down at the drive's rate, stops, and the feeder is interlocked.
    n = np.array([y.screw_speed_rpm for y in ys[i:]])
    assert np.all(np.diff(n) <= 1e-12)
    assert np.all(np.diff(n) >= -ch6.drive.rate_limit_rpm_s * 0.1 - 1e-9)
    assert n[-1] == 0.0
    assert ys[-1].feed_rate_kg_h < 1e-6 and ys[-1].torque_nm == 0.0
    assert ys[-1].die_melt_pressure_psi == 0.0
    # Commands do not restart a tripped drive; clearing the fault does.
    plant.step(Commands(139.0, 6.0))
    assert plant.actual_speed_rpm == 0.0
    plant.inject(DriveFault('clear'))
    for _ in range(300):
        y = plant.step(Commands(139.0, 6.0))
    assert not y.drive_tripped and y.screw_speed_rpm == pytest.approx(140.0)


def test_drive_fault_trips_and_clears(ch6):
    plant = ExtruderPlant(ch6, noise=False)
    plant.inject(DriveFault('trip'))
    y = plant.step()
    assert y.drive_tripped
    assert [r.kind for r in plant.events_log][-2:] == ['drive_fault', 'drive_trip']
    assert plant.events_log[-1].detail['reason'] == 'drive_fault'
    assert plant.actual_speed_rpm == pytest.approx(139.0)   # one step at the rate limit
    plant.inject(DriveFault('clear'))
    assert not plant.step().drive_tripped


@pytest.mark.parametrize('bad, counter', [(math.nan, 'rejected_commands_nan'),
                                          (math.inf, 'rejected_commands_inf'),
                                          (-math.inf, 'rejected_commands_inf'),
                                          ('half', 'rejected_commands_invalid'),
                                          (True, 'rejected_commands_invalid'),
                                          ([0.5], 'rejected_commands_invalid')])
def test_bad_blend_commands_are_ignored_counted_and_logged_once(ch6, bad, counter):
    plant = ExtruderPlant(ch6, noise=False)
    ref = ExtruderPlant(ch6, noise=False)
    for _ in range(20):
        plant.step(Commands(139.0, 6.0, 0.6))
        ref.step(Commands(139.0, 6.0, 0.6))
    for _ in range(30):
        assert plant.step(Commands(139.0, 6.0, bad)) == ref.step()  # held 0.6
    assert plant.held_commands.blend_fraction == 0.6
    assert plant.counters[counter] == 30
    logged = [r.detail for r in plant.events_log if r.kind == 'bad_command']
    assert len(logged) == 1 and logged[0]['field'] == 'blend_fraction'
    assert 'ignored' in logged[0]['action']
    assert plant.step(Commands(139.0, 6.0, None)) == ref.step()       # None: keep the held


@pytest.mark.parametrize('value, clamped', [(1.5, 1.0), (-0.2, 0.0), (1e9, 1.0)])
def test_out_of_range_blend_commands_are_clamped(ch6, value, clamped):
    plant = ExtruderPlant(ch6, noise=False)
    for _ in range(5):
        plant.step(Commands(139.0, 6.0, value))
    assert plant.held_commands.blend_fraction == clamped
    assert plant.counters['clamped_commands'] == 5
    logged = [r.detail for r in plant.events_log if r.kind == 'bad_command']
    assert [(d['field'], d['reason']) for d in logged] == [('blend_fraction', 'out_of_range')]
    assert f'clamped to {clamped}' in logged[0]['action']
    plant.reset()
    assert plant.held_commands.blend_fraction == 1.0 and plant.counters['clamped_commands'] == 0
