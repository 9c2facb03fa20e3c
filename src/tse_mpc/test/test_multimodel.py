"""Local ARMAX models (Tables 7.1-7.4) and the fuzzy global model (eq. 7.3)."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml
from scipy.signal import lfilter

from tse_mpc.memberships import thesis_ch7_memberships
from tse_mpc.model_file import model_from_dict
from tse_mpc.multimodel import (
    GlobalModel, LocalArmax, MultimodelError, load_multimodel, local_tse_model,
    parse_multimodel, thesis_ch7_spec)

SPEC = thesis_ch7_spec()


def test_tables_7_2_to_7_4_follow_from_table_7_1() -> None:
    """Gains, time constants, state-space C and PI tunings agree with the printed tables."""
    gains = [r.model.gain for r in SPEC.regimes]
    np.testing.assert_allclose(gains, [0.135, 0.128, 0.114], atol=1.5e-3)      # Table 7.2
    taus = [r.model.time_constant_s for r in SPEC.regimes]
    np.testing.assert_allclose(taus, [48.2, 46.7, 55.9], atol=0.05)              # from beta
    ss = np.array([r.model.state_space() for r in SPEC.regimes])
    np.testing.assert_allclose(ss[:, 0], [0.9204, 0.9179, 0.9309])               # Table 7.4
    np.testing.assert_allclose(ss[:, 1], 0.125)
    np.testing.assert_allclose(ss[:, 2], [0.0862, 0.0843, 0.0635], atol=1.5e-4)
    # Table 7.3: direct synthesis, tau_c = 2/3 tau_p -> K_c = 1.5 / K, tau_I = tau_p
    for r in SPEC.regimes:
        assert r.pi.kc == pytest.approx(1.5 / r.model.gain, abs=0.02)
        assert r.pi.tau_i_s == pytest.approx(r.model.time_constant_s, abs=0.03)
    assert SPEC.centres == (110.0, 130.0, 150.0)
    assert SPEC.names == ('regime1', 'regime2', 'regime3')


@pytest.mark.parametrize('i', [0, 1, 2])
def test_global_model_equals_local_model_at_its_centre(i: int) -> None:
    """Scheduled at the centre (h_i = 1), eq. 7.3 reduces to the local model of eq. 7.5."""
    m = SPEC.regimes[i].model
    rng = np.random.default_rng(7)
    n = rng.choice([-10.0, 10.0], size=200) + m.centre_input    # RBS around the centre
    g = GlobalModel(SPEC)
    g.reset(m.centre_input)
    y = np.array([g.step(u, z=m.centre_input) for u in n])
    expected = m.centre_output + lfilter([0.0, m.gamma], [1.0, m.beta], n - m.centre_input)
    # lfilter's y[k] uses u[k-1]; GlobalModel.step(u[k]) returns y at k+1
    np.testing.assert_allclose(y, expected[1:].tolist() + [y[-1]], rtol=0, atol=1e-12)


def test_global_model_on_trapezoid_plateau_is_the_local_model() -> None:
    """With z = N inside a plateau (+-5 rpm) the weights are exactly one-hot."""
    mem = thesis_ch7_memberships('trapezoidal', plateau_fraction=0.5)
    g = GlobalModel(SPEC, mem)
    m = SPEC.regimes[1].model
    n = 130.0 + 4.0 * np.sin(np.arange(100) / 5.0)
    g.reset(130.0)
    y = np.array([g.step(u) for u in n])
    expected = m.centre_output + lfilter([0.0, m.gamma], [1.0, m.beta], n - 130.0)
    np.testing.assert_allclose(y[:-1], expected[1:], atol=1e-12)


def test_blend_between_centres_is_the_weighted_local_outputs() -> None:
    g = GlobalModel(SPEC)
    g.reset(120.0)
    for _ in range(300):
        y = g.step(125.0)
    local = [r.model.centre_output + r.model.gain * (125.0 - r.model.centre_input)
             for r in SPEC.regimes]
    assert y == pytest.approx(0.25 * local[0] + 0.75 * local[1], abs=1e-9)
    assert y == pytest.approx(g.steady_state(125.0), abs=1e-9)
    np.testing.assert_allclose(g.local_outputs(), local, atol=1e-9)


@pytest.mark.parametrize('dt', [0.1, 1.0, 2.0])
def test_resampled_model_matches_at_the_model_instants(dt: float) -> None:
    """Exact ZOH re-sampling: a 4 s ZOH input gives the same output every 4 s at any dt."""
    n_per = int(round(4.0 / dt))
    rng = np.random.default_rng(3)
    u4 = 130.0 + rng.uniform(-15.0, 15.0, 50)
    coarse = GlobalModel(SPEC)
    fine = GlobalModel(SPEC, dt_s=dt)
    coarse.reset(130.0)
    fine.reset(130.0)
    for u in u4:
        yc = coarse.step(u)
        for _ in range(n_per):
            yf = fine.step(u)
        assert yf == pytest.approx(yc, abs=1e-9)


def test_step_response_time_constant_and_gain() -> None:
    m = SPEC.regimes[0].model
    a, g = m.resampled(0.1)
    y, x = [], 0.0
    for _ in range(int(round(m.time_constant_s / 0.1))):
        x = a * x + g * 1.0
        y.append(x)
    assert y[-1] == pytest.approx(m.gain * (1 - np.exp(-1.0)), rel=2e-3)


def test_static_map_is_monotone_on_the_range() -> None:
    g = GlobalModel(SPEC)
    n = np.linspace(95.0, 165.0, 701)
    y = g.steady_state(n)
    assert np.all(np.diff(y) > 0.0)
    np.testing.assert_allclose(g.steady_state(np.array(SPEC.centres)), [209.0, 209.5, 211.0])


def test_local_tse_model_is_a_valid_model_file() -> None:
    spec = model_from_dict(local_tse_model(SPEC.regimes[2]))
    ch = spec.channels[0]
    assert spec.ts == 4.0 and ch.form == 'discrete' and ch.ts == 4.0
    assert ch.num == (0.0, 0.00793) and ch.den == (1.0, -0.9309)
    assert spec.inputs[0].nominal == 150.0 and spec.outputs[0].nominal == 211.0
    assert ch.noise == {'C': (1.0, -0.4241), 'D': (1.0, -0.9309)}


def test_non_finite_input_is_rejected() -> None:
    g = GlobalModel(SPEC)
    with pytest.raises(MultimodelError, match='u must be finite'):
        g.step(float('nan'))
    with pytest.raises(MultimodelError, match='dt_s must be > 0'):
        SPEC.regimes[0].model.resampled(0.0)


@pytest.mark.parametrize('kwargs, match', [
    ({'beta': -1.0}, 'beta must be in'), ({'beta': 0.2}, 'beta must be in'),
    ({'delta': 1.0}, 'delta must be in'), ({'ts_s': 0.0}, 'ts_s must be > 0'),
    ({'gamma': float('inf')}, 'gamma must be finite'), ({'state_b': 0.0}, 'state_b'),
])
def test_bad_local_model_names_the_field(kwargs: dict, match: str) -> None:
    base = dict(beta=-0.92, gamma=0.01, delta=-0.5, ts_s=4.0, centre_input=130.0,
                centre_output=209.5)
    base.update(kwargs)
    with pytest.raises(MultimodelError, match=match):
        LocalArmax(**base)


def _doc() -> dict:
    from importlib.resources import files
    return yaml.safe_load((files('tse_mpc') / 'models' / 'thesis_ch7_local.yaml').read_text())


@pytest.mark.parametrize('edit, match', [
    (lambda d: d.update(schema='tse-model/1'), 'schema must be'),
    (lambda d: d.pop('ts'), "missing key 'ts'"),
    (lambda d: d['regimes'][1]['armax'].pop('gamma'), r"regimes\[1\].armax: missing key"),
    (lambda d: d['regimes'][0]['pi'].update(kc=-1.0), r'regimes\[0\]: kc must be > 0'),
    (lambda d: d['regimes'].reverse(), 'increasing centre'),
    (lambda d: d['regimes'][2].update(name='regime1'), 'unique'),
])
def test_bad_multimodel_file_names_the_key(edit, match: str) -> None:
    doc = copy.deepcopy(_doc())
    edit(doc)
    with pytest.raises(MultimodelError, match=match):
        parse_multimodel(doc)


def test_missing_file_is_reported(tmp_path) -> None:
    with pytest.raises(MultimodelError, match='not found'):
        load_multimodel(tmp_path / 'nope.yaml')


@pytest.mark.parametrize('shape', ['triangular', 'gaussian'])
def test_path_prediction_equals_stepping_the_model(shape: str) -> None:
    """predict() is the step loop of eq. 7.3 in one product, and leaves the state alone."""
    from tse_mpc.memberships import RegimeMemberships
    g = GlobalModel(SPEC, RegimeMemberships(SPEC.membership_settings(shape)))
    g.reset(118.0)
    g.step(124.0)                     # not at rest: the free response matters too
    before = g.local_deviations
    path = np.r_[np.full(3, 126.0), np.linspace(126.0, 101.0, 17), np.full(30, 152.0)]
    predicted = g.predict(path)
    np.testing.assert_array_equal(g.local_deviations, before)
    stepped = [g.step(u) for u in path]
    np.testing.assert_allclose(predicted, stepped, rtol=0, atol=1e-10)


def test_inverse_static_map_is_the_steady_state_target() -> None:
    g = GlobalModel(SPEC)
    for n in (97.0, 110.0, 118.6, 131.0, 149.9, 163.0):
        assert g.inverse_steady_state(g.steady_state(n), 95.0, 165.0) == \
            pytest.approx(n, abs=0.01)
    # beyond the map's range: the nearer bound
    assert g.inverse_steady_state(250.0, 95.0, 165.0) == 165.0
    assert g.inverse_steady_state(150.0, 95.0, 165.0) == 95.0
    with pytest.raises(MultimodelError, match='u_min < u_max'):
        g.inverse_steady_state(209.0, 165.0, 95.0)
    with pytest.raises(MultimodelError, match='u_path'):
        g.predict([120.0, float('nan')])


def test_path_sensitivity_is_the_derivative_of_the_prediction() -> None:
    g = GlobalModel(SPEC)
    g.reset(118.0)
    g.step(124.0)
    u = np.r_[np.full(3, 126.0), np.linspace(126.0, 101.0, 17), np.full(30, 152.0)] + 0.37
    y, jac = g.predict_with_sensitivity(u)
    np.testing.assert_allclose(y, g.predict(u), rtol=0, atol=1e-12)
    numeric = np.empty_like(jac)
    for k in range(u.size):
        e = np.zeros(u.size)
        e[k] = 1e-5
        numeric[:, k] = (g.predict(u + e) - g.predict(u - e)) / 2e-5
    np.testing.assert_allclose(jac, numeric, rtol=0, atol=1e-7)
    assert np.allclose(np.triu(jac, 1), 0.0)          # causal: no effect before the move


@pytest.mark.parametrize('shape', ['triangular', 'gaussian'])
def test_block_prediction_is_the_full_path_prediction_of_the_held_path(shape: str) -> None:
    """predict_blocks on (v, blocks) = predict / predict_with_sensitivity on the expanded path
    (the Jacobian times the expansion), from a state off steady state, for values in and
    beyond the centres; and it refuses a wrong number of values or non-finite ones."""
    g = GlobalModel(SPEC, memberships=thesis_ch7_memberships(shape))
    g.reset(118.0)
    for u in (121.0, 127.0, 133.0):
        g.step(u)
    blocks = (1, 2, 4, 8, 16, 69)
    expand = np.repeat(np.eye(len(blocks)), blocks, axis=0)
    rng = np.random.default_rng(4)
    for v in [rng.uniform(90.0, 170.0, len(blocks)) for _ in range(20)] + [np.full(6, 110.0)]:
        y, jac = g.predict_with_sensitivity(expand @ v)
        yb, jb = g.predict_blocks(v, blocks)
        np.testing.assert_allclose(yb, y, rtol=0, atol=1e-10)
        np.testing.assert_allclose(jb, jac @ expand, rtol=0, atol=1e-10)
    with pytest.raises(MultimodelError, match='6 finite block values'):
        g.predict_blocks(np.full(5, 120.0), blocks)
    with pytest.raises(MultimodelError, match='6 finite block values'):
        g.predict_blocks(np.r_[np.full(5, 120.0), np.nan], blocks)
