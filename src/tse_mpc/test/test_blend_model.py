"""The controller's material model: log-additive mixing, the RTD, the die response, FOPDT."""
import math

import numpy as np
import pytest

from tse_mpc.blend_model import BlendModel, GRADE_30, GRADE_70, Rtd

M = BlendModel()


def test_grades_and_pure_materials():
    assert M.mi(0.0) == pytest.approx(1.2) and M.mi(1.0) == pytest.approx(4.9)
    assert M.mi(GRADE_30) == pytest.approx(math.exp(0.3 * math.log(4.9) + 0.7 * math.log(1.2)))
    assert round(M.mi(GRADE_30), 2) == 1.83 and round(M.mi(GRADE_70), 2) == 3.21
    assert M.gain == pytest.approx(math.log(4.9 / 1.2)) and M.mi_range == (1.2, 4.9)


def test_ln_mi_is_linear_and_blend_of_mi_inverts_it():
    w = np.linspace(0.0, 1.0, 11)
    np.testing.assert_allclose(np.diff(M.ln_mi(w), 2), 0.0, atol=1e-12)
    for x in w:
        assert M.blend_of_mi(M.mi(x)) == pytest.approx(x, abs=1e-12)


@pytest.mark.parametrize('mi', [math.nan, math.inf, 0.0, -1.0, 1.1, 5.0, True, 'x', None])
def test_blend_of_mi_refuses_what_no_blend_gives(mi):
    with pytest.raises(ValueError):
        M.blend_of_mi(mi)


def test_blend_of_mi_names_the_reachable_range():
    with pytest.raises(ValueError, match=r'no blend gives it .*1\.2\.\.4\.9'):
        M.blend_of_mi(6.0)


def test_rtd_at_nominal_and_scaled_feed():
    r = M.rtd()
    assert (r.dead_time_s, r.lag_s, r.mean_s) == (30.0, 34.0, 98.0)
    r3, r12 = M.rtd(3.0), M.rtd(12.0)
    assert (r3.dead_time_s, r3.lag_s) == (60.0, 68.0)
    assert (r12.dead_time_s, r12.lag_s) == (15.0, 17.0)
    # the mean residence time is the integral of 1 - S
    t = np.linspace(0.0, 2000.0, 200001)
    assert np.trapezoid(1.0 - r.step(t), t) == pytest.approx(98.0, rel=1e-4)


@pytest.mark.parametrize('feed', [0.0, -2.0, math.nan, math.inf])
def test_rtd_refuses_a_bad_feed(feed):
    with pytest.raises(ValueError, match='feed_kg_h'):
        M.rtd(feed)


@pytest.mark.parametrize('theta, ts', [(30.0, 2.0), (31.0, 2.0), (30.0, 0.7)])
def test_die_response_of_a_step_is_the_rtd_step_response_at_the_samples(theta, ts):
    model = BlendModel(dead_time_s=theta, mean_residence_s=theta + 68.0)
    z = model.die_blend(np.ones(400), ts, initial=0.0)
    np.testing.assert_allclose(z, model.rtd().step(np.arange(400) * ts), atol=1e-12)
    assert z[0] == 0.0 and np.all(z[np.arange(400) * ts <= theta] == 0.0)


def test_die_response_scales_with_the_feed():
    w = np.r_[np.full(10, 0.3), np.full(500, 0.7)]
    slow = M.die_blend(w, 1.0, 3.0)
    fast = M.die_blend(w, 1.0, 12.0)
    nominal = M.die_blend(w, 1.0)
    # the time the die is half-way: 10 s + 'median' residence, scaling with F0/F
    half = [np.argmax(z >= 0.5) - 10 for z in (fast, nominal, slow)]
    assert half[0] * 2 == pytest.approx(half[1], abs=1) and half[1] * 2 == pytest.approx(
        half[2], abs=1)


def test_plug_flow_is_a_pure_delay():
    model = BlendModel(dead_time_s=10.0, mean_residence_s=10.0)
    w = np.r_[np.zeros(3), np.ones(10)]
    z = model.die_blend(w, 2.0, initial=0.0)
    # blend[3] (on [6, 8) s) reaches the die on [16, 18) s: sampled from t = 18 s on (S(t)
    # counts material that arrived strictly before t)
    np.testing.assert_array_equal(z, (np.arange(13) * 2.0 > 16.0).astype(float))


def test_die_ln_mi_is_linear_in_the_blend_history():
    rng = np.random.default_rng(3)
    a, b = rng.uniform(0, 1, 200), rng.uniform(0, 1, 200)
    lhs = M.die_ln_mi(0.25 * a + 0.75 * b, 2.0, initial=0.5)
    rhs = 0.25 * M.die_ln_mi(a, 2.0, initial=0.5) + 0.75 * M.die_ln_mi(b, 2.0, initial=0.5)
    np.testing.assert_allclose(lhs, rhs, atol=1e-12)
    np.testing.assert_allclose(M.die_mi(a, 2.0), np.exp(M.die_ln_mi(a, 2.0)))


@pytest.mark.parametrize('blend, ts', [([], 2.0), ([0.3, math.nan], 2.0), ([0.3], 0.0),
                                       ([0.3], -1.0), ([0.3], math.inf)])
def test_die_response_refuses_bad_input(blend, ts):
    with pytest.raises(ValueError):
        M.die_blend(np.asarray(blend, dtype=float), ts)


def test_fopdt_by_the_half_rule():
    f = M.fopdt()
    assert (f.theta_s, f.tau_s) == (47.0, 51.0) and f.gain == pytest.approx(M.gain)
    assert f.rms_error < 0.03
    f3 = M.fopdt(3.0)
    assert (f3.theta_s, f3.tau_s) == (94.0, 102.0)


def test_settle_time():
    r = M.rtd()
    t = r.settle_s(1e-4)
    assert 1.0 - r.step(t) == pytest.approx(1e-4, rel=1e-6)
    assert Rtd(5.0, 0.0, 6.0).settle_s() == 5.0


@pytest.mark.parametrize('kwargs, match', [
    ({'mi1_g_10min': 0.0}, 'mi1_g_10min'), ({'mi2_g_10min': math.nan}, 'mi2_g_10min'),
    ({'mi1_g_10min': 1.2}, 'equal melt indices'), ({'dead_time_s': -1.0}, 'dead_time_s'),
    ({'mean_residence_s': 20.0}, 'shorter than the dead time'),
    ({'nominal_feed_kg_h': 0.0}, 'nominal_feed_kg_h'), ({'mi1_g_10min': True}, 'number'),
    ({'dead_time_s': '30'}, 'number')])
def test_invalid_models_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BlendModel(**kwargs)
