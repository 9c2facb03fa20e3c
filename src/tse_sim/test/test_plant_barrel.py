"""Barrel zones: local PI holds the set-points; zone 4 oscillates above 200 rpm (thesis ch. 3)."""
from __future__ import annotations

import numpy as np
import pytest

from tse_sim.barrel import BarrelZones
from tse_sim.plant import Commands, ExtruderPlant


def _zones(ys):
    return np.array([y.barrel_zone_temperatures_c for y in ys])


def test_zones_start_at_their_set_points_and_recover_after_a_speed_change(ch6, sim):
    plant = ExtruderPlant(ch6, noise=False)
    ys = sim.run(plant, Commands(159.0, 6.0), 900.0)
    z = _zones(ys)
    # The viscous heat rises with N^1.8: the kneading zones warm first, then the PI pulls back.
    assert z[:, 3].max() - 210.0 > 0.3
    np.testing.assert_allclose(z[-1], 210.0, atol=0.01)
    assert not plant.barrel.cooling[3]


def test_zone_4_oscillates_above_200_rpm_with_the_melt_6_degc_hotter(ch6, sim):
    plant = ExtruderPlant(ch6, noise=False)
    sim.run(plant, Commands(214.0, 6.0), 600.0)
    ys = sim.run(plant, None, 300.0)
    z4 = _zones(ys)[:, 3]
    assert z4.max() - z4.min() > 2.0                           # a sustained cycle
    crossings = np.count_nonzero(np.diff(np.sign(z4 - z4.mean())))
    assert crossings >= 10                                     # periodic, not a drift
    tm = np.array([y.die_melt_temperature_c for y in ys])
    assert np.all(tm - z4 > 6.0)
    others = _zones(ys)[:, [0, 1, 2, 4]]
    assert np.ptp(others, axis=0).max() < 0.5                 # only zone 4 cycles


def test_zone_4_settles_below_200_rpm(ch6, sim):
    plant = ExtruderPlant(ch6, noise=False)
    sim.run(plant, Commands(189.0, 6.0), 900.0)
    z4 = _zones(sim.run(plant, None, 300.0))[:, 3]
    assert np.ptp(z4) < 0.05


def test_heater_output_needed_falls_to_zero_in_zone_4_at_200_rpm(ch6):
    b = BarrelZones(ch6.barrel, 140.0, 0.1)
    u = b.steady_heater(200.0)
    assert u[3] == pytest.approx(0.0, abs=2e-3)
    assert all(0.0 < v < 1.0 for v in b.steady_heater(140.0))
    assert b.steady_heater(220.0)[3] < 0.0                    # cooling needed: the relay cycles
