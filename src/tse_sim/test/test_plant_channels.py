"""Step responses of the plant against the thesis transfer functions (eq. 6.5-6.8, Table 7.1).

Noise off everywhere.  With ideal actuators the plant reproduces the analytic step responses
exactly; with the default actuators (drive lag + 10 rpm/s limit, 2 s feeder lag) the gains
and the 28 % / 63 % rise times stay within 2 % and the dead times are exact to the sample.
"""
from __future__ import annotations

import numpy as np
import pytest

from tse_sim.plant import Commands, ExtruderPlant, memberships

G11 = ([-6.972e-6, 4.367e-6], [1.0, 0.1586, 0.003288])
G = ([-89.23, -191.3, 2.259], [1.0, 0.4518, 0.05643, 0.002522])
G12 = ([-1.7e-4, 9.7e-4], [1.0, 0.265, 0.002571])
G22 = ([-0.2341, 0.6405], [1.0, 0.2116, 0.01437])
DT = 0.1
T_NOM, P_NOM = 211.0, 350.0


def _u1(n):
    return n ** 1.8 - 140.0 ** 1.8


def _u2(n):
    return n ** -0.2 - 140.0 ** -0.2


def _speed_command(plant, n_actual):
    return n_actual - plant.profile.drive.speed_offset_rpm


def test_speed_step_is_exactly_g11_and_g_with_ideal_actuators(ch6_ideal, sim):
    plant = ExtruderPlant(ch6_ideal, noise=False)
    ys = sim.run(plant, Commands(150.0, 6.0), 600.0)
    t = np.arange(len(ys) + 1) * DT
    np.testing.assert_allclose(sim.series(ys, 'time_s'), t[1:], atol=1e-9)
    tm = sim.series(ys, 'die_melt_temperature_c')
    pm = sim.series(ys, 'die_melt_pressure_psi')
    np.testing.assert_allclose(tm - T_NOM, _u1(150.0) * sim.tf_step(*G11, t)[1:],
                               rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(pm - P_NOM, _u2(150.0) * sim.tf_step(*G, t)[1:],
                               rtol=1e-9, atol=1e-9)
    # So gain and rise times are the thesis's (here to far better than 2 %).
    np.testing.assert_allclose((tm[-1] - T_NOM) / _u1(150.0), 1.328e-3, rtol=2e-3)
    np.testing.assert_allclose((pm[-1] - P_NOM) / _u2(150.0), 896.0, rtol=2e-3)
    for y, y0, tf in ((tm, T_NOM, G11), (pm, P_NOM, G)):
        yy = np.concatenate([[y0], y])
        for frac in (0.283, 0.632):
            np.testing.assert_allclose(sim.fraction_time(t, yy, frac),
                                       sim.fraction_time(t, sim.tf_step(*tf, t), frac),
                                       atol=1e-9)


def test_feed_step_is_exactly_g12_and_g22_with_dead_times(ch6_ideal, sim):
    plant = ExtruderPlant(ch6_ideal, noise=False)
    ys = sim.run(plant, Commands(140.0, 8.0), 700.0)
    n = len(ys)
    t = np.arange(n + 1) * DT
    tm = sim.series(ys, 'die_melt_temperature_c')
    pm = sim.series(ys, 'die_melt_pressure_psi')
    for y, y0, tf, nd in ((tm, T_NOM, G12, 560), (pm, P_NOM, G22, 240)):
        h = sim.tf_step(*tf, t)[1:]
        expected = np.concatenate([np.zeros(nd), 2.0 * h[:n - nd]])
        np.testing.assert_allclose(y - y0, expected, rtol=1e-9, atol=1e-10)
        # ys[k] is at t = (k + 1) dt: unchanged through t = delay, moving at delay + dt.
        assert np.all(y[:nd] == y0)
        assert y[nd] != y0


@pytest.mark.parametrize('channel, cmd, seconds, output, y0, tf, du, delay, fracs', [
    ('g11', (150.0, 6.0), 600.0, 'die_melt_temperature_c', T_NOM, G11, _u1(150.0), 0.0,
     (0.632,)),
    ('g', (150.0, 6.0), 600.0, 'die_melt_pressure_psi', P_NOM, G, _u2(150.0), 0.0, (0.632,)),
    ('g12', (140.0, 8.0), 1100.0, 'die_melt_temperature_c', T_NOM, G12, 2.0, 56.0,
     (0.283, 0.632)),
    ('g22', (140.0, 8.0), 600.0, 'die_melt_pressure_psi', P_NOM, G22, 2.0, 24.0,
     (0.283, 0.632)),
])
def test_default_actuators_keep_gain_time_constants_and_dead_time(
        ch6, sim, channel, cmd, seconds, output, y0, tf, du, delay, fracs):
    """Real actuators: gain within 2 %, dead time exact, rise times within 2 %.

    The speed channels see the drive (0.5 s lag, 1 s ramp for 10 rpm): their 63 % times stay
    within 2 % of the bare transfer function's.  The feed channels see the feeder's 2 s lag,
    which is part of the plant: their 28 % and 63 % times are compared with the transfer
    function in series with that lag.
    """
    plant = ExtruderPlant(ch6, noise=False)
    ys = sim.run(plant, Commands(_speed_command(plant, cmd[0]), cmd[1]), seconds)
    y = np.concatenate([[y0], sim.series(ys, output)])
    t = np.arange(len(y)) * DT
    num, den = tf
    if channel in ('g12', 'g22'):
        tau_f = ch6.feeder.time_constant_s
        den = list(np.polymul(den, [tau_f, 1.0]))
    h = sim.tf_step(num, den, t)
    thesis_gain = tf[0][-1] / tf[1][-1]
    # Gain: settled change per unit transformed input.
    np.testing.assert_allclose((y[-1] - y0) / du, thesis_gain, rtol=0.02)
    nd = int(round(delay / DT))
    for frac in fracs:
        t_plant = sim.fraction_time(t[nd:] - delay, y[nd:], frac)
        t_tf = sim.fraction_time(t, y0 + du * h, frac)
        np.testing.assert_allclose(t_plant, t_tf, rtol=0.02, err_msg=f'{channel} {frac}')
    # Dead time exact to the sample.
    assert np.all(y[:nd + 1] == y0)
    assert y[nd + 1] != y0


def _settle(plant, sim, n, seconds=800.0):
    return sim.run(plant, Commands(n, 6.0), seconds)[-1]


def test_n_to_the_1_8_nonlinearity_shows_in_the_gains(ch6_ideal, sim):
    plant = ExtruderPlant(ch6_ideal, noise=False)
    dt_dn, dp_dn = {}, {}
    for n in (110.0, 170.0):
        a = _settle(plant, sim, n, 700.0)
        b = _settle(plant, sim, n + 1.0, 500.0)
        dt_dn[n] = b.die_melt_temperature_c - a.die_melt_temperature_c
        dp_dn[n] = b.die_melt_pressure_psi - a.die_melt_pressure_psi
    ratio_t = dt_dn[170.0] / dt_dn[110.0]
    ratio_p = dp_dn[170.0] / dp_dn[110.0]
    np.testing.assert_allclose(ratio_t, (_u1(171.0) - _u1(170.0)) / (_u1(111.0) - _u1(110.0)),
                               rtol=1e-4)
    np.testing.assert_allclose(ratio_t, (170.0 / 110.0) ** 0.8, rtol=0.01)
    np.testing.assert_allclose(ratio_p, (170.0 / 110.0) ** -1.2, rtol=0.01)
    # Per rpm at 140 rpm: about 0.125 degC and -0.48 psi (THESIS.md section 3).
    assert 0.10 < dt_dn[110.0] < 0.125 < dt_dn[170.0] < 0.16


# Table 7.1: regime -> (centre rpm, gain degC/rpm, tau_p from beta s, beta, gamma).
TABLE_7_1 = {
    1: (110.0, 0.135, 48.2, -0.9204, 0.01077),
    2: (130.0, 0.128, 46.7, -0.9179, 0.01054),
    3: (150.0, 0.114, 55.9, -0.9309, 0.00793),
}


def test_memberships_are_triangular_and_sum_to_one():
    c = (110.0, 130.0, 150.0)
    np.testing.assert_allclose(memberships(100.0, c), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(memberships(110.0, c), [1.0, 0.0, 0.0])
    np.testing.assert_allclose(memberships(115.0, c), [0.75, 0.25, 0.0])
    np.testing.assert_allclose(memberships(130.0, c), [0.0, 1.0, 0.0])
    np.testing.assert_allclose(memberships(145.0, c), [0.0, 0.25, 0.75])
    np.testing.assert_allclose(memberships(170.0, c), [0.0, 0.0, 1.0])
    for n in np.linspace(90.0, 170.0, 41):
        h = memberships(float(n), c)
        assert min(h) >= 0.0 and abs(sum(h) - 1.0) < 1e-12


@pytest.mark.parametrize('regime, delta', [(1, -5.0), (3, +5.0)])
def test_ch7_outer_regimes_are_the_table_7_1_models(ch7_ideal, sim, regime, delta):
    """Stepping away from an outer centre keeps h = 1: the response is the local model."""
    centre, k, tau, beta, gamma = TABLE_7_1[regime]
    plant = ExtruderPlant(ch7_ideal, noise=False)
    start = _settle(plant, sim, centre)
    np.testing.assert_allclose(start.die_melt_temperature_c,
                               (209.0, 209.5, 211.0)[regime - 1], atol=1e-4)
    ys = sim.run(plant, Commands(centre + delta, 6.0), 500.0)
    y = np.concatenate([[start.die_melt_temperature_c], sim.series(ys, 'die_melt_temperature_c')])
    y0 = y[0]
    np.testing.assert_allclose((y[-1] - y0) / delta, k, rtol=0.02)
    t = np.arange(len(y)) * DT
    np.testing.assert_allclose(sim.fraction_time(t, y, 0.632), tau, rtol=0.02)
    # Sampled every 4 s it is the identified discrete model y(k+1) = -beta y(k) + gamma u.
    d = [0.0]
    for _ in range(len(y[::40]) - 1):
        d.append(-beta * d[-1] + gamma * delta)
    np.testing.assert_allclose(y[::40] - y0, d, rtol=1e-9, atol=2e-5)


def test_ch7_middle_regime_gain_and_time_constant_at_its_centre(ch7_ideal, sim):
    centre, k, tau, _, _ = TABLE_7_1[2]
    plant = ExtruderPlant(ch7_ideal, noise=False)
    start = _settle(plant, sim, centre)
    np.testing.assert_allclose(start.die_melt_temperature_c, 209.5, atol=1e-4)
    delta = 0.5
    ys = sim.run(plant, Commands(centre + delta, 6.0), 500.0)
    y = sim.series(ys, 'die_melt_temperature_c')
    # The weights move at once (h2 = 0.975, h3 = 0.025): a small kick in the first sample,
    # then the local dynamics.  Measured from that first sample, gain and tau are regime 2's.
    np.testing.assert_allclose((y[-1] - y[0]) / delta, k, rtol=0.02)
    t = np.arange(len(y)) * DT
    np.testing.assert_allclose(sim.fraction_time(t, y, 0.632), tau, rtol=0.02)


def test_ch7_keeps_the_ch6_pressure_and_feed_paths(ch6_ideal, ch7_ideal, sim):
    a = sim.run(ExtruderPlant(ch6_ideal, noise=False), Commands(150.0, 7.0), 120.0)
    b = sim.run(ExtruderPlant(ch7_ideal, noise=False), Commands(150.0, 7.0), 120.0)
    np.testing.assert_allclose(sim.series(a, 'die_melt_pressure_psi'),
                               sim.series(b, 'die_melt_pressure_psi'), rtol=1e-12)
