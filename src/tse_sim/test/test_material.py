"""The material layer: blend MI and viscosity, the residence time in mass coordinates, and the
blend's effects on the plant's signals (THESIS.md sections 2 and 8)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tse_sim.events import FeederFault
from tse_sim.material import (MassResidence, MaterialModel, blend_melt_index,
                              fit_viscosity_law, main, offsets_table)
from tse_sim.plant import Commands, ExtruderPlant
from tse_sim.profile import ProfileError, load_profile
from tse_sim.transfer import DeadTime, FirstOrderLag

NOM = Commands(139.0, 6.0)


@pytest.fixture(scope='module')
def model(ch6):
    return MaterialModel(ch6.material, ch6.nominal.die_melt_pressure_psi,
                         ch6.location_a.melt_temperature.gain)


# --------------------------------------------------------------------------- static model

def test_log_additive_rule_gives_the_quoted_blend_melt_indices():
    mi = [blend_melt_index(w, 4.9, 1.2) for w in (0.0, 0.3, 0.5, 0.7, 1.0)]
    np.testing.assert_allclose(mi, [1.2, 1.830146, 2.424871, 3.212859, 4.9], rtol=1e-6)
    assert mi[2] == pytest.approx(math.sqrt(4.9 * 1.2), rel=1e-12)   # geometric mean at 50 %
    assert blend_melt_index(0.5, 4.9, 1.2, 'linear') == pytest.approx(3.05)


@pytest.mark.parametrize('args, match', [
    ((math.nan, 4.9, 1.2), r'w must be a number in \[0, 1\]'),
    ((1.5, 4.9, 1.2), r'w must be a number in \[0, 1\]'),
    ((-0.1, 4.9, 1.2), r'w must be'),
    (('half', 4.9, 1.2), r'w must be'),
    ((True, 4.9, 1.2), r'w must be'),
    ((0.5, 0.0, 1.2), r'mi1 must be a melt index > 0'),
    ((0.5, 4.9, math.inf), r'mi2 must be a melt index > 0'),
    ((0.5, 4.9, 1.2, 'cubic'), r'rule must be one of'),
])
def test_blend_melt_index_rejects_bad_arguments(args, match):
    with pytest.raises(ValueError, match=match):
        blend_melt_index(*args)


def test_viscosity_law_is_the_log_least_squares_fit():
    mi = [blend_melt_index(w, 4.9, 1.2) for w in (0.3, 0.5, 0.7)]
    eta = [1570.0, 1270.0, 1155.0]
    coef, k = fit_viscosity_law(mi, eta)
    slope, icpt = np.polyfit(np.log(mi), np.log(eta), 1)
    assert k == pytest.approx(-slope, rel=1e-12)
    assert math.log(coef) == pytest.approx(icpt, rel=1e-12)
    assert k == pytest.approx(0.54548, abs=1e-5)
    # An exact power law is recovered exactly.
    coef2, k2 = fit_viscosity_law([1.0, 2.0, 4.0], [1000.0, 500.0, 250.0])
    assert (coef2, k2) == (pytest.approx(1000.0), pytest.approx(1.0))


@pytest.mark.parametrize('mi, eta, match', [
    ([2.0], [1000.0], 'at least 2'),
    ([2.0, 3.0], [1000.0], 'at least 2'),
    ([2.0, 2.0], [1000.0, 900.0], 'must not all be equal'),
    ([2.0, -3.0], [1000.0, 900.0], 'melt_index must all be > 0'),
    ([2.0, 3.0], [1000.0, math.nan], 'viscosity_pa_s must all be > 0'),
])
def test_viscosity_fit_rejects_bad_points(mi, eta, match):
    with pytest.raises(ValueError, match=match):
        fit_viscosity_law(mi, eta)


def test_model_properties_and_offsets(model):
    assert model.reference_blend_fraction == 1.0
    assert model.reference_melt_index == pytest.approx(4.9)
    assert model.melt_index_of(0.3) == pytest.approx(1.8301, abs=1e-4)
    assert model.melt_index_of(0.7) == pytest.approx(3.2129, abs=1e-4)
    # The fit lies within 3 % of the three measured blends, and extrapolates to the resins.
    for w, eta in ((0.3, 1570.0), (0.5, 1270.0), (0.7, 1155.0)):
        assert model.viscosity_of(w) == pytest.approx(eta, rel=0.04)
    assert model.viscosity_of(1.0) == pytest.approx(899.7, abs=0.1)
    assert model.viscosity_of(0.0) == pytest.approx(1938.2, abs=0.1)
    assert model.viscosity_of_melt_index(model.melt_index_of(0.5)) == pytest.approx(
        model.viscosity_of(0.5), rel=1e-12)
    assert model.blend_of_melt_index(model.melt_index_of(0.42)) == pytest.approx(0.42)
    assert model.blend_of_melt_index(100.0) == 1.0
    o = model.steady_offsets(0.3)
    lam = math.log(model.viscosity_of(0.3) / model.viscosity_of(1.0))
    assert o.log_viscosity_ratio == pytest.approx(lam, rel=1e-12)
    assert o.die_melt_temperature_c == pytest.approx(8.0 * lam, rel=1e-12)
    assert o.die_melt_pressure_psi == pytest.approx(350.0 * (math.exp(lam) - 1.0), rel=1e-12)
    assert o.zone_a_melt_temperature_c == pytest.approx(0.6 * 8.0 * lam, rel=1e-12)
    assert o.torque_nm == 0.0
    assert o.location_noise_scale == pytest.approx(1.3 / 2.0)
    ref = model.steady_offsets(1.0)
    assert (ref.die_melt_temperature_c, ref.die_melt_pressure_psi, ref.torque_nm,
            ref.location_noise_scale) == (0.0, 0.0, 0.0, 1.0)
    # Higher MI, lower T_m and P_m at the die (thesis Fig. 4.3-4.4).
    t = [model.steady_offsets(w).die_melt_temperature_c for w in (0.0, 0.3, 0.5, 0.7, 1.0)]
    assert np.all(np.diff(t) < 0.0)
    with pytest.raises(ValueError, match=r'w must be a number in \[0, 1\]'):
        model.steady_offsets(1.2)
    with pytest.raises(ValueError, match='melt_index must be > 0'):
        model.viscosity_of_melt_index(0.0)


def test_offsets_table_prints_the_blends(model, capsys):
    text = offsets_table(model, (0.3, 0.5, 0.7, 1.0))
    lines = text.splitlines()
    assert len(lines) == 5 and lines[1].split()[:2] == ['0.30', '1.830']
    assert main(['thesis_ch6']) == 0
    out = capsys.readouterr().out
    print(out)
    assert 'MI^-0.5455' in out and ' 0.70 ' in out


# --------------------------------------------------------------------------- profile section

@pytest.mark.parametrize('overrides, match', [
    ({'material.hdpe1_melt_index_g_10min': 0.0},
     r"key 'material\.hdpe1_melt_index_g_10min': must be > 0"),
    ({'material.hdpe2_melt_index_g_10min': 4.9},
     r"key 'material\.hdpe2_melt_index_g_10min': must differ"),
    ({'material.mixing_rule': 'cubic'}, r"key 'material\.mixing_rule': must be one of"),
    ({'material.reference_blend_fraction': 1.5},
     r"key 'material\.reference_blend_fraction': must be a mass fraction"),
    ({'material.initial_blend_fraction': math.nan}, r"'material\.initial_blend_fraction'"),
    ({'material.ratio_noise_std': 0.5}, r"key 'material\.ratio_noise_std': must be in"),
    ({'material.viscosity.blend_fraction': [0.3, 0.7]},
     r"key 'material\.viscosity\.viscosity_pa_s': must have 2 entries"),
    ({'material.viscosity.blend_fraction': [0.3, 0.3, 0.7]},
     r"'material\.viscosity\.blend_fraction': must be strictly increasing"),
    ({'material.viscosity.viscosity_pa_s': [1570.0, -1.0, 1155.0]},
     r"'material\.viscosity\.viscosity_pa_s': must be > 0"),
    ({'material.viscosity.viscosity_pa_s': [1155.0, 1270.0, 1570.0]},
     r"key 'material\.viscosity': the fitted law .* must fall"),
    ({'material.residence.transport_delay_s': 98.0},
     r"'material\.residence\.transport_delay_s': must be < mean_residence_s"),
    ({'material.effects.location_noise_gain': -1.0},
     r"'material\.effects\.location_noise_gain': must be > -1"),
    ({'material.effects.melt_temperature_c_per_ln_viscosity': 'hot'},
     r"'material\.effects\.melt_temperature_c_per_ln_viscosity': must be a number"),
    ({'material.colour': 'black'}, r"key 'material\.colour': unknown key"),
])
def test_bad_material_values_are_reported_with_their_key(overrides, match):
    with pytest.raises(ProfileError, match=match):
        load_profile('thesis_ch6', overrides)


def test_profiles_carry_the_thesis_material(ch6):
    m = ch6.material
    assert (m.hdpe1_melt_index_g_10min, m.hdpe2_melt_index_g_10min) == (4.9, 1.2)
    assert m.viscosity.viscosity_pa_s == (1570.0, 1270.0, 1155.0)
    assert (m.residence.transport_delay_s, m.residence.mean_residence_s) == (30.0, 98.0)
    assert m.reference_blend_fraction == m.initial_blend_fraction == 1.0
    assert load_profile('thesis_ch7').material == m
    assert load_profile('thesis_ch6', {'material': None}).material is None


# --------------------------------------------------------------------------- residence time

def test_residence_at_the_nominal_feed_equals_the_polypropylene_path():
    rtd = MassResidence.from_times(30.0, 98.0, 6.0, 0.1)
    assert rtd.plug_mass_kg == pytest.approx(0.05)
    assert rtd.mixed_mass_kg == pytest.approx(6.0 * 34.0 / 3600.0)
    rtd.reset(1.0)
    dead, lag1, lag2 = DeadTime(300), FirstOrderLag(34.0, 0.1), FirstOrderLag(34.0, 0.1)
    for block in (dead, lag1, lag2):
        block.reset(1.0)
    dm = 6.0 * 0.1 / 3600.0
    a, b = [], []
    for k in range(4000):
        u = 0.3 if k < 2000 else 0.8
        a.append(rtd.step(u, dm))
        b.append(lag2.step(lag1.step(dead.step(u))))
    np.testing.assert_allclose(a, b, atol=1e-12)
    assert a[299] == 1.0 and a[300] < 1.0             # 30 s of pure transport delay
    # Mean residence 98 s: the area above the step response.
    rtd.reset(0.0)
    y = np.array([rtd.step(1.0, dm) for _ in range(20000)])
    assert np.sum(1.0 - y) * 0.1 == pytest.approx(98.0, abs=0.1)


def test_residence_scales_with_throughput_and_stops_with_the_feed():
    rtd = MassResidence.from_times(30.0, 98.0, 6.0, 0.1)
    rtd.reset(1.0)
    dm = 3.0 * 0.1 / 3600.0                           # half the nominal feed
    y = np.array([rtd.step(0.0, dm) for _ in range(20000)])
    first = int(np.argmax(y < 1.0))
    assert first == 600                               # the dead time doubles: 60 s
    assert np.sum(y) * 0.1 == pytest.approx(196.0, abs=0.2)
    rtd.reset(1.0)
    for _ in range(500):
        rtd.step(0.0, 6.0 * 0.1 / 3600.0)
    held = (rtd.plug_outlet, rtd.middle, rtd.outlet)
    for _ in range(1000):
        assert rtd.step(0.0, 0.0) == held[2]         # no feed: nothing moves
    assert (rtd.plug_outlet, rtd.middle, rtd.outlet) == held


def test_residence_settles_exactly_and_keeps_its_mass():
    rtd = MassResidence.from_times(30.0, 98.0, 6.0, 0.1)
    rtd.reset(1.0)
    assert rtd.settled
    rng = np.random.default_rng(1)
    for _ in range(3000):
        rtd.step(float(rng.uniform(0.0, 1.0)), float(rng.uniform(0.0, 8.0)) * 0.1 / 3600.0)
    assert not rtd.settled
    assert sum(m for m, _ in rtd._plug) == pytest.approx(0.05, rel=1e-9)
    for _ in range(40000):
        rtd.step(0.5, 6.0 * 0.1 / 3600.0)
    assert rtd.settled and rtd.outlet == 0.5 and rtd.middle == 0.5


@pytest.mark.parametrize('args, match', [
    ((-1.0, 0.05, 0.001), 'plug_mass_kg must be >= 0'),
    ((0.05, 0.0, 0.001), 'mixed_mass_kg must be > 0'),
    ((0.05, 0.05, math.nan), 'parcel_kg must be > 0'),
])
def test_residence_rejects_bad_masses(args, match):
    with pytest.raises(ValueError, match=match):
        MassResidence(*args)


@pytest.mark.parametrize('args, match', [
    ((30.0, 98.0, 0.0, 0.1), 'feed_rate_kg_h must be > 0'),
    ((30.0, 98.0, 6.0, -0.1), 'dt_s must be > 0'),
    ((-1.0, 98.0, 6.0, 0.1), 'transport_delay_s must be >= 0'),
    ((30.0, 30.0, 6.0, 0.1), 'mean_residence_s must be > transport_delay_s'),
])
def test_residence_from_times_rejects_bad_times(args, match):
    with pytest.raises(ValueError, match=match):
        MassResidence.from_times(*args)


# --------------------------------------------------------------------------- in the plant

def _run(plant, cmd, seconds):
    ys = [plant.step(cmd)]
    ys += [plant.step() for _ in range(int(round(seconds / plant.dt_s)) - 1)]
    return ys


def test_a_blend_step_reaches_the_steady_offsets_at_the_die(ch6, model):
    plant = ExtruderPlant(ch6, noise=False)
    y0 = plant.reset()
    assert (y0.blend_fraction, y0.melt_index_g_10min) == (1.0, 4.9)
    assert y0.viscosity_pa_s == pytest.approx(899.735, abs=1e-3)
    ys = _run(plant, Commands(139.0, 6.0, 0.3), 1500.0)
    y = ys[-1]
    o = plant.material_offsets(0.3)
    assert plant.material.melt_index_of(0.3) == o.melt_index_g_10min
    assert y.blend_fraction == 0.3 and plant.blend_at_die == pytest.approx(0.3, abs=1e-9)
    assert y.melt_index_g_10min == pytest.approx(o.melt_index_g_10min, rel=1e-9)
    assert y.viscosity_pa_s == pytest.approx(o.viscosity_pa_s, rel=1e-9)
    assert y.die_melt_temperature_c - y0.die_melt_temperature_c == pytest.approx(
        o.die_melt_temperature_c, abs=1e-6)
    assert y.die_melt_pressure_psi - y0.die_melt_pressure_psi == pytest.approx(
        o.die_melt_pressure_psi, abs=1e-6)
    assert y.zone_a_melt_temperature_c - y0.zone_a_melt_temperature_c == pytest.approx(
        o.zone_a_melt_temperature_c, abs=1e-6)
    # No material offset on P_m at A and B, nor on the torque (thesis: no usable correlation).
    assert y.zone_a_melt_pressure_psi == y0.zone_a_melt_pressure_psi
    assert y.zone_b_melt_pressure_psi == y0.zone_b_melt_pressure_psi
    assert y.torque_nm == y0.torque_nm
    # The fed blend follows the command with the feeder's 2 s lag; the die sees it 30 s later.
    w = np.array([m.blend_fraction for m in ys])
    t = np.arange(1, len(ys) + 1) * 0.1
    np.testing.assert_allclose(w[:200], 1.0 - 0.7 * (1.0 - np.exp(-t[:200] / 2.0)), atol=1e-9)
    mi = np.array([m.melt_index_g_10min for m in ys])
    assert np.all(mi[:300] == 4.9) and mi[310] < 4.9


def test_a_blend_change_moves_the_die_later_at_a_lower_feed(ch6):
    def first_move(feed):
        plant = ExtruderPlant(ch6, noise=False)
        _run(plant, Commands(139.0, feed), 600.0)    # settle at that feed first
        ys = _run(plant, Commands(139.0, feed, 0.5), 300.0)
        mi = np.array([m.melt_index_g_10min for m in ys])
        return int(np.argmax(mi < 4.9)) * 0.1

    assert first_move(6.0) == pytest.approx(30.0, abs=0.3)
    assert first_move(4.0) == pytest.approx(45.0, abs=0.5)    # 30 s x 6/4


def test_a_stalled_feeder_stops_the_material(ch6):
    plant = ExtruderPlant(ch6, noise=False)
    _run(plant, Commands(139.0, 6.0, 0.3), 60.0)
    plant.inject(FeederFault('stall'))
    _run(plant, None, 60.0)                           # the feeder's lag drains
    before = plant.true_melt_index
    ys = _run(plant, None, 300.0)
    assert ys[-1].melt_index_g_10min == pytest.approx(before, rel=1e-6)
    assert ys[-1].blend_fraction == 0.3               # the fed ratio is still measured
    plant.inject(FeederFault('clear'))
    ys = _run(plant, None, 600.0)
    assert ys[-1].melt_index_g_10min < before


def test_location_pressure_noise_grows_with_hdpe1(ch6):
    only_white = {f'noise.{s}.enabled': False
                  for s in ('ripple', 'surging', 'wander', 'drift', 'speed_spikes')}
    prof = ch6.with_overrides({**only_white, 'material.initial_blend_fraction': 0.0})
    plant = ExtruderPlant(prof, seed=4)
    ys = _run(plant, NOM, 300.0)
    pa0 = np.std([y.zone_a_melt_pressure_psi for y in ys])
    t0 = np.std([y.die_melt_temperature_c for y in ys])
    plant = ExtruderPlant(ch6.with_overrides(only_white), seed=4)
    ys = _run(plant, NOM, 300.0)
    pa1 = np.std([y.zone_a_melt_pressure_psi for y in ys])
    t1 = np.std([y.die_melt_temperature_c for y in ys])
    assert pa1 / pa0 == pytest.approx(2.0, rel=1e-9)  # (1 + 1) / (1 + 0), same stream
    assert t1 == pytest.approx(t0, rel=1e-12)


def test_ratio_noise_only_on_a_blend_and_on_its_own_stream(ch6):
    plant = ExtruderPlant(ch6, seed=2)
    ys = _run(plant, Commands(139.0, 6.0, 0.5), 200.0)
    w = np.array([y.blend_fraction for y in ys[100:]])
    assert np.std(w) == pytest.approx(0.002, rel=0.1) and abs(np.mean(w) - 0.5) < 3e-4
    quiet = ExtruderPlant(ch6.with_overrides({'material.ratio_noise_std': 0.0}), seed=2)
    ys_q = _run(quiet, Commands(139.0, 6.0, 0.5), 200.0)
    assert all(y.blend_fraction == 0.5 for y in ys_q[1000:])
    # The ratio noise moves the die only through the blend (the sensor streams are the same).
    assert ys[5].die_melt_pressure_psi == ys_q[5].die_melt_pressure_psi
    pure = ExtruderPlant(ch6, seed=2)
    assert all(y.blend_fraction == 1.0 for y in _run(pure, NOM, 20.0))


def test_an_initial_blend_other_than_the_reference_starts_at_steady_state(ch6):
    plant = ExtruderPlant(ch6.with_overrides({'material.initial_blend_fraction': 0.5}),
                          noise=False)
    y0 = plant.reset()
    o = plant.material_offsets(0.5)
    assert y0.die_melt_temperature_c == pytest.approx(211.0 + o.die_melt_temperature_c)
    assert y0.die_melt_pressure_psi == pytest.approx(350.0 + o.die_melt_pressure_psi)
    assert plant.held_commands.blend_fraction == 0.5
    ys = _run(plant, None, 200.0)
    for name in ('die_melt_temperature_c', 'die_melt_pressure_psi',
                 'zone_a_melt_temperature_c', 'melt_index_g_10min'):
        assert getattr(ys[-1], name) == pytest.approx(getattr(y0, name), abs=1e-9), name


def test_without_material_the_fields_are_none_and_helpers_say_so(ch6):
    plant = ExtruderPlant(ch6.with_overrides({'material': None}), noise=False)
    y = plant.step(NOM)
    assert (y.blend_fraction, y.melt_index_g_10min, y.viscosity_pa_s) == (None, None, None)
    assert plant.material is None and plant.true_melt_index is None
    assert plant.blend_at_feed is None and plant.blend_at_die is None
    assert plant.held_commands.blend_fraction is None
    with pytest.raises(ValueError, match='has no material section'):
        plant.material_offsets(0.5)
    plant.step(Commands(139.0, 6.0, 0.5))
    plant.step(Commands(139.0, 6.0, 0.4))
    bad = [r.detail for r in plant.events_log if r.kind == 'bad_command']
    assert bad == [{'field': 'blend_fraction', 'reason': 'no_material', 'value': '0.5',
                    'action': 'ignored: the profile has no material section'}]
    assert plant.counters['rejected_commands_invalid'] == 2
