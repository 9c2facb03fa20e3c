"""The model-mismatch plant set: each variant changes what it says and nothing else."""
from __future__ import annotations

import numpy as np
import pytest

from tse_sim.hammerstein_plant import HammersteinPlant
from tse_sim.mismatch_set import (
    CH6_CHANNELS, CH6_SET, CH7_SET, ch6_overrides, ch7_overrides, scale_time, variant)
from tse_sim.plant import Commands, ExtruderPlant
from tse_sim.profile import load_profile


def _ch(profile, key):
    group, name = key.split('.')
    return getattr(getattr(profile, group), name)


def _dominant_tau(num, den) -> float:
    """Slowest time constant of a transfer function (s)."""
    return float(max(-1.0 / np.real(np.roots(den))))


def test_names_are_unique_and_every_variant_builds():
    names = [v.name for v in (*CH6_SET, *CH7_SET)]
    assert len(names) == len(set(names))
    for v in (*CH6_SET, *CH7_SET):
        plant = v.build(seed=0)
        m = plant.reset()
        assert np.isfinite(m.die_melt_temperature_c)
        assert isinstance(plant, HammersteinPlant if v.kind == 'hammerstein'
                          else ExtruderPlant)
        assert v.chapter == (6 if v in CH6_SET else 7)


def test_nominal_variants_are_the_profiles():
    assert variant('nominal').overrides == {}
    assert variant('eq73').overrides == {}
    assert variant('eq73').profile == 'thesis_ch7'


@pytest.mark.parametrize('factor', [0.7, 1.5])
def test_scale_time_keeps_the_gain_and_scales_every_time_constant(factor):
    ch = _ch(load_profile('thesis_ch6'), 'melt_pressure.speed')
    num, den = scale_time(ch.num, ch.den, factor)
    assert num[-1] / den[-1] == pytest.approx(ch.gain, rel=1e-12)
    np.testing.assert_allclose(np.sort(np.roots(den)), np.sort(np.roots(ch.den) / factor),
                               rtol=1e-9)
    np.testing.assert_allclose(np.sort(np.roots(num)), np.sort(np.roots(ch.num) / factor),
                               rtol=1e-9)


def test_scale_time_rejects_bad_factor():
    with pytest.raises(ValueError, match='factor'):
        scale_time((1.0,), (1.0, 1.0), 0.0)


@pytest.mark.parametrize('name, gain, delay, tau, pm_speed', [
    ('gain_x0.7', 0.7, 1.0, 1.0, 1.0), ('gain_x1.3', 1.3, 1.0, 1.0, 1.0),
    ('delay_x0.8', 1.0, 0.8, 1.0, 1.0), ('delay_x1.2', 1.0, 1.2, 1.0, 1.0),
    ('tau_x0.7', 1.0, 1.0, 0.7, 1.0), ('tau_x1.5', 1.0, 1.0, 1.5, 1.0),
    ('pm_speed_off', 1.0, 1.0, 1.0, 0.0), ('pm_speed_x2', 1.0, 1.0, 1.0, 2.0),
])
def test_ch6_variants(name, gain, delay, tau, pm_speed):
    base = load_profile('thesis_ch6')
    v = variant(name)
    prof = load_profile('thesis_ch6', overrides=v.overrides)
    for key in CH6_CHANNELS:
        b, p = _ch(base, key), _ch(prof, key)
        k = gain * (pm_speed if key == 'melt_pressure.speed' else 1.0)
        assert p.gain == pytest.approx(k * b.gain, rel=1e-9, abs=1e-15)
        assert p.delay_s == pytest.approx(delay * b.delay_s, abs=1e-9)
        if k:
            assert _dominant_tau(p.num, p.den) == pytest.approx(
                tau * _dominant_tau(b.num, b.den), rel=1e-9)


def test_ch6_direction_variants():
    base = load_profile('thesis_ch6')
    prof = load_profile('thesis_ch6', overrides=variant('tm_up_pm_down').overrides)
    assert prof.melt_temperature.speed.gain == pytest.approx(1.3 * base.melt_temperature.speed
                                                             .gain)
    assert prof.melt_pressure.feed.gain == pytest.approx(0.7 * base.melt_pressure.feed.gain)
    assert prof.melt_temperature.feed.gain == pytest.approx(base.melt_temperature.feed.gain)


def test_ch6_delays_stay_on_the_plant_step():
    ov = ch6_overrides(delay=1.2)
    assert ov['melt_temperature.feed.delay_s'] == 67.2
    assert ov['melt_pressure.feed.delay_s'] == 28.8


def test_ch6_gain_variant_changes_the_plant_response():
    """An open-loop feed step: P_m moves by the scaled g22 gain (noise off)."""
    quiet = {'noise.enabled': False}

    def dpm(overrides):
        plant = ExtruderPlant(load_profile('thesis_ch6', overrides={**overrides, **quiet}),
                              seed=0, dt_s=0.1)
        m0 = plant.reset()
        held = plant.held_commands
        cmd = Commands(held.screw_speed_rpm, held.feed_rate_kg_h + 0.5)
        for _ in range(3000):
            m = plant.step(cmd)
        return m.die_melt_pressure_psi - m0.die_melt_pressure_psi

    assert dpm(ch6_overrides(gain=1.3)) == pytest.approx(1.3 * dpm({}), rel=0.02)


@pytest.mark.parametrize('gain, tau', [(0.7, 1.0), (1.3, 1.0), (1.0, 0.7), (1.0, 1.5)])
def test_ch7_variants_scale_gains_and_time_constants(gain, tau):
    base = load_profile('thesis_ch7').melt_temperature.multimodel
    mm = load_profile('thesis_ch7', overrides=ch7_overrides(gain, tau)).melt_temperature \
        .multimodel
    np.testing.assert_allclose(mm.gains, np.array(base.gains) * gain, rtol=1e-12)
    np.testing.assert_allclose(mm.time_constants_s, np.array(base.time_constants_s) * tau,
                               rtol=1e-12)
    assert mm.operating_points_c == base.operating_points_c
    assert mm.centres_rpm == base.centres_rpm


def test_ch7_overrides_need_a_multimodel_profile():
    with pytest.raises(ValueError, match='multimodel'):
        ch7_overrides(1.3, base='thesis_ch6')


def test_hammerstein_variants():
    assert variant('hammerstein').build().settings.dead_times_s == (0.0, 0.0, 0.0)
    assert variant('hammerstein_dead4').build().settings.dead_times_s == (4.0, 4.0, 4.0)
    assert variant('hammerstein_dead4_x0.8').build().dead_time(130.0) == pytest.approx(3.2)
    assert variant('hammerstein_dead4_x1.2').build().dead_time(130.0) == pytest.approx(4.8)
    g = variant('hammerstein_gain_x1.3').build()
    assert g.gain(130.0) == pytest.approx(1.3 * variant('hammerstein').build().gain(130.0))


def test_unknown_variant():
    with pytest.raises(ValueError, match='no plant variant'):
        variant('nope')

