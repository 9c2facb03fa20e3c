"""n-MPC: fusion against the MPC core, the QP against its closed form, safety, limits."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tse_mpc.control_move import Level, Mode
from tse_mpc.estimator import EstimatorSettings
from tse_mpc.limits import InputLimits
from tse_mpc.measurement_guard import GuardSettings
from tse_mpc.model_file import model_from_dict
from tse_mpc.mpc_core import MpcController, MpcSettings
from tse_mpc.multimodel import GlobalModel, local_tse_model, thesis_ch7_spec
from tse_mpc.nmpc_control import (
    VARIANTS, LocalPredictor, MovePlanner, MultimodelMpc, NmpcSettings, linear_mpc)
from tse_mpc.npi_control import ControllerInputError, SpeedLimits

SPEC = thesis_ch7_spec()
LOCAL_VARIANTS = ('fused', 'blended')     # the variants that predict with local models
# the global variant as graph closed_loop_nmpc_global runs it
GLOBAL = dict(variant='global', horizon=100, control_horizon=6, move_weight=0.3,
              disturbance_noise_ratio=0.2)


def _core(i: int, move_weight: float, limits: SpeedLimits) -> MpcController:
    return MpcController(
        model_from_dict(local_tse_model(SPEC.regimes[i], with_noise=False)),
        MpcSettings(ts=4.0, prediction_horizon=10, control_horizon=1, output_weights=(1.0,),
                    move_weights=(move_weight ** 2,),
                    limits=InputLimits((limits.u_min_rpm,), (limits.u_max_rpm,),
                                       (limits.rate_rpm_s,)),
                    reference_time_constant_s=(0.0,), estimator=EstimatorSettings(),
                    guard=GuardSettings((100.0,), (350.0,), 10.0)))


@pytest.mark.parametrize('variant', LOCAL_VARIANTS)
@pytest.mark.parametrize('i', [0, 1, 2])
@pytest.mark.parametrize('move_weight, rate', [(1.0, 5.0), (0.02, 1.0)])  # 2nd: rate-limited
def test_one_hot_weights_equal_the_mpc_core_on_that_local_model(
        variant: str, i: int, move_weight: float, rate: float) -> None:
    """With h_i = 1 (and no input weight) the n-MPC is the project's linear MPC core."""
    limits = SpeedLimits(95.0, 165.0, rate)
    core = _core(i, move_weight, limits)
    mine = MultimodelMpc(SPEC, NmpcSettings(variant=variant, input_weight=0.0,
                                            move_weight=move_weight, limits=limits))
    rng = np.random.default_rng(10 + i)
    y, u = SPEC.regimes[i].model.centre_output, SPEC.regimes[i].model.centre_input + 2.0
    core.set_setpoint([y + 1.5])
    core.step(np.array([y]), 0.0, np.array([u]))
    assert core.set_auto(True, np.array([u]))[0]
    mine.initialise(y, u)
    h = np.eye(3)[i]
    sp = SPEC.regimes[i].model.centre_output + 1.5
    u_prev, limited = u, 0
    for k in range(1, 40):
        y = SPEC.regimes[i].model.centre_output + 0.5 * rng.standard_normal()
        a = core.step(np.array([y]), 4.0 * k)
        b = mine.step(y, sp, h, 4.0 * k)
        assert b.status == 'ok' and b.send and b.mode is Mode.AUTO
        np.testing.assert_allclose(b.commands, a.commands, rtol=0, atol=1e-6)
        limited += abs(abs(b.commands[0] - u_prev) - rate * 4.0) < 1e-9
        u_prev = b.commands[0]
    assert (limited > 0) == (move_weight < 0.1)


def test_planner_matches_the_closed_form_m1() -> None:
    """M = 1: du = S'(r - f) / (S'S + w_du^2 + P w_u^2 ...) clipped to the move interval."""
    s = NmpcSettings(input_weight=0.01)
    lp = LocalPredictor(SPEC.regimes[1], s)
    lp.initialise(209.2, 128.0)
    free = lp.free_response(128.0)
    S = lp.dynamic_matrix[:, 0]
    r, u_prev, u_t = 210.0, 128.0, 130.0
    wu2 = 0.01 ** 2
    du = (S @ (r - free) - 10 * wu2 * (u_prev - u_t)) / (S @ S + 1.0 + 10 * wu2)
    got = MovePlanner(s).solve(free, lp.dynamic_matrix, r, u_prev, u_t)
    assert got is not None and got[0] == pytest.approx(du, abs=1e-8)
    tight = NmpcSettings(limits=SpeedLimits(95.0, 165.0, 0.01))      # 0.04 rpm per sample
    got = MovePlanner(tight).solve(free, lp.dynamic_matrix, r, u_prev, u_t)
    assert got is not None and got[0] == pytest.approx(min(du, 0.04), abs=1e-9)


@pytest.mark.parametrize('m', [2, 3, 5])
def test_planner_with_several_moves_matches_the_unconstrained_least_squares(m) -> None:
    """M > 1: with no bound active the QP's moves are -H^-1 g of the same cost, built here
    densely (the Hessian once reached OSQP in row order instead of CSC column order)."""
    s = NmpcSettings(control_horizon=m, input_weight=0.01, move_weight=0.5,
                     limits=SpeedLimits(50.0, 250.0, 100.0))
    lp = LocalPredictor(SPEC.regimes[1], s)
    lp.initialise(209.2, 128.0)
    free = lp.free_response(128.0)
    theta = lp.dynamic_matrix
    r, u_prev, u_t = 209.8, 128.0, 130.0
    p = s.horizon
    cum = np.tril(np.ones((m, m)))
    t = np.vstack([cum, np.tile(cum[-1], (p - m, 1))])
    hess = theta.T @ theta + 0.25 * np.eye(m) + 1e-4 * t.T @ t
    grad = -theta.T @ (r - free) + 1e-4 * t.T @ np.full(p, u_prev - u_t)
    expected = -np.linalg.solve(hess, grad)
    assert np.max(np.abs(np.cumsum(expected))) < 40.0 and np.max(np.abs(expected)) < 400.0
    got = MovePlanner(s).solve(free, theta, r, u_prev, u_t)
    assert got is not None
    np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6)


def test_step_response_is_the_local_model() -> None:
    lp = LocalPredictor(SPEC.regimes[0], NmpcSettings(horizon=10))
    m = SPEC.regimes[0].model
    j = np.arange(1, 11)
    np.testing.assert_allclose(lp.step_response, m.gain * (1 - m.pole ** j), rtol=1e-12)


def test_fused_move_is_the_weighted_local_moves() -> None:
    c = MultimodelMpc(SPEC, NmpcSettings(variant='fused'))
    c.initialise(209.3, 121.0)
    h = np.array([0.45, 0.55, 0.0])
    move = c.step(209.3, 209.8, h, 4.0)
    local = np.array(c.last_local_moves)
    assert move.commands[0] == pytest.approx(121.0 + h @ local, abs=1e-12)
    assert local[0] != pytest.approx(local[1])        # the regimes really differ


@pytest.mark.parametrize('variant', VARIANTS)
def test_offset_free_on_the_global_model_plant(variant: str) -> None:
    """Plant = eq. 7.3 (gain far from every local model between the centres): no offset."""
    plant = GlobalModel(SPEC)
    y = plant.reset(140.0)
    c = MultimodelMpc(SPEC, NmpcSettings(**(GLOBAL if variant == 'global'
                                            else {'variant': variant})))
    c.initialise(y, 140.0)
    from tse_mpc.memberships import thesis_ch7_memberships
    mem = thesis_ch7_memberships()
    u = 140.0
    for k in range(600):
        u = c.step(y, 210.8, mem.weights(u), 4.0 * k).commands[0]
        y = plant.step(u)
    assert y == pytest.approx(210.8, abs=2e-3)
    assert u == pytest.approx(plant_speed_for(210.8), abs=0.2)


def plant_speed_for(tm: float) -> float:
    g = GlobalModel(SPEC)
    n = np.linspace(95, 165, 70001)
    return float(n[np.argmin(np.abs(g.steady_state(n) - tm))])


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), variant=st.sampled_from(VARIANTS),
       rate=st.floats(0.05, 10.0), mw=st.floats(0.01, 3.0))
def test_commands_stay_within_bounds_and_rates(seed: int, variant: str, rate: float,
                                               mw: float) -> None:
    rng = np.random.default_rng(seed)
    lim = SpeedLimits(95.0, 165.0, rate)
    c = MultimodelMpc(SPEC, NmpcSettings(variant=variant, move_weight=mw, limits=lim))
    u = float(rng.uniform(95.0, 165.0))
    c.initialise(209.0, u)
    for k in range(25):
        h = rng.dirichlet(np.ones(3))
        move = c.step(209.0 + rng.normal(0, 3), 209.0 + rng.normal(0, 3), h, 4.0 * k)
        v = float(move.commands[0])
        assert 95.0 - 1e-9 <= v <= 165.0 + 1e-9
        assert abs(v - u) <= rate * 4.0 + 1e-9
        u = v


def test_stale_measurement_degrades_then_holds() -> None:
    c = MultimodelMpc(SPEC, NmpcSettings(fault_timeout_s=10.0))
    c.initialise(209.5, 130.0)
    h = [0.0, 1.0, 0.0]
    c.step(209.5, 210.5, h, 0.0)
    m = c.step(float('nan'), 210.5, h, 4.0)
    assert m.level is Level.WARN and m.status == 'degraded' and not m.valid_outputs[0]
    assert m.commands[0] > 130.0                      # still acting on the prediction
    m = c.step(float('nan'), 210.5, h, 8.0)
    held = m.commands[0]
    m = c.step(float('nan'), 210.5, h, 16.0)         # invalid for 12 s > 10 s
    assert m.level is Level.ERROR and m.status == 'hold_measurement'
    assert m.commands[0] == held and 'missing/NaN' in m.message
    m = c.step(400.0, 210.5, h, 20.0)                # implausible: still a fault
    assert m.status == 'hold_measurement' and m.commands[0] == held
    m = c.step(209.6, 210.5, h, 24.0)                # valid again: acts
    assert m.status == 'ok' and m.commands[0] != held


@pytest.mark.parametrize('weights', [[0.5, 0.4, 0.0], [np.nan, 1.0, 0.0], [1.0, 0.0]])
def test_invalid_weights_hold_the_command(weights) -> None:
    c = MultimodelMpc(SPEC)
    c.initialise(209.5, 130.0)
    m = c.step(209.5, 211.0, weights, 4.0)
    assert m.status == 'hold_measurement' and m.level is Level.WARN
    assert m.commands[0] == 130.0 and 'invalid weights' in m.message


def test_failed_qp_holds_the_command(monkeypatch) -> None:
    c = MultimodelMpc(SPEC)
    c.initialise(209.5, 130.0)
    monkeypatch.setattr(c.planners[1], 'solve', lambda *a, **k: None)
    m = c.step(209.5, 211.0, [0.0, 1.0, 0.0], 4.0)
    assert m.status == 'hold_solver' and m.level is Level.ERROR
    assert m.commands[0] == 130.0 and 'regime2' in m.message


def test_manual_tracking_then_auto_is_bumpless() -> None:
    c = MultimodelMpc(SPEC)
    c.set_mode(Mode.MANUAL)
    c.initialise(209.5, 128.0)
    with pytest.raises(RuntimeError, match='manual'):
        c.step(209.5, 209.5, [0, 1, 0], 0.0)
    for k, u in enumerate((128.0, 129.0, 131.0, 133.0)):
        m = c.track(209.5, u, [0.0, 1.0, 0.0], 4.0 * k)
        assert not m.send and m.status == 'manual'
    for _ in range(60):    # let the tracked input settle in the estimator
        c.track(209.5 + 0.128 * 3.0, 133.0, [0, 1, 0], 0.0)
    c.set_mode(Mode.AUTO)
    m = c.step(209.5 + 0.128 * 3.0, 209.5 + 0.128 * 3.0, [0.0, 1.0, 0.0], 300.0)
    assert m.commands[0] == pytest.approx(133.0, abs=0.05)   # at rest: no jump


def test_single_regime_is_a_linear_mpc() -> None:
    c = linear_mpc(SPEC, 'regime2')
    assert c.n_regimes == 1 and c.spec.names == ('regime2',)
    c.initialise(209.5, 130.0)
    assert c.step(209.5, 210.0, [1.0], 4.0).status == 'ok'


def test_live_limits_apply_from_the_next_step() -> None:
    c = MultimodelMpc(SPEC, NmpcSettings(move_weight=0.01))
    c.initialise(209.5, 130.0)
    c.set_limits(SpeedLimits(95.0, 131.0, 5.0))
    m = c.step(209.5, 212.0, [0, 1, 0], 4.0)
    assert m.commands[0] == pytest.approx(131.0)


def test_bad_calls_are_rejected() -> None:
    c = MultimodelMpc(SPEC)
    with pytest.raises(ControllerInputError, match='initialise'):
        c.step(209.5, 210.0, [0, 1, 0], 0.0)
    with pytest.raises(ControllerInputError, match='finite'):
        c.initialise(float('nan'), 130.0)
    c.initialise(209.5, 130.0)
    with pytest.raises(ControllerInputError, match='setpoint must be finite'):
        c.step(209.5, float('inf'), [0, 1, 0], 0.0)


@pytest.mark.parametrize('kwargs, match', [
    ({'variant': 'mixed'}, 'variant'), ({'horizon': 0}, 'horizon'),
    ({'control_horizon': 11}, 'control_horizon'), ({'output_weight': 0.0}, 'output_weight'),
    ({'move_weight': -1.0}, 'move_weight'), ({'plausible_range_c': (300.0, 100.0)},
                                            'plausible_range_c'),
    ({'disturbance_noise_ratio': 0.0}, 'disturbance_noise_ratio')])
def test_bad_settings_name_the_field(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        NmpcSettings(**kwargs)


def test_a_step_reports_its_wall_and_its_cpu_time() -> None:
    """Both clocks over the same step: the CPU time is positive and, on one thread, not
    above the wall time beyond the thread clock's resolution; a wait inside the step (a
    sleep, as a step descheduled for a core) shows on the wall clock only."""
    import time
    c = MultimodelMpc(SPEC, NmpcSettings(**GLOBAL))
    c.initialise(209.5, 130.0)
    m = c.step(209.5, 211.0, [0.0, 1.0, 0.0], 4.0)
    assert 0.0 < m.step_cpu_time_s <= m.step_time_s + 1e-3
    real_solve = c.global_planner.solve

    def slow_solve(*a, **k):
        time.sleep(0.05)
        return real_solve(*a, **k)
    c.global_planner.solve = slow_solve
    m = c.step(209.5, 211.0, [0.0, 1.0, 0.0], 8.0)
    assert m.step_time_s >= 0.05 and m.step_cpu_time_s < 0.04, (m.step_time_s,
                                                                 m.step_cpu_time_s)
