"""Analysis through python-control: c2d/d2c round trips, poles/zeros, step, Bode, rank."""

import control
import numpy as np
import pytest

from tse_ident import analysis as an
from tse_ident.errors import ConversionError
from tse_ident.pem import PolyModel
from tse_ident.thesis_models import CASES

# eq. 6.5, 6.7, 6.8: continuous forms (num, den, delay_s)
G11 = ([-6.972e-6, 4.367e-6], [1.0, 0.1586, 0.003288], 0.0)
G12 = ([-1.7e-4, 9.7e-4], [1.0, 0.265, 0.002571], 56.0)
G22 = ([-0.2341, 0.6405], [1.0, 0.2116, 0.01437], 24.0)


@pytest.mark.parametrize('g,ts', [(G11, 1.0), (G12, 2.0), (G22, 1.0), (G22, 4.0)])
def test_c2d_then_d2c_gives_the_continuous_model_back(g, ts):
    num, den, delay = g
    B, F = an.c2d(num, den, ts, delay)
    assert int(np.flatnonzero(B)[0]) == round(delay / ts) + 1     # ZOH adds one sample
    m = PolyModel.from_polynomials('oe', ts, B=B, F=F)
    c = an.d2c(m)
    np.testing.assert_allclose(c.num, num, rtol=1e-7)
    np.testing.assert_allclose(c.den, den, rtol=1e-7)
    assert c.delay_s == pytest.approx(delay)


@pytest.mark.parametrize('name', ['eq4.13', 'eq5.4', 'eq5.7', 'table7.1-r1'])
def test_d2c_then_c2d_gives_the_discrete_model_back(name):
    m = CASES[name].model
    c = an.d2c(m)
    B, F = an.c2d(c.num, c.den, m.ts, c.delay_s)
    num, den = m.plant
    np.testing.assert_allclose(F, den, atol=1e-10)
    np.testing.assert_allclose(B, num, rtol=1e-8, atol=1e-14)


def test_d2c_of_thesis_eq_5_4_is_eq_6_8():
    c = an.d2c(CASES['eq5.4'].model)
    np.testing.assert_allclose(c.num, G22[0], rtol=0.01)
    np.testing.assert_allclose(c.den, G22[1], rtol=0.01)
    assert c.delay_s == 24.0
    assert c.dc_gain == pytest.approx(44.6, rel=0.01)          # psi per kg/h


def test_d2c_refuses_poles_without_a_real_logarithm():
    m = PolyModel.from_polynomials('oe', 1.0, B=[0, 1.0], F=[1, 0.5])   # pole at -0.5
    with pytest.raises(ConversionError, match='non-positive real axis'):
        an.d2c(m)
    fir = PolyModel.from_polynomials('arx', 1.0, B=[0, 1.0, 0.5, 0.2], A=[1, -0.5])
    with pytest.raises(ConversionError, match='poles at z = 0'):
        an.d2c(fir)
    with pytest.raises(ConversionError, match='not a multiple'):
        an.c2d([1.0], [1.0, 1.0], 1.0, 0.5)


def test_poles_zeros_and_inverse_response_of_eq_4_13():
    m = CASES['eq4.13'].model
    pz = an.pole_zero(m)
    np.testing.assert_allclose(np.sort(pz.poles.real), np.sort(np.roots([1, -1.85, 0.853]).real))
    np.testing.assert_allclose(pz.zeros_outside, [8.409 / 4.372])
    assert pz.nonminimum_phase and pz.stable
    s = an.step_response(m, 400)
    assert s.inverse_response and s.y[1] < 0 < s.dc_gain
    assert s.dc_gain == pytest.approx((8.409e-6 - 4.372e-6) / (1 - 1.85 + 0.853))
    assert s.y[-1] == pytest.approx(s.dc_gain, rel=0.02)


def test_eq_5_4_has_outside_zero_but_no_sampled_inverse_response():
    m = CASES['eq5.4'].model
    pz = an.pole_zero(m)
    assert pz.nonminimum_phase and pz.zeros_outside[0].real < -1     # zero at -5.55
    s = an.step_response(m)
    assert not s.inverse_response and s.t[np.flatnonzero(s.y)[0]] == 25.0


def test_bode_and_nyquist_data():
    m = PolyModel.from_polynomials('oe', 2.0, B=[0, 0.5], F=[1, -0.5])
    w = np.array([1e-4, 0.5, np.pi / 2.0])
    b = an.bode(m, w)
    z = np.exp(1j * w * 2.0)
    g = 0.5 / (z - 0.5)
    np.testing.assert_allclose(b.response, g, rtol=1e-10)
    np.testing.assert_allclose(b.magnitude[0], an.dc_gain(m), rtol=1e-6)
    np.testing.assert_allclose(an.nyquist(m, w), g, rtol=1e-10)
    assert an.bode(m).omega[-1] == pytest.approx(np.pi / 2.0)
    with pytest.raises(ValueError, match='omega must be in'):
        an.bode(m, [10.0])


def test_controllability_rank_of_eq_6_10_is_6():
    g = [(0, 0, G11), (0, 1, G12), (1, 1, G22)]
    chans = [(o, i, control.c2d(control.tf(num, den), 1.0, 'zoh')) for o, i, (num, den, _) in g]
    sys = an.block_state_space(chans, 2, 2)
    assert sys.nstates == 6
    assert an.controllability_rank(sys) == 6
    # two identical first-order channels on one input: only one direction is reachable
    same = control.tf([0.5], [1, -0.5], 1.0)
    dup = an.block_state_space([(0, 0, same), (1, 0, same)], 2, 1)
    assert an.controllability_rank(dup) == 1
    assert an.controllability_rank(CASES['eq4.14'].model) == 3
