"""Offset-free Kalman estimator: analytic gain, disturbance tracking, partial updates."""
import numpy as np
import pytest

from tse_mpc.estimator import EstimatorSettings, OffsetFreeEstimator
from tse_mpc.lti_model import RealisationError, discretise
from tse_mpc.model_file import (ChannelSpec, InputSpec, ModelSpec, OutputSpec,
                                load_model_file)


@pytest.fixture(scope='module')
def model():
    return discretise(load_model_file('thesis_ch6'))


@pytest.mark.parametrize('ratio', [0.1, 1.0, 3.0])
def test_disturbance_gain_is_the_scalar_random_walk_kalman_gain(model, ratio):
    """With no plant noise only d is corrected; d+ = d + w, y = d + v gives
    P = (q + sqrt(q^2 + 4q)) / 2, K = P / (P + 1) with q = ratio^2 (MATLAB default ratio 1)."""
    est = OffsetFreeEstimator(model, EstimatorSettings(disturbance_noise_ratio=ratio))
    q = ratio ** 2
    p = (q + np.sqrt(q * q + 4 * q)) / 2
    np.testing.assert_allclose(est.gain[model.n_states:], np.eye(2) * p / (p + 1), rtol=1e-8,
                               atol=1e-12)
    np.testing.assert_allclose(est.gain[:model.n_states], 0.0, atol=1e-12)


def test_constant_output_disturbance_is_estimated_exactly(model):
    est = OffsetFreeEstimator(model)
    rng = np.random.default_rng(3)
    d_true = np.array([0.8, -12.0])
    x = np.zeros(model.n_states)
    est.initialise(np.zeros(2), np.zeros(2))
    for _ in range(200):
        u = rng.normal(size=2) * [300.0, 0.5]
        est.correct(model.C @ x + d_true)
        est.predict(u)
        x = model.A @ x + model.B @ u
    np.testing.assert_allclose(est.disturbance, d_true, atol=1e-9)
    np.testing.assert_allclose(est.x_plant, x, atol=1e-9)


def test_initialise_is_bumpless(model):
    """Start at rest under u with d explaining y: the first innovation is zero."""
    est = OffsetFreeEstimator(model)
    u = np.array([800.0, 1.0])
    y = np.array([1.5, 40.0])
    est.initialise(y, u)
    before = est.x.copy()
    est.correct(y)
    np.testing.assert_allclose(est.innovation, 0.0, atol=1e-10)
    np.testing.assert_allclose(est.x, before, atol=1e-10)
    np.testing.assert_allclose(est.x_plant, model.steady_state(u))
    est.predict(u)                       # at rest: the state does not move
    np.testing.assert_allclose(est.x, before, atol=1e-9)


def test_invalid_output_is_skipped_without_poisoning(model):
    est = OffsetFreeEstimator(model)
    est.initialise(np.zeros(2), np.zeros(2))
    est.correct(np.array([2.0, np.nan]))
    assert abs(est.disturbance[1]) < 1e-12
    assert est.disturbance[0] == pytest.approx(0.618034 * 2.0, rel=1e-5)
    est.correct(np.array([np.inf, 5.0]), valid=np.array([False, True]))
    assert est.disturbance[1] == pytest.approx(0.618034 * 5.0, rel=1e-5)
    assert np.all(np.isfinite(est.x))


def test_input_noise_ratio_moves_the_plant_states(model):
    est = OffsetFreeEstimator(model, EstimatorSettings(1.0, (1e-3, 0.1)))
    assert np.max(np.abs(est.gain[:model.n_states])) > 1e-4


def test_integrating_plant_is_rejected():
    spec = ModelSpec('int', 1.0, (InputSpec('feed_rate', 'kg/h', 6.0),),
                     (OutputSpec('melt_pressure', 'psi', 350.0),),
                     (ChannelSpec('melt_pressure', 'feed_rate', 'continuous', (1.0,),
                                  (1.0, 0.0)),))
    with pytest.raises(RealisationError, match='pole at z = 1'):
        OffsetFreeEstimator(discretise(spec))


@pytest.mark.parametrize('kwargs, match', [
    (dict(disturbance_noise_ratio=0.0), 'must be > 0 for every output'),
    (dict(disturbance_noise_ratio=(1.0, -1.0)), 'disturbance_noise_ratio: expected finite'),
    (dict(input_noise_ratio=float('nan')), 'input_noise_ratio: expected finite'),
])
def test_settings_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EstimatorSettings(**kwargs)


def test_wrong_ratio_length_is_rejected(model):
    with pytest.raises(ValueError, match='disturbance_noise_ratio: expected 2'):
        OffsetFreeEstimator(model, EstimatorSettings(disturbance_noise_ratio=(1.0, 1.0, 1.0)))
