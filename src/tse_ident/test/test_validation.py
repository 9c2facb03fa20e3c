"""Validation: eq. 4.8, simulation vs one-step fits, residual tests and their error rates."""

import numpy as np
import pytest
from scipy.signal import lfilter

from tse_ident.pem import PolyModel, armax, simulate
from tse_ident.validation import (autocorrelation, compare, cross_correlation, fit_percent,
                                  ljung_box, residual_tests, validate)


def test_fit_percent_eq_4_8():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full(4, y.mean())) == pytest.approx(0.0)
    yhat = y + np.array([0.5, -0.5, 0.5, -0.5])
    assert fit_percent(y, yhat) == pytest.approx(100 * (1 - 1.0 / np.sqrt(5.0)))
    with pytest.raises(ValueError, match='constant'):
        fit_percent(np.ones(4), np.ones(4))
    with pytest.raises(ValueError, match='finite'):
        fit_percent(y, np.r_[1.0, np.nan, 1.0, 1.0])


def _record(seed, n=3000):
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.choice([-1.0, 1.0], n // 10), 10)
    a, b, c = [1.0, -0.9], [0.0, 0.5], [1.0, -0.5]
    truth = PolyModel.from_polynomials('armax', 1.0, A=a, B=b, C=c)
    e = 0.3 * rng.standard_normal(n)
    return truth, simulate(truth, u, e), u, e


def test_compare_infinite_horizon_and_one_step_are_distinct():
    truth, y, u, e = _record(0)
    c = compare(truth, y, u)
    noise = lfilter(truth.C, truth.A, e)
    assert c.fit_percent == pytest.approx(fit_percent(y, y - noise))
    # one-step predictor of the true model leaves the innovations (once the predictor,
    # started clean at the longest lag, has forgotten its start: C's root is 0.5)
    err = c.y - c.y_one_step
    assert err[0] == 0.0
    np.testing.assert_allclose(err[40:], e[40:], atol=1e-9)
    assert c.fit_one_step_percent > c.fit_percent


def test_scoring_a_segment_runs_the_model_from_the_record_start():
    truth, y, u, _ = _record(1)
    half = compare(truth, y, u, start=1500)
    assert half.y.size == 1500 and half.start == 1500
    np.testing.assert_allclose(half.y_sim, simulate(truth, u)[1500:])
    m = validate(truth, y, u, start=1500)
    assert m.fit_percent == pytest.approx(half.fit_percent)
    assert m.metadata['validation'] == {'start': 1500, 'stop': 3000, 'n': 1500}


def test_correlation_helpers():
    x = np.random.default_rng(2).standard_normal(4000)
    r = autocorrelation(x, 5)
    assert r[0] == 1.0 and np.all(np.abs(r[1:]) < 0.05)
    z = np.r_[np.zeros(3), x[:-3]]                       # z(t) = x(t - 3)
    c = cross_correlation(z, x, 5)
    assert np.argmax(c) == 5 + 3 and c[8] == pytest.approx(1.0, abs=0.01)


@pytest.mark.parametrize('alpha', [0.05, 0.01])
def test_whiteness_test_false_alarm_rate_is_nominal(alpha):
    rng = np.random.default_rng(3)
    trials = 2000
    rejected = sum(ljung_box(rng.standard_normal(500), 20)[2] < alpha for _ in range(trials))
    rate = rejected / trials
    se = np.sqrt(alpha * (1 - alpha) / trials)
    assert abs(rate - alpha) < 4 * se + 0.2 * alpha, rate


def test_whiteness_test_detects_coloured_residuals():
    rng = np.random.default_rng(4)
    e = lfilter([1.0], [1.0, -0.3], rng.standard_normal(1000))
    q, dof, p = ljung_box(e, 20)
    assert dof == 20 and p < 1e-6
    with pytest.raises(ValueError, match='degrees of freedom'):
        ljung_box(e, 3, n_params=3)


def test_residual_tests_pass_for_truth_and_fail_for_wrong_model():
    truth, y, u, _ = _record(5)
    ok = residual_tests(truth, y, u, max_lag=20)
    assert ok.white and ok.independent
    assert ok.bound == pytest.approx(2.5758 / np.sqrt(y.size - 1), rel=1e-3)
    assert ok.dof == 19                                 # 20 lags minus nc = 1
    wrong_gain = truth.replace(B=np.array([0.0, 0.8]))
    bad = residual_tests(wrong_gain, y, u, max_lag=20)
    assert not bad.independent and bad.ccf_outside > 3
    no_noise_model = truth.replace(C=np.array([1.0, 0.0]))
    assert not residual_tests(no_noise_model, y, u, max_lag=20).white


def test_estimated_model_validates_on_whole_record():
    truth, y, u, _ = _record(6)
    m = armax(y[:1500], u[:1500], 1, 1, 1, 1)
    c_est = compare(m, y, u)
    c_true = compare(truth, y, u)
    assert abs(c_est.fit_percent - c_true.fit_percent) < 2.0
