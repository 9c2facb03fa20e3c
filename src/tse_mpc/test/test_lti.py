"""Discretisation: thesis models recovered, exact dead times, minimality checks."""
from dataclasses import replace

import control as ct
import numpy as np
import pytest
import scipy.signal as ss

from tse_mpc.lti_model import RealisationError, check_minimal, discretise
from tse_mpc.model_file import (ChannelSpec, InputSpec, ModelSpec, OutputSpec, Transform,
                                load_model_file)

OUT = (OutputSpec('melt_temperature', 'degC', 211.0), OutputSpec('melt_pressure', 'psi', 350.0))
IN = (InputSpec('screw_speed', 'rpm', 140.0, Transform('power', 1.8)),
      InputSpec('feed_rate', 'kg/h', 6.0))


@pytest.fixture(scope='module')
def spec():
    return load_model_file('thesis_ch6')


@pytest.fixture(scope='module')
def model(spec):
    return discretise(spec)


def _arx_from_impulse(h, na, nb, nk):
    """Recover A (monic, na) and B (nb terms from q^-nk) from a noise-free impulse response.

    Independent of the realisation: h(k) = -sum a_i h(k-i) for k >= nk + nb, then
    b_j = h(nk+j) + sum a_i h(nk+j-i).
    """
    rows = [[-h[k - i] for i in range(1, na + 1)] for k in range(nk + nb, len(h))]
    a = np.linalg.lstsq(np.array(rows), h[nk + nb:], rcond=None)[0]
    b = [h[nk + j] + sum(a[i - 1] * h[nk + j - i] for i in range(1, na + 1) if nk + j - i >= 0)
         for j in range(nb)]
    return np.r_[1.0, a], np.array(b)


@pytest.mark.parametrize('name, ts, out, inp, na, nb, nk, a_ref, b_ref', [
    # eq. 4.13: T_m vs u1 = N^1.8 at 1 s (nk = 1, the ZOH delay only)
    ('4.13', 1.0, 0, 0, 2, 2, 1, [1, -1.85, 0.853], [-4.372e-6, 8.409e-6]),
    # eq. 5.4: P_m vs F at 1 s, B = 0.0879 q^-25 + 0.488 q^-26
    ('5.4', 1.0, 1, 1, 2, 2, 25, [1, -1.796, 0.809], [0.0879, 0.488]),
    # eq. 5.7: T_m vs F at 2 s, B = 1.37e-3 q^-29 + 1.63e-3 q^-30
    ('5.7', 2.0, 0, 1, 2, 2, 29, [1, -1.581, 0.588], [1.37e-3, 1.63e-3]),
])
def test_c2d_of_eq_6_5_to_6_8_gives_back_the_identified_models(spec, name, ts, out, inp, na,
                                                                 nb, nk, a_ref, b_ref):
    m = discretise(replace(spec, ts=ts))
    h = m.impulse(inp, 200)[:, out]
    assert np.all(h[:nk] == 0.0) and h[nk] != 0.0
    a, b = _arx_from_impulse(h, na, nb, nk)
    # the thesis prints 3-4 significant digits
    np.testing.assert_allclose(a, a_ref, rtol=5e-3)
    np.testing.assert_allclose(b, b_ref, rtol=5e-3)


def test_c2d_of_eq_6_6_gives_back_eq_4_14():
    """P_m vs u2 = N^-0.2 (the path the thesis drops from G), also a negative exponent."""
    g = ChannelSpec('melt_pressure', 'screw_speed', 'continuous', (-89.23, -191.3, 2.259),
                    (1.0, 0.4518, 0.05643, 0.002522))
    spec = ModelSpec('eq_6_6', 1.0, (InputSpec('screw_speed', 'rpm', 140.0,
                                               Transform('power', -0.2)),), OUT[1:], (g,))
    h = discretise(spec).impulse(0, 200)[:, 0]
    a, b = _arx_from_impulse(h, 3, 3, 1)
    np.testing.assert_allclose(a, [1, -2.59, 2.229, -0.636], rtol=5e-3)
    np.testing.assert_allclose(b[:2], [-153.2, 155.0], rtol=5e-3)
    assert abs(b[2]) < 0.02 * abs(b[1])   # the small third term the thesis leaves out


def test_delay_free_core_is_eq_6_10(model):
    """Six core states, block-diagonal, with the characteristic polynomials of eq. 6.10."""
    assert model.n_core == 6
    assert model.n_states == 6 + 56      # one shared 56-stage register on the feed rate
    core = model.A[:6, :6]
    polys = [np.poly(core[i:i + 2, i:i + 2]) for i in (0, 2, 4)]
    np.testing.assert_allclose(polys[0], [1, -1.8503, 0.8533], atol=1e-4)
    np.testing.assert_allclose(polys[1], [1, -1.7649, 0.7672], atol=1e-4)
    np.testing.assert_allclose(polys[2], [1, -1.7964, 0.8093], atol=1e-4)
    np.testing.assert_array_equal(core[:2, 2:], 0.0)
    # eq. 6.11: controllability matrix of the delay-free system has rank 6
    b_core = np.column_stack([model.B[:6, 0], model.A[:6, 6:].sum(axis=1)])
    assert np.linalg.matrix_rank(ct.ctrb(core, b_core)) == 6


@pytest.mark.parametrize('out, inp, first', [(0, 0, 1), (0, 1, 57), (1, 1, 25)])
def test_dead_time_is_exact_in_samples(model, out, inp, first):
    h = model.impulse(inp, 120)[:, out]
    np.testing.assert_array_equal(h[:first], 0.0)
    assert abs(h[first]) > 0.0


def test_delayed_channel_equals_shifted_zoh_model(spec, model):
    """P_m/F impulse == lfilter of c2d(g22) shifted by exactly 24 samples, to round-off."""
    g22 = spec.channel('melt_pressure', 'feed_rate')
    d = ct.c2d(ct.tf(list(g22.num), list(g22.den)), 1.0, 'zoh')
    num, den = np.asarray(d.num[0][0]), np.asarray(d.den[0][0])
    b = np.r_[np.zeros(24 + len(den) - len(num)), num]
    ref = ss.lfilter(b, den, np.r_[1.0, np.zeros(149)])
    np.testing.assert_allclose(model.impulse(1, 150)[:, 1], ref, rtol=1e-9, atol=1e-12)


def test_dc_gain_is_the_continuous_gain(model):
    expected = [[4.367e-6 / 0.003288, 9.7e-4 / 0.002571], [0.0, 0.6405 / 0.01437]]
    np.testing.assert_allclose(model.dc_gain(), expected, rtol=1e-9, atol=1e-15)


def _single(ch, ts=1.0):
    return ModelSpec('one', ts, IN[1:], OUT[1:], (ch,))


@pytest.mark.parametrize('num, delay', [((0.0, 0.0879, 0.488), 24.0),
                                        ((0.0,) * 25 + (0.0879, 0.488), 0.0)])
def test_discrete_channel_both_delay_conventions(num, delay):
    """Leading zeros of B and delay_s describe the same q^-25 model (schema conventions)."""
    ch = ChannelSpec('melt_pressure', 'feed_rate', 'discrete', num, (1.0, -1.796, 0.809),
                     delay_s=delay, ts=1.0)
    h = discretise(_single(ch)).impulse(0, 100)[:, 0]
    ref = ss.lfilter([0.0] * 25 + [0.0879, 0.488], [1.0, -1.796, 0.809],
                     np.r_[1.0, np.zeros(99)])
    np.testing.assert_allclose(h, ref, rtol=1e-10, atol=1e-12 * np.max(np.abs(ref)))


def test_discrete_channel_resampled_from_2s_matches_continuous_form(spec):
    """Eq. 5.7 (2 s) in a 1 s model equals g12 (eq. 6.7) discretised at 1 s."""
    ch = ChannelSpec('melt_temperature', 'feed_rate', 'discrete',
                     (0.0,) * 29 + (1.37344e-3, 1.63571e-3), (1.0, -1.58062916, 0.58860497),
                     ts=2.0)
    m = discretise(ModelSpec('r', 1.0, IN[1:], OUT[:1], (ch,)))
    assert m.channel_delays['melt_temperature<-feed_rate'] == 56
    step_resampled = np.cumsum(m.impulse(0, 400)[:, 0])
    step_cont = np.cumsum(discretise(spec).impulse(1, 400)[:, 0])
    np.testing.assert_allclose(step_resampled, step_cont, atol=2e-3 * step_cont[-1])


def test_fractional_dead_time_is_exact():
    """K/(tau s + 1) e^(-2.5 s) sampled at 1 s: step response equals the analytic one."""
    K, tau = 2.0, 7.0
    ch = ChannelSpec('melt_pressure', 'feed_rate', 'continuous', (K,), (tau, 1.0),
                     delay_s=2.5)
    m = discretise(_single(ch))
    t = np.arange(40.0)
    y = m.simulate(np.ones((40, 1)))[:, 0]
    np.testing.assert_allclose(y, np.where(t > 2.5, K * (1 - np.exp(-(t - 2.5) / tau)), 0.0),
                               atol=1e-12)


def test_same_denominator_on_one_output_is_unobservable():
    den = (1.0, 0.1586, 0.003288)
    chans = (ChannelSpec('melt_temperature', 'screw_speed', 'continuous', (1e-6,), den),
             ChannelSpec('melt_temperature', 'feed_rate', 'continuous', (1e-3,), den,
                         delay_s=3.0))
    spec = ModelSpec('arx', 1.0, IN, OUT[:1], chans)
    with pytest.raises(RealisationError, match=r'not minimal: mode z=0\.874523 unobservable .*'
                                               r'melt_temperature<-screw_speed.*'
                                               r'z=0\.975775 unobservable'):
        discretise(spec)
    reduced = discretise(spec, minimal='reduce')
    full = discretise(spec, minimal='none')
    assert reduced.n_states == full.n_states - 2
    for j in range(2):
        np.testing.assert_allclose(reduced.impulse(j, 60), full.impulse(j, 60), atol=1e-12)
    check_minimal(reduced)


def test_fast_pole_early_on_a_long_shared_register_is_minimal():
    """P_m/F at 24 s with a 0.2 s lag shares the feed register with T_m/F at 56 s: the
    assembled PBH matrix once called its pole z = e^-5 uncontrollable (the left eigenvector
    grows like z^-m along the register). The realisation is minimal: the Kalman
    decomposition keeps every state, and the impulse responses start at the dead times."""
    chans = (ChannelSpec('melt_temperature', 'feed_rate', 'continuous', (0.3,), (10.0, 1.0),
                         delay_s=56.0),
             ChannelSpec('melt_pressure', 'feed_rate', 'continuous', (44.0,), (0.2, 1.0),
                         delay_s=24.0))
    spec = ModelSpec('fast', 1.0, IN[1:], OUT, chans)
    m = discretise(spec)
    assert m.n_states == discretise(spec, minimal='reduce').n_states == 2 + 56
    h = m.impulse(0, 80)
    assert np.flatnonzero(np.abs(h[:, 1]) > 1e-12)[0] == 25    # 24 s + the ZOH sample
    assert np.flatnonzero(np.abs(h[:, 0]) > 1e-12)[0] == 57


def test_same_channel_on_two_outputs_is_uncontrollable():
    den = (1.0, 0.2116, 0.01437)
    chans = (ChannelSpec('melt_temperature', 'feed_rate', 'continuous', (0.3,), den),
             ChannelSpec('melt_pressure', 'feed_rate', 'continuous', (0.6,), den))
    with pytest.raises(RealisationError, match='uncontrollable'):
        discretise(ModelSpec('col', 1.0, IN[1:], OUT, chans))


def test_direct_feedthrough_without_delay_is_rejected():
    ch = ChannelSpec('melt_pressure', 'feed_rate', 'continuous', (1.0, 1.0), (1.0, 2.0))
    with pytest.raises(RealisationError, match='direct feed-through with no dead time'):
        discretise(_single(ch))
    # with a dead time the feed-through becomes a tap of the delay register
    delayed = replace(ch, delay_s=2.0)
    h = discretise(_single(delayed)).impulse(0, 10)[:, 0]
    assert h[2] == pytest.approx(1.0) and np.all(h[:2] == 0)


def test_check_minimal_accepts_thesis_and_rejects_a_padded_model(model):
    check_minimal(model)
    from tse_mpc.lti_model import DiscreteModel
    n = model.n_states
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = model.A
    A[n, n] = 0.5                                    # a mode nothing drives
    padded = DiscreteModel(A, np.vstack([model.B, [0.0, 0.0]]),
                           np.hstack([model.C, np.ones((2, 1))]), 1.0, model.input_names,
                           model.output_names, model.state_labels + ('x',), model.n_core)
    with pytest.raises(RealisationError, match=r'uncontrollable: \[\(0\.5'):
        check_minimal(padded)


def test_bad_ts_rejected(spec):
    with pytest.raises(ValueError, match='ts: must be a positive number'):
        discretise(spec, ts=-1.0)
    with pytest.raises(ValueError, match='minimal: expected'):
        discretise(spec, minimal='maybe')
