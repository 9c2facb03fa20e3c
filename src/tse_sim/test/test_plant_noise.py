"""Noise and disturbances: determinism, levels, spectra, drift, spikes (THESIS.md section 6)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tse_sim.disturbances import BandNoise, NormalStream, Ripple, SpeedSpikes, Wander
from tse_sim.events import DieBlockage
from tse_sim.plant import Commands, ExtruderPlant
from tse_sim.profile import TOPICS, load_profile

HOLD = Commands(139.0, 6.0)
SOURCES = ('ripple', 'surging', 'wander', 'drift', 'speed_spikes')


def _only(source: str | None) -> dict:
    """Overrides that leave only ``source`` on (None: only the white sensor noise)."""
    over: dict = {f'noise.{s}.enabled': s == source for s in SOURCES}
    if source is not None:
        over['noise.white_std'] = {t: 0.0 for t in TOPICS}
    return over


def _values(ys) -> np.ndarray:
    rows = []
    for y in ys:
        d = dataclasses.asdict(y)
        zones = d.pop('barrel_zone_temperatures_c')
        rows.append([float(v) for v in d.values()] + list(zones))
    return np.array(rows)


def _trajectory(plant, sim):
    ys = sim.run(plant, Commands(150.0, 7.0), 30.0)
    plant.inject(DieBlockage(50.0, 5.0))
    ys += sim.run(plant, Commands(130.0, 5.0), 30.0)
    return _values(ys)


def test_same_seed_same_trajectory_other_seed_differs(ch6, sim):
    a = _trajectory(ExtruderPlant(ch6, seed=7), sim)
    b_plant = ExtruderPlant(ch6, seed=7)
    b = _trajectory(b_plant, sim)
    np.testing.assert_array_equal(a, b)
    b_plant.reset()
    np.testing.assert_array_equal(_trajectory(b_plant, sim), a)   # reset replays the episode
    c = _trajectory(ExtruderPlant(ch6, seed=8), sim)
    assert np.mean(a[:, 1:] != c[:, 1:]) > 0.5


def test_sources_draw_from_independent_streams(sim):
    full = ExtruderPlant(load_profile('thesis_ch6'), seed=3)
    no_ripple = ExtruderPlant(load_profile('thesis_ch6', {'noise.ripple.enabled': False}), seed=3)
    a, b = sim.run(full, HOLD, 20.0), sim.run(no_ripple, HOLD, 20.0)
    np.testing.assert_array_equal(sim.series(a, 'die_melt_temperature_c'),
                                  sim.series(b, 'die_melt_temperature_c'))
    assert np.all(sim.series(a, 'zone_a_melt_pressure_psi')
                  != sim.series(b, 'zone_a_melt_pressure_psi'))


def test_noise_off_is_exactly_steady(ch6, sim):
    ys = sim.run(ExtruderPlant(ch6, seed=3, noise=False), HOLD, 30.0)
    v = _values(ys)[:, 1:]
    np.testing.assert_array_equal(v, np.repeat(v[:1], len(v), axis=0))


def test_die_pressure_noise_is_about_plus_minus_10_psi(ch6, sim):
    ys = sim.run(ExtruderPlant(ch6, seed=0), HOLD, 600.0)
    p = sim.series(ys, 'die_melt_pressure_psi')
    w = 600                                    # remove the slow part: 60 s moving average
    fast = (p - np.convolve(p, np.ones(w) / w, 'same'))[w:-w]
    lo, hi = np.percentile(fast, [0.5, 99.5])
    assert -13.0 < lo < -7.0 and 7.0 < hi < 13.0
    t = sim.series(ys, 'die_melt_temperature_c')
    assert np.std((t - np.convolve(t, np.ones(w) / w, 'same'))[w:-w]) < 0.2
    pa = sim.series(ys, 'zone_a_melt_pressure_psi')
    assert np.std(pa[w:-w]) > 3.0 * np.std(fast)   # location A is "too noisy"


@pytest.mark.parametrize('speed', [140.0, 170.0])
def test_ripple_is_at_the_screw_rotation_frequency(sim, speed):
    plant = ExtruderPlant(load_profile('thesis_ch6', _only('ripple')), seed=1)
    sim.run(plant, Commands(speed - 1.0, 6.0), 200.0)
    ys = sim.run(plant, None, 60.0)
    p = sim.series(ys, 'zone_a_melt_pressure_psi')
    spec = np.abs(np.fft.rfft(p - p.mean()))
    f = np.fft.rfftfreq(len(p), 0.1)
    assert f[np.argmax(spec)] == pytest.approx(speed / 60.0, abs=1.0 / 60.0)
    np.testing.assert_allclose(0.5 * (p.max() - p.min()), 20.0, rtol=0.02)


def test_ripple_phase_follows_speed():
    r = Ripple(1.0, 1.0, 0.1)
    y = [r.step(600.0) for _ in range(4)]        # 10 Hz rotation sampled at 10 Hz
    np.testing.assert_allclose(y, 0.0, atol=1e-9)
    r = Ripple(2.0, 2.0, 0.1, phase0=0.0)
    np.testing.assert_allclose(r.step(75.0), 2.0 * np.sin(2 * np.pi * 2.5 * 0.1))


def test_surging_is_band_limited_with_the_given_std():
    b = BandNoise(1 / 60, 15 / 60, 2.0, 0.1, np.random.default_rng(4))
    x = np.array([b.step() for _ in range(100_000)])
    np.testing.assert_allclose(x.std(), 2.0, rtol=0.05)
    f = np.fft.rfftfreq(len(x), 0.1)
    power = np.abs(np.fft.rfft(x)) ** 2
    in_band = power[(f >= 1 / 60) & (f <= 15 / 60)].sum() / power[1:].sum()
    assert in_band > 0.7
    assert power[(f > 0) & (f < 0.5 / 60)].sum() / power[1:].sum() < 0.01
    with pytest.raises(ValueError, match='band'):
        BandNoise(0.3, 0.2, 1.0, 0.1, np.random.default_rng())


def test_surging_moves_pressure_temperature_and_torque_together(sim):
    plant = ExtruderPlant(load_profile('thesis_ch6', _only('surging')), seed=2)
    ys = sim.run(plant, HOLD, 120.0)
    dp = sim.series(ys, 'die_melt_pressure_psi') - 350.0
    dq = sim.series(ys, 'torque_nm') - 65.0
    assert 0.5 < np.std(dp) < 3.0
    assert np.corrcoef(dp, sim.series(ys, 'die_melt_temperature_c'))[0, 1] > 0.99
    assert np.corrcoef(dp, dq)[0, 1] > 0.99


def test_wander_has_its_std_and_an_hour_period():
    w = Wander(3600.0, 7200.0, 0.3, 2.0, np.random.default_rng(1))
    y = np.array([w.step() for _ in range(360_000)])     # 200 h at 2 s
    np.testing.assert_allclose(y.std(), 0.3, rtol=0.15)
    f = np.fft.rfftfreq(len(y), 2.0)
    power = np.convolve(np.abs(np.fft.rfft(y)) ** 2, np.ones(25) / 25, 'same')
    np.testing.assert_allclose(1.0 / f[1 + np.argmax(power[1:])], 3600.0, rtol=0.2)


def test_heat_loss_drift_lowers_t_m_slowly(sim):
    plant = ExtruderPlant(load_profile('thesis_ch6', _only('drift')), seed=0)
    ys = sim.run(plant, HOLD, 600.0)
    t = sim.series(ys, 'time_s')
    np.testing.assert_allclose(sim.series(ys, 'die_melt_temperature_c'),
                               211.0 - 0.5 * t / 3600.0, rtol=0, atol=1e-9)


def test_pressure_spikes_only_while_the_speed_moves(sim):
    prof = load_profile('thesis_ch6', _only('speed_spikes'))
    quiet = ExtruderPlant(prof, noise=False)
    spiky = ExtruderPlant(prof, seed=5)
    for cmd, seconds in ((HOLD, 5.0), (Commands(169.0, 6.0), 10.0), (None, 10.0)):
        a = sim.series(sim.run(quiet, cmd, seconds), 'die_melt_pressure_psi')
        b = sim.series(sim.run(spiky, cmd, seconds), 'die_melt_pressure_psi')
        extra = b - a
        if cmd is HOLD:
            np.testing.assert_array_equal(extra, 0.0)
        elif cmd is None:
            assert abs(extra[-1]) < 1e-3           # died out once N settled
        else:
            # 10 rpm/s ramp, 1 rpm/s threshold, 4 psi per rpm/s: about 36 psi.
            assert np.all(extra >= 0.0)
            assert 20.0 < extra.max() < 60.0


def test_speed_spikes_and_streams_unit():
    s = SpeedSpikes(4.0, 1.0, 0.3, 0.0, 0.1, np.random.default_rng(0))
    assert s.step(0.5) == 0.0
    y = [s.step(10.0) for _ in range(100)]
    np.testing.assert_allclose(y[-1], 36.0, rtol=1e-6)
    n = NormalStream(np.random.default_rng(9), block=16)
    np.testing.assert_array_equal([n.next() for _ in range(40)],
                                  np.random.default_rng(9).standard_normal(48)[:40])


_MATERIAL_FIELDS = ('blend_fraction', 'melt_index_g_10min', 'viscosity_pa_s')


def _without_material_fields(ys) -> np.ndarray:
    rows = []
    for y in ys:
        d = dataclasses.asdict(y)
        zones = d.pop('barrel_zone_temperatures_c')
        for k in _MATERIAL_FIELDS:
            d.pop(k)
        rows.append([float(v) for v in d.values()] + list(zones))
    return np.array(rows)


@pytest.mark.parametrize('profile', ['thesis_ch6', 'thesis_ch7'])
@pytest.mark.parametrize('noise', [True, False])
def test_material_at_the_reference_blend_leaves_every_output_bit_identical(sim, profile, noise):
    with_mat = load_profile(profile)
    without = load_profile(profile, {'material': None})
    assert with_mat.material.reference_blend_fraction == 1.0 and without.material is None
    runs = []
    for prof in (with_mat, without):
        plant = ExtruderPlant(prof, seed=11, noise=noise)
        ys = [plant.reset()]
        ys += sim.run(plant, Commands(152.0, 7.5), 40.0)
        plant.inject(DieBlockage(40.0, 5.0))
        ys += sim.run(plant, Commands(128.0, 4.5), 40.0)
        ys += sim.run(plant, Commands(139.0, 6.0, 1.0) if prof.material else HOLD, 30.0)
        runs.append((ys, plant))
    (a, pa), (b, pb) = runs
    np.testing.assert_array_equal(_without_material_fields(a), _without_material_fields(b))
    assert pa.counters == pb.counters
    assert [r.kind for r in pa.events_log] == [r.kind for r in pb.events_log]
    assert all(y.melt_index_g_10min == 4.9 and y.blend_fraction == 1.0 for y in a)
    assert all(getattr(y, k) is None for y in b for k in _MATERIAL_FIELDS)


def test_a_blend_does_not_change_the_other_noise_streams(sim):
    # The blend's own stream (ratio noise) is spawned after the others: away from the die
    # (which sees the blend 30 s later) the zone temperatures and the feed rate are the same.
    prof = load_profile('thesis_ch6')
    a = sim.run(ExtruderPlant(prof, seed=6), Commands(139.0, 6.0, 0.5), 20.0)
    b = sim.run(ExtruderPlant(prof, seed=6), HOLD, 20.0)
    for name in ('die_melt_pressure_psi', 'die_melt_temperature_c', 'feed_rate_kg_h',
                 'torque_nm', 'screw_speed_rpm'):
        np.testing.assert_array_equal(sim.series(a, name), sim.series(b, name))
    assert np.any(sim.series(a, 'blend_fraction') != sim.series(b, 'blend_fraction'))
