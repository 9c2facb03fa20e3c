"""Correlation analysis (delay and order hints) and Blackman-Tukey spectral analysis."""

import numpy as np
import pytest
from scipy.signal import freqz, lfilter

from tse_ident.errors import RecordTooShortError
from tse_ident.nonparametric import impulse_response, spectral_analysis


def coloured_binary(n, rng):
    return np.repeat(rng.choice([-1.0, 1.0], n), rng.integers(1, 4, n))[:n]


@pytest.mark.parametrize('b,a,nk,order', [
    ([0, 0, 0, 1.0], [1, -0.8], 3, 1),                 # first order, delay 3
    ([0, 0.5, 0.3], [1, -1.5, 0.7], 1, 2),             # second order, ZOH delay only
])
def test_delay_and_order_hints(b, a, nk, order):
    rng = np.random.default_rng(0)
    u = coloured_binary(3000, rng)
    y = lfilter(b, a, u) + 0.5 * rng.standard_normal(3000)
    r = impulse_response(y, u, n_lags=30)
    assert r.first_significant_lag == nk
    assert r.order_hint == order
    assert np.all(np.abs(r.g[:nk]) < r.bound)


def test_prewhitening_recovers_impulse_response_of_coloured_input():
    rng = np.random.default_rng(1)
    n = 20000
    u = lfilter([1.0], [1, -0.9], rng.standard_normal(n))   # strongly coloured input
    b, a = [0, 1.0, 0.5], [1, -0.6]
    y = lfilter(b, a, u) + 0.2 * rng.standard_normal(n)
    _, g_true = np.arange(21), lfilter(b, a, np.r_[1.0, np.zeros(20)])
    r = impulse_response(y, u, n_lags=20, prewhiten_order=10)
    np.testing.assert_allclose(r.g, g_true, atol=4 * r.bound / 2.576)
    raw = impulse_response(y, u, n_lags=20, prewhiten_order=0)
    assert np.max(np.abs(raw.g - g_true)) > 1.0             # without prewhitening: smeared


def test_band_is_99_percent_under_no_relation():
    rng = np.random.default_rng(2)
    out = 0
    for _ in range(20):
        u = rng.standard_normal(2000)
        y = rng.standard_normal(2000)
        r = impulse_response(y, u, n_lags=30, prewhiten_order=0)
        out += int(np.sum(r.significant))
        assert r.bound == pytest.approx(2.5758 / np.sqrt(2000), rel=0.1)
    assert out / (20 * 31) < 0.03          # nominal 1 %


def test_impulse_errors():
    with pytest.raises(RecordTooShortError, match='at least 120'):
        impulse_response(np.zeros(50), np.ones(50), n_lags=30)
    with pytest.raises(ValueError, match='equal length'):
        impulse_response(np.zeros(50), np.ones(40))
    with pytest.raises(ValueError, match='constant'):
        impulse_response(np.arange(200.0), np.ones(200), prewhiten_order=0)


def test_white_noise_spectrum_level():
    rng = np.random.default_rng(3)
    u = 2.0 * rng.standard_normal(40000)
    s = spectral_analysis(u, u, ts=0.5, window=30)
    np.testing.assert_allclose(s.phi_u, 4.0 * 0.5, rtol=0.12)    # sigma^2 * ts
    assert s.omega[-1] == pytest.approx(np.pi / 0.5)
    np.testing.assert_allclose(s.coherence, 1.0, rtol=1e-9)


def test_frequency_response_estimate_matches_truth():
    rng = np.random.default_rng(4)
    n = 40000
    u = rng.standard_normal(n)
    b, a = [0, 0.5], [1, -0.5]
    y = lfilter(b, a, u) + 0.1 * rng.standard_normal(n)
    s = spectral_analysis(y, u, ts=1.0, window=60)
    _, g = freqz(b, a, worN=s.omega)
    np.testing.assert_allclose(np.abs(s.G), np.abs(g), rtol=0.08)
    np.testing.assert_allclose(np.angle(s.G), np.angle(g), atol=0.08)
    np.testing.assert_allclose(np.mean(s.phi_v), 0.01, rtol=0.25)   # noise spectrum 0.1^2
    assert s.window == 60 and spectral_analysis(y[:200], u[:200]).window == 20


def test_spectral_window_errors():
    with pytest.raises(RecordTooShortError, match='lag window'):
        spectral_analysis(np.zeros(10), np.ones(10))
