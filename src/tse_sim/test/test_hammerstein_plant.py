"""HammersteinPlant: fitted to Table 7.1's local gains and time constants, and not eq. 7.3."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from tse_sim.hammerstein_plant import (
    TABLE_7_1_GAINS, TABLE_7_1_SPEEDS_RPM, TABLE_7_1_TIME_CONSTANTS_S, HammersteinCommands,
    HammersteinPlant, HammersteinSettings)
from tse_sim.profile import load_profile

#: Noise-free, ideal drive (the command is the speed), to read the model's own response.
QUIET = dict(drive_time_constant_s=0.0, drive_rate_rpm_s=1e6, speed_offset_rpm=0.0,
             melt_temperature_noise_c=0.0, screw_speed_noise_rpm=0.0)


def _plant(**kw) -> HammersteinPlant:
    return HammersteinPlant(HammersteinSettings(**{**QUIET, **kw}), dt_s=0.1)


def _step_response(plant: HammersteinPlant, n0: float, dn: float, duration_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Settle at n0, then step to n0 + dn; (t, T_m - T_m(0))."""
    plant.reset()
    for _ in range(100):                      # go to n0, hold past any dead time
        plant.step(HammersteinCommands(n0))
    plant._x = plant.static_map(n0)          # noqa: SLF001 (start at steady state)
    y0 = plant.melt_temperature_c
    n = int(round(duration_s / plant.dt_s))
    t, y = np.empty(n), np.empty(n)
    for k in range(n):
        m = plant.step(HammersteinCommands(n0 + dn))
        t[k], y[k] = m.time_s, m.die_melt_temperature_c - y0
    return t - t[0] + plant.dt_s, y


def test_fitted_values_are_table_7_1():
    np.testing.assert_allclose(TABLE_7_1_GAINS, (0.1353, 0.1284, 0.1148), atol=5e-4)
    np.testing.assert_allclose(TABLE_7_1_TIME_CONSTANTS_S, (48.2, 46.7, 55.9), atol=0.1)


@pytest.mark.parametrize('i', range(3))
def test_local_gain_and_time_constant_at_the_table_speeds(i):
    plant = _plant()
    n0 = TABLE_7_1_SPEEDS_RPM[i]
    assert plant.gain(n0) == pytest.approx(TABLE_7_1_GAINS[i], rel=1e-9)
    assert plant.time_constant(n0) == pytest.approx(TABLE_7_1_TIME_CONSTANTS_S[i], rel=1e-9)
    # the static map's slope is the gain (finite difference of f)
    slope = (plant.static_map(n0 + 0.01) - plant.static_map(n0 - 0.01)) / 0.02
    assert slope == pytest.approx(TABLE_7_1_GAINS[i], rel=1e-6)
    # a small step: steady gain and the 63 % time are Table 7.1's
    dn = 0.2
    t, y = _step_response(plant, n0, dn, 12 * TABLE_7_1_TIME_CONSTANTS_S[i])
    assert y[-1] / dn == pytest.approx(TABLE_7_1_GAINS[i], rel=2e-3)
    t63 = t[np.argmax(y >= (1.0 - math.exp(-1.0)) * y[-1])]
    assert t63 == pytest.approx(TABLE_7_1_TIME_CONSTANTS_S[i], abs=0.6)


def test_reference_point_and_rest():
    plant = HammersteinPlant(seed=1)
    m = plant.reset()
    assert plant.static_map(140.0) == pytest.approx(211.0)
    assert plant.held_commands.screw_speed_rpm == pytest.approx(139.0)   # +1 rpm offset
    assert plant.actual_speed_rpm == pytest.approx(140.0)
    assert m.die_melt_temperature_c == pytest.approx(211.0, abs=0.3)
    # held: without a command it stays at rest (only the noise moves the measurement)
    for _ in range(100):
        plant.step()
    assert plant.melt_temperature_c == pytest.approx(211.0, abs=1e-9)


def test_dead_time_delays_the_response():
    plant = _plant(dead_times_s=(4.0, 4.0, 4.0))
    t, y = _step_response(plant, 130.0, 1.0, 20.0)
    assert np.all(y[t < 4.0 - 1e-9] == 0.0)
    assert y[t >= 4.15][0] > 0.0


def test_drive_follows_rate_limit_and_offset():
    plant = HammersteinPlant(HammersteinSettings(screw_speed_noise_rpm=0.0), dt_s=0.1)
    plant.reset()
    plant.step(HammersteinCommands(159.0))
    assert plant.actual_speed_rpm - 140.0 <= 10.0 * 0.1 + 1e-12
    for _ in range(200):
        plant.step()
    assert plant.actual_speed_rpm == pytest.approx(160.0, abs=1e-6)


def _eq73_static(n: float) -> float:
    """Eq. 7.3's static map from the thesis_ch7 profile: triangular weights on N with peaks
    at the centres, flat outside, each local model T_i + K_i (N - c_i)."""
    mm = load_profile('thesis_ch7').melt_temperature.multimodel
    c = np.array(mm.centres_rpm)
    h = np.zeros(len(c))
    if n <= c[0]:
        h[0] = 1.0
    elif n >= c[-1]:
        h[-1] = 1.0
    else:
        j = int(np.searchsorted(c, n)) - 1
        a = (n - c[j]) / (c[j + 1] - c[j])
        h[j], h[j + 1] = 1.0 - a, a
    return float(sum(hi * (ti + ki * (n - ci))
                     for hi, ti, ki, ci in zip(h, mm.operating_points_c, mm.gains, c)))


def test_it_is_not_eq_7_3():
    plant = _plant()
    # between the first two centres eq. 7.3's static slope is the centre temperatures' rise
    # (209 -> 209.5 over 20 rpm, plus the weighted local slopes' cancellation) while the
    # Hammerstein plant keeps the local gain of about 0.13 degC/rpm
    d = 0.5
    eq73 = (_eq73_static(120.0 + d) - _eq73_static(120.0 - d)) / (2 * d)
    ham = (plant.static_map(120.0 + d) - plant.static_map(120.0 - d)) / (2 * d)
    assert ham == pytest.approx(0.1327, abs=1e-3)
    assert eq73 < 0.05
    assert ham > 3.0 * eq73
    # and the levels disagree away from 140 rpm (no centre temperatures in it)
    assert abs(plant.static_map(110.0) - _eq73_static(110.0)) > 1.0


def test_seeded_noise_is_reproducible():
    a = HammersteinPlant(seed=4)
    b = HammersteinPlant(seed=4)
    ya = [a.step(HammersteinCommands(150.0)).die_melt_temperature_c for _ in range(50)]
    yb = [b.step(HammersteinCommands(150.0)).die_melt_temperature_c for _ in range(50)]
    assert ya == yb
    a.reset()
    assert a.step(HammersteinCommands(150.0)).die_melt_temperature_c == ya[0]


def test_non_finite_command_is_ignored():
    plant = _plant()
    plant.reset()
    plant.step(HammersteinCommands(150.0))
    plant.step(HammersteinCommands(math.nan))
    assert plant.held_commands.screw_speed_rpm == 150.0


@pytest.mark.parametrize('kw, match', [
    (dict(speeds_rpm=(110.0, 110.0, 150.0)), 'speeds_rpm'),
    (dict(gains_c_per_rpm=(0.1, 0.1)), 'gains_c_per_rpm'),
    (dict(time_constants_s=(48.0, -1.0, 55.0)), 'time_constants_s'),
    (dict(dead_times_s=(0.0, -1.0, 0.0)), 'dead_times_s'),
    (dict(drive_rate_rpm_s=0.0), 'drive_rate_rpm_s'),
])
def test_bad_settings(kw, match):
    with pytest.raises(ValueError, match=match):
        HammersteinSettings(**kw)


def test_settings_are_frozen():
    s = HammersteinSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.speed_offset_rpm = 0.0  # type: ignore[misc]
