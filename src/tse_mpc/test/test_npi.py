"""n-PI (eq. 7.6-7.8): fusion, anti-windup, limits, bumpless transfer, bad input."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tse_mpc.multimodel import PiTuning, thesis_ch7_spec
from tse_mpc.npi_control import (
    ControllerInputError, NpiSettings, SpeedLimits, check_weights, npi_from_spec, single_pi)

SPEC = thesis_ch7_spec()
WIDE = SpeedLimits(u_min_rpm=-1e9, u_max_rpm=1e9, rate_rpm_s=1e9)


def _run(ctrl, r, y, h, u0=130.0):
    ctrl.initialise(u0)
    return np.array([ctrl.step(rk, yk, hk) for rk, yk, hk in zip(r, y, h)])


@pytest.mark.parametrize('i', [0, 1, 2])
def test_fusion_with_one_weight_equal_to_one_is_that_local_pi(i: int) -> None:
    rng = np.random.default_rng(i)
    r = 209.5 + np.repeat(rng.uniform(-1, 1, 10), 10)
    y = 209.5 + rng.normal(0, 0.3, 100)
    h = np.tile(np.eye(3)[i], (100, 1))
    fused = _run(npi_from_spec(SPEC, limits=WIDE), r, y, h)
    local = _run(single_pi(SPEC.regimes[i].pi, limits=WIDE), r, y, np.ones((100, 1)))
    np.testing.assert_allclose(fused, local, rtol=0, atol=1e-9)


def test_velocity_form_matches_eq_7_6_by_hand() -> None:
    """e = 1 degC from k = 0: u(0) = u0 + K_i e (no previous error), then + K_c ts/tau e."""
    t = PiTuning(kc=11.68, tau_i_s=46.68)
    pi = single_pi(t, limits=WIDE, ts_s=4.0)
    u = _run(pi, [210.5] * 4, [209.5] * 4, [[1.0]] * 4)
    ki = 11.68 * 4.0 / 46.68
    np.testing.assert_allclose(u, 130.0 + ki * np.arange(1, 5), atol=1e-12)
    pi.initialise(130.0)
    pi.track(130.0, 209.5, 209.5)                  # previous error 0 -> P kick on the step
    assert pi.step(210.5, 209.5, [1.0]) == pytest.approx(130.0 + 11.68 + ki)


def test_constant_weights_fuse_to_the_weighted_gains() -> None:
    """Eq. 7.8 is linear: fixed h gives one PI with K_c = sum h K_c,i, K_i = sum h K_i,i."""
    h = np.array([0.2, 0.5, 0.3])
    s = NpiSettings.from_spec(SPEC, limits=WIDE)
    kc, ki = float(h @ s.kc), float(h @ s.ki)
    rng = np.random.default_rng(5)
    y = 209.0 + rng.normal(0, 0.5, 60)
    u = _run(npi_from_spec(SPEC, limits=WIDE), [210.0] * 60, y, [h] * 60)
    e = 210.0 - y
    expected = 130.0 + np.cumsum(kc * np.diff(e, prepend=e[0]) + ki * e)
    np.testing.assert_allclose(u, expected, atol=1e-9)


def test_anti_windup_leaves_the_bound_at_once() -> None:
    lim = SpeedLimits(95.0, 165.0, 5.0)
    pi = npi_from_spec(SPEC, limits=lim)
    h = [0.0, 0.0, 1.0]
    u = _run(pi, [215.0] * 100, [209.0] * 100, [h] * 100, u0=150.0)
    assert u[-1] == 165.0 and np.all(u <= 165.0)
    # error changes sign: the velocity form moves down on the first sample
    u_next = pi.step(209.0, 209.5, h)
    kc, ki = SPEC.regimes[2].pi.kc, SPEC.regimes[2].pi.kc * 4.0 / SPEC.regimes[2].pi.tau_i_s
    raw = 165.0 + kc * (-0.5 - 6.0) + ki * (-0.5)
    assert pi.last is not None and pi.last.fused_increment == pytest.approx(raw - 165.0)
    assert u_next == pytest.approx(max(raw, 165.0 - 5.0 * 4.0))   # only the rate limit


def test_rate_limit_clips_each_move() -> None:
    pi = npi_from_spec(SPEC, limits=SpeedLimits(95.0, 165.0, 1.0))
    u = _run(pi, [215.0] * 5, [209.0] * 5, [[0, 1, 0]] * 5)   # K_i e = 6 rpm > 4 rpm
    np.testing.assert_allclose(np.diff(np.r_[130.0, u]), 4.0)   # 1 rpm/s x 4 s
    assert pi.last.limited and pi.last.fused_increment > 4.0


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), u0=st.floats(60.0, 200.0),
       rate=st.floats(0.1, 10.0), shape_b=st.floats(0.0, 1.0))
def test_commands_stay_within_bounds_and_rates(seed: int, u0: float, rate: float,
                                               shape_b: float) -> None:
    """Whatever the errors and weights, |du| <= rate t_s; inside the bounds once reached."""
    rng = np.random.default_rng(seed)
    lim = SpeedLimits(95.0, 165.0, rate)
    pi = npi_from_spec(SPEC, limits=lim, setpoint_weight=shape_b)
    pi.initialise(u0)
    u_prev, inside = u0, 95.0 <= u0 <= 165.0
    for _ in range(80):
        h = rng.dirichlet(np.ones(3))
        u = pi.step(209.0 + rng.normal(0, 5), 209.0 + rng.normal(0, 5), h)
        assert abs(u - u_prev) <= rate * 4.0 + 1e-9
        inside = inside or 95.0 <= u <= 165.0
        if inside:
            assert 95.0 - 1e-9 <= u <= 165.0 + 1e-9
        else:   # started outside: moves back at the full rate
            assert abs(u - u_prev) == pytest.approx(rate * 4.0)
        u_prev = u


def test_manual_to_auto_is_bumpless() -> None:
    """After tracking in manual the first automatic move has no proportional kick."""
    pi = npi_from_spec(SPEC, limits=WIDE)
    pi.initialise(120.0)
    pi.set_auto(False)
    with pytest.raises(RuntimeError, match='manual'):
        pi.step(210.0, 209.0, [1, 0, 0])
    for u_manual in (121.0, 123.0, 126.0):
        pi.track(u_manual, 210.0, 209.0)
    pi.set_auto(True)
    u = pi.step(210.0, 209.0, [1, 0, 0])
    ki = SPEC.regimes[0].pi.kc * 4.0 / SPEC.regimes[0].pi.tau_i_s
    assert u == pytest.approx(126.0 + ki * 1.0)


def test_setpoint_weight_zero_removes_the_setpoint_kick() -> None:
    pi = npi_from_spec(SPEC, limits=WIDE, setpoint_weight=0.0)
    u = _run(pi, [209.5, 210.5], [209.5, 209.5], [[0, 1, 0]] * 2)
    ki = SPEC.regimes[1].pi.kc * 4.0 / SPEC.regimes[1].pi.tau_i_s
    np.testing.assert_allclose(u, [130.0, 130.0 + ki])


def test_hold_restarts_the_proportional_term() -> None:
    pi = npi_from_spec(SPEC, limits=WIDE)
    pi.initialise(130.0)
    pi.step(209.5, 209.5, [0, 1, 0])
    pi.hold()                                   # e.g. 10 s of stale T_m
    u = pi.step(209.5, 209.0, [0, 1, 0])        # fresh sample 0.5 degC low
    ki = SPEC.regimes[1].pi.kc * 4.0 / SPEC.regimes[1].pi.tau_i_s
    assert u == pytest.approx(130.0 + ki * 0.5)


@pytest.mark.parametrize('args, match', [
    ((float('nan'), 209.0, [0, 1, 0]), 'setpoint must be finite'),
    ((209.0, float('inf'), [0, 1, 0]), 'measurement must be finite'),
    ((209.0, 209.0, [0.5, 0.2, 0.0]), 'sum to 1'),
    ((209.0, 209.0, [1.0, 0.0]), 'expected 3 entries'),
    ((209.0, 209.0, [np.nan, 1.0, 0.0]), 'weights must be finite'),
])
def test_bad_inputs_are_rejected_and_do_not_move(args, match: str) -> None:
    pi = npi_from_spec(SPEC)
    pi.initialise(130.0)
    with pytest.raises(ControllerInputError, match=match):
        pi.step(*args)
    assert pi.command == 130.0


def test_step_before_initialise_is_an_error() -> None:
    with pytest.raises(ControllerInputError, match='initialise'):
        npi_from_spec(SPEC).step(209.0, 209.0, [0, 1, 0])


@pytest.mark.parametrize('kwargs, match', [
    ({'u_min_rpm': 170.0}, 'must be < u_max_rpm'), ({'rate_rpm_s': 0.0}, 'rate_rpm_s'),
    ({'u_max_rpm': float('nan')}, 'u_max_rpm must be finite')])
def test_bad_limits_name_the_field(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SpeedLimits(**kwargs)


@pytest.mark.parametrize('kwargs, match', [
    ({'ts_s': 0.0}, 'ts_s'), ({'setpoint_weight': 1.5}, 'setpoint_weight'),
    ({'tunings': ()}, 'tunings')])
def test_bad_settings_name_the_field(kwargs: dict, match: str) -> None:
    base = {'tunings': tuple(r.pi for r in SPEC.regimes)}
    base.update(kwargs)
    with pytest.raises(ValueError, match=match):
        NpiSettings(**base)


def test_check_weights_renormalises_tiny_rounding() -> None:
    np.testing.assert_allclose(check_weights([0.3333333, 0.3333333, 0.3333334], 3).sum(), 1.0)
