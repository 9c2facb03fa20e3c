"""Prediction-error estimators on synthetic records with known truth."""

import json

import numpy as np
import pytest
from scipy.signal import lfilter

from tse_ident import pem
from tse_ident.errors import IdentificationError, RecordTooShortError
from tse_ident.pem import ModelOrders, PemSettings, PolyModel, arx, armax, bj, estimate, oe
from tse_ident.polynomials import is_stable

A = np.array([1.0, -1.5, 0.7])
B = np.array([0.0, 1.0, 0.5])
C = np.array([1.0, -0.5, 0.2])
D = np.array([1.0, -0.8])
F = np.array([1.0, -1.2, 0.5])


def prbs_like(n, rng):
    """Binary input held for 1-4 samples: persistently exciting, not white."""
    return np.repeat(rng.choice([-1.0, 1.0], n), rng.integers(1, 4, n))[:n]


def within(model, truth, k):
    """|estimate - truth| <= k standard errors for every free coefficient."""
    z = (model.parameters - truth) / np.sqrt(np.diag(model.covariance))
    return np.all(np.abs(z) <= k), z


def test_arx_noise_free_is_exact():
    rng = np.random.default_rng(0)
    u = prbs_like(500, rng)
    y = lfilter(B, A, u)
    m = arx(y, u, 2, 2, 1)
    np.testing.assert_allclose(m.A, A, atol=1e-10)
    np.testing.assert_allclose(m.B, B, atol=1e-10)
    assert m.structure == 'arx' and m.nk == 1 and m.B[0] == 0.0


def test_arx_within_standard_errors():
    rng = np.random.default_rng(1)
    u = prbs_like(3000, rng)
    y = lfilter(B, A, u) + lfilter([1.0], A, 0.3 * rng.standard_normal(3000))
    m = arx(y, u, 2, 2, 1)
    ok, z = within(m, np.r_[A[1:], B[1:]], 4.0)
    assert ok, z
    assert m.noise_variance == pytest.approx(0.09, rel=0.1)


def test_armax_recovers_truth_where_arx_is_biased():
    rng = np.random.default_rng(2)
    n = 4000
    u = prbs_like(n, rng)
    y = lfilter(B, A, u) + lfilter(C, A, 0.5 * rng.standard_normal(n))
    m = armax(y, u, 2, 2, 2, 1)
    ok, z = within(m, np.r_[A[1:], B[1:], C[1:]], 4.0)
    assert ok, z
    assert m.converged and is_stable(m.C)
    biased = arx(y, u, 2, 2, 1)
    zb = (biased.parameters - np.r_[A[1:], B[1:]]) / np.sqrt(np.diag(biased.covariance))
    assert np.max(np.abs(zb)) > 6.0        # ARX cannot explain coloured noise


def test_oe_recovers_truth():
    rng = np.random.default_rng(3)
    n = 3000
    u = prbs_like(n, rng)
    y = lfilter(B, F, u) + 0.3 * rng.standard_normal(n)
    m = oe(y, u, 2, 2, 1)
    ok, z = within(m, np.r_[B[1:], F[1:]], 4.0)
    assert ok, z
    assert m.A.tolist() == [1.0] and m.C.tolist() == [1.0] and is_stable(m.F)


def test_bj_recovers_truth_with_delay():
    rng = np.random.default_rng(4)
    n = 6000
    u = prbs_like(n, rng)
    b3 = np.r_[0.0, 0.0, 0.0, 1.0, 0.5]                  # nk = 3
    y = lfilter(b3, F, u) + lfilter(C[:2], D, 0.3 * rng.standard_normal(n))
    m = bj(y, u, nb=2, nc=1, nd=1, nf=2, nk=3)
    ok, z = within(m, np.r_[b3[3:], C[1:2], D[1:], F[1:]], 4.0)
    assert ok, z
    assert m.nk == 3 and m.B.tolist()[:3] == [0.0, 0.0, 0.0]


def test_direct_feedthrough_nk0():
    rng = np.random.default_rng(5)
    u = prbs_like(2000, rng)
    y = lfilter([0.7, 0.2], [1.0, -0.6], u) + 0.05 * rng.standard_normal(2000)
    m = arx(y, u, 1, 2, 0)
    np.testing.assert_allclose(m.B, [0.7, 0.2], atol=0.02)


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(6)
    n = 400
    u = rng.standard_normal(n)
    y = rng.standard_normal(n)
    o = ModelOrders('bj', nb=2, nc=1, nd=1, nf=2, nk=1)
    theta = np.array([1.0, 0.5, -0.4, -0.7, -1.1, 0.4])
    n0 = o.max_lag

    def err(th):
        return pem._errors(y, u, *pem._unpack(th, o), n0)[0][n0:]

    polys = pem._unpack(theta, o)
    e, v, w = pem._errors(y, u, *polys, n0)
    psi = pem._jacobian(y, u, e, v, w, *polys, o, n0)
    h = 1e-6
    num = np.column_stack([-(err(theta + h * ei) - err(theta - h * ei)) / (2 * h)
                           for ei in np.eye(theta.size)])
    np.testing.assert_allclose(psi, num, rtol=1e-5, atol=1e-7)
    # ARMAX: also the a-columns
    oa = ModelOrders('armax', na=2, nb=1, nc=2, nk=2)
    th = np.array([-1.2, 0.5, 0.8, 0.3, 0.1])
    pa = pem._unpack(th, oa)
    ea, va, wa = pem._errors(y, u, *pa, oa.max_lag)
    psia = pem._jacobian(y, u, ea, va, wa, *pa, oa, oa.max_lag)

    def erra(t):
        return pem._errors(y, u, *pem._unpack(t, oa), oa.max_lag)[0][oa.max_lag:]

    numa = np.column_stack([-(erra(th + h * ei) - erra(th - h * ei)) / (2 * h)
                            for ei in np.eye(th.size)])
    np.testing.assert_allclose(psia, numa, rtol=1e-5, atol=1e-7)


def test_standard_errors_match_monte_carlo_spread():
    """Reported standard errors agree with the spread over seeds (ARMAX(1,1,1,1))."""
    a, b, c = [1.0, -0.9], [0.0, 0.5], [1.0, -0.5]
    est, ses = [], []
    for seed in range(40):
        rng = np.random.default_rng(100 + seed)
        u = prbs_like(1500, rng)
        y = lfilter(b, a, u) + lfilter(c, a, 0.5 * rng.standard_normal(1500))
        m = armax(y, u, 1, 1, 1, 1)
        est.append(m.parameters)
        ses.append(np.sqrt(np.diag(m.covariance)))
    ratio = np.std(est, axis=0, ddof=1) / np.mean(ses, axis=0)
    assert np.all((ratio > 0.7) & (ratio < 1.4)), ratio
    bias = np.abs(np.mean(est, axis=0) - [-0.9, 0.5, -0.5]) / np.mean(ses, axis=0)
    assert np.all(bias < 0.6), bias


def test_unstable_initial_noise_model_is_projected():
    # the truth has C with a root outside the unit circle: the estimate is its mirror
    rng = np.random.default_rng(7)
    n = 4000
    u = prbs_like(n, rng)
    c_bad = [1.0, -2.0]                                     # root at 2
    y = lfilter(B, A, u) + lfilter(c_bad, A, 0.2 * rng.standard_normal(n))
    m = armax(y, u, 2, 2, 1, 1)
    assert is_stable(m.C)
    assert m.C[1] == pytest.approx(-0.5, abs=0.05)          # mirrored root 1/2


def test_polymodel_json_round_trip_and_keys():
    rng = np.random.default_rng(8)
    u = prbs_like(600, rng)
    y = lfilter(B, A, u) + lfilter(C, A, 0.1 * rng.standard_normal(600))
    m = armax(y, u, 2, 2, 2, 1, ts=2.0, input_name='N', output_name='Tm',
              metadata={'note': 'x'})
    d = json.loads(m.to_json())
    for key in ('structure', 'na', 'nb', 'nc', 'nd', 'nf', 'nk', 'ts', 'A', 'B', 'C', 'D', 'F',
                'A_std', 'B_std', 'C_std', 'D_std', 'F_std', 'fit_percent',
                'fit_one_step_percent', 'aic', 'fpe'):
        assert key in d
    assert (d['na'], d['nb'], d['nc'], d['nd'], d['nf'], d['nk']) == (2, 2, 2, 0, 0, 1)
    assert d['D'] == [1.0] and d['F'] == [1.0] and d['B'][0] == 0.0 and d['A'][0] == 1.0
    back = PolyModel.from_json(m.to_json())
    np.testing.assert_array_equal(back.parameters, m.parameters)
    np.testing.assert_array_equal(back.covariance, m.covariance)
    assert back.metadata == {'note': 'x'} and back.input_name == 'N' and back.ts == 2.0


def test_aic_and_fpe_definitions():
    rng = np.random.default_rng(9)
    u = prbs_like(800, rng)
    y = lfilter(B, A, u) + 0.2 * rng.standard_normal(800)
    m = arx(y, u, 2, 2, 1)
    n, p = m.n_samples, m.n_params
    assert m.fpe == pytest.approx(m.loss * (1 + p / n) / (1 - p / n))
    assert m.aic == pytest.approx(n * np.log(m.loss) + 2 * p + n * (np.log(2 * np.pi) + 1))
    e = pem.prediction_errors(m, y, u)[m.orders.max_lag:]
    assert m.loss == pytest.approx(np.mean(e ** 2))


@pytest.mark.parametrize('kwargs,match', [
    ({'structure': 'arx', 'na': 2, 'nc': 1}, 'nc must be 0'),
    ({'structure': 'oe', 'na': 1, 'nf': 1}, 'na must be 0'),
    ({'structure': 'armax', 'nb': 0}, 'nb must be >= 1'),
    ({'structure': 'bj', 'nk': -1}, 'nk must be'),
    ({'structure': 'nope'}, 'structure must be'),
])
def test_bad_orders(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ModelOrders(**kwargs)


def test_bad_data():
    u = np.ones(100)
    u[::2] = -1
    o = ModelOrders('armax', na=2, nb=2, nc=2)
    with pytest.raises(RecordTooShortError, match='needs at least 60 samples'):
        estimate(u[:50], u[:50], o)
    y = u.copy()
    y[10] = np.nan
    with pytest.raises(ValueError, match='non-finite values .* index 10'):
        estimate(y, u, o)
    with pytest.raises(ValueError, match='same length'):
        estimate(u, u[:-1], o)
    with pytest.raises(IdentificationError, match='constant'):
        estimate(u, np.ones(100), o)
    with pytest.raises(ValueError, match='ts must be'):
        estimate(u, u, o, ts=0.0)
    with pytest.raises(ValueError, match='tolerance'):
        PemSettings(tolerance=0.0)


def test_thesis_eq_4_14_noise_model_is_replaced_by_its_spectral_factor():
    from tse_ident.thesis_models import CASES
    m, scale = CASES['eq4.14'].identifiable
    assert is_stable(m.C) and not is_stable(CASES['eq4.14'].model.C)
    root = (1.265 + np.sqrt(1.265 ** 2 + 4 * 0.2911)) / 2
    assert scale == pytest.approx(root ** 2)
    np.testing.assert_array_equal(m.A, CASES['eq4.14'].model.A)
    assert CASES['eq4.13'].identifiable[1] == 1.0


def test_polymodel_validation():
    with pytest.raises(ValueError, match='monic'):
        PolyModel.from_polynomials('armax', 1.0, A=[2.0, 1.0], B=[0, 1.0])
    with pytest.raises(ValueError, match='ts must be'):
        PolyModel.from_polynomials('arx', -1.0, B=[0, 1.0])
    m = PolyModel.from_polynomials('oe', 1.0, B=[0, 0, 1.0], F=[1, -0.5])
    assert (m.nk, m.nb, m.nf) == (2, 1, 1)
    np.testing.assert_allclose(pem.simulate(m, np.ones(4)), [0, 0, 1.0, 1.5])
