"""LtiChannel, DeadTime and FirstOrderLag against analytic results."""
from __future__ import annotations

import math

import control
import numpy as np
import pytest

from tse_sim.transfer import DeadTime, FirstOrderLag, LtiChannel, delay_samples

# Thesis eq. 6.5-6.8 (num, den, dead time s).
THESIS_TF = {
    'g11': ([-6.972e-6, 4.367e-6], [1.0, 0.1586, 0.003288], 0.0),
    'g': ([-89.23, -191.3, 2.259], [1.0, 0.4518, 0.05643, 0.002522], 0.0),
    'g12': ([-1.7e-4, 9.7e-4], [1.0, 0.265, 0.002571], 56.0),
    'g22': ([-0.2341, 0.6405], [1.0, 0.2116, 0.01437], 24.0),
}


@pytest.mark.parametrize('name', sorted(THESIS_TF))
def test_channel_step_is_the_sampled_continuous_step_response(name):
    num, den, delay = THESIS_TF[name]
    dt = 0.1
    ch = LtiChannel(num, den, dt, delay, name=name)
    ch.reset(0.0)
    n = 4000
    y = np.array([ch.step(1.0) for _ in range(n)])
    t = np.arange(n + 1) * dt
    h = control.step_response(control.tf(num, den), t).outputs[1:]
    nd = int(round(delay / dt))
    expected = np.concatenate([np.zeros(nd), h[:n - nd]])
    np.testing.assert_allclose(y, expected, rtol=1e-9, atol=1e-12 * abs(ch.gain))
    # The dead time is exact to the sample: zero through t = delay, moving at delay + dt.
    assert np.all(y[:nd] == 0.0)
    assert y[nd] != 0.0


def test_higher_order_channel_uses_the_general_path():
    # g22 in series with g11's denominator: 4 states.
    num = [0.5]
    den = list(np.polymul(THESIS_TF['g22'][1], THESIS_TF['g11'][1]))
    ch = LtiChannel(num, den, 0.5, 1.0)
    assert ch.A.shape == (4, 4)
    ch.reset(0.0)
    y = np.array([ch.step(2.0) for _ in range(600)])
    t = np.arange(601) * 0.5
    h = control.step_response(control.tf(num, den), t).outputs[1:]
    np.testing.assert_allclose(y, 2.0 * np.concatenate([[0.0, 0.0], h[:-2]]), rtol=1e-9,
                               atol=1e-12)


@pytest.mark.parametrize('name, gain', [('g11', 1.328e-3), ('g', 896.0), ('g12', 0.377),
                                        ('g22', 44.6)])
def test_channel_gain_is_the_thesis_gain(name, gain):
    num, den, delay = THESIS_TF[name]
    ch = LtiChannel(num, den, 0.1, delay)
    np.testing.assert_allclose(ch.gain, gain, rtol=2e-3)


def test_zoh_at_one_second_gives_the_thesis_discrete_model_back():
    # eq. 5.4: F = 1 - 1.796 q^-1 + 0.809 q^-2, B = 0.0879 q^-25 + 0.488 q^-26 (24 s delay).
    ch = LtiChannel(*THESIS_TF['g22'][:2], dt_s=1.0)
    a = np.poly(np.linalg.eigvals(ch.A))
    np.testing.assert_allclose(a, [1.0, -1.796, 0.809], atol=1.5e-3)
    # Markov parameters of B/F: C B and C A B give the q^-1, q^-2 numerator terms
    # (after the extra dead time).
    b1 = (ch.C @ ch.B).item()
    b2 = (ch.C @ ch.A @ ch.B).item() + a[1] * b1
    np.testing.assert_allclose([b1, b2], [0.0879, 0.488], atol=1.5e-3)


def test_reset_puts_the_channel_at_steady_state():
    ch = LtiChannel(*THESIS_TF['g'][:2], dt_s=0.1, delay_s=2.0)
    y0 = ch.reset(0.25)
    assert y0 == pytest.approx(0.25 * ch.gain)
    ys = [ch.step(0.25) for _ in range(500)]
    np.testing.assert_allclose(ys, y0, rtol=1e-12)


def test_static_and_first_order_channels():
    static = LtiChannel([3.0], [2.0], 0.1, 0.3)
    static.reset(0.0)
    assert [static.step(1.0) for _ in range(5)] == [0.0, 0.0, 0.0, 1.5, 1.5]
    tau, k, dt = 48.0, 0.135, 0.1
    first = LtiChannel([k / tau], [1.0, 1.0 / tau], dt)
    first.reset(0.0)
    y = np.array([first.step(1.0) for _ in range(1000)])
    t = np.arange(1, 1001) * dt
    np.testing.assert_allclose(y, k * (1.0 - np.exp(-t / tau)), rtol=1e-9)


@pytest.mark.parametrize('num, den, match', [
    ([], [1.0, 1.0], 'must not be empty'),
    ([1.0], [0.0, 1.0], 'leading coefficient'),
    ([1.0, 2.0, 3.0], [1.0, 1.0], 'improper'),
    ([1.0], [1.0, 0.0], 'root at s = 0'),
    ([math.nan], [1.0, 1.0], 'finite'),
])
def test_bad_transfer_functions_are_rejected(num, den, match):
    with pytest.raises(ValueError, match=match):
        LtiChannel(num, den, 0.1)


def test_delay_must_be_a_multiple_of_the_step():
    assert delay_samples(56.0, 0.1) == 560
    assert delay_samples(24.0, 0.05) == 480
    with pytest.raises(ValueError, match='integer multiple'):
        delay_samples(0.25, 0.1)
    with pytest.raises(ValueError, match='>= 0'):
        delay_samples(-1.0, 0.1)
    with pytest.raises(ValueError, match='g12.delay_s'):
        LtiChannel([1.0], [1.0, 1.0], 0.1, 5.55, name='g12')


def test_dead_time_fifo():
    d = DeadTime(3)
    d.reset(7.0)
    out = [d.step(float(u)) for u in range(10)]
    assert out == [7.0, 7.0, 7.0] + [float(u) for u in range(7)]
    assert DeadTime(0).step(2.5) == 2.5
    with pytest.raises(ValueError, match='n_samples'):
        DeadTime(-1)


def test_first_order_lag_is_exact():
    lag = FirstOrderLag(2.0, 0.1)
    lag.reset(1.0)
    y = [lag.step(3.0) for _ in range(50)]
    t = np.arange(1, 51) * 0.1
    np.testing.assert_allclose(y, 3.0 - 2.0 * np.exp(-t / 2.0), rtol=1e-12)
    passthrough = FirstOrderLag(0.0, 0.1)
    assert passthrough.step(4.0) == 4.0
    with pytest.raises(ValueError, match='time_constant_s'):
        FirstOrderLag(-1.0, 0.1)
