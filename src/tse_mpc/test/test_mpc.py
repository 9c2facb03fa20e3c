"""MPC core: QP against independent solutions, offset-free loops, safety and transfer."""
from dataclasses import replace
import itertools

import numpy as np
import pytest

from tse_mpc.control_move import Level, Mode
from tse_mpc.estimator import EstimatorSettings
from tse_mpc.limits import InputLimits
from tse_mpc.lti_model import discretise
from tse_mpc.measurement_guard import GuardSettings
from tse_mpc.model_file import ChannelSpec, load_model_file
from tse_mpc.mpc_core import active_set_qp, MpcController, MpcSettings, polish_qp

SPEC = load_model_file('thesis_ch6')
Y_NOM = SPEC.output_nominal()
U_NOM = SPEC.input_nominal()
RATE = np.array([5.0, 0.1])          # per 1 s sample


@pytest.fixture(scope='module')
def model():
    return discretise(SPEC)


def make(model, **kwargs):
    return MpcController(model, MpcSettings(**kwargs))


class Plant:
    """Discrete plant in model units (own model = known truth) with an output disturbance."""

    def __init__(self, model, u_eng=U_NOM):
        self.m = model
        self.x = model.steady_state(SPEC.inputs_to_model(u_eng))
        self.d = np.zeros(model.n_outputs)

    def y(self):
        return self.m.C @ self.x + Y_NOM + self.d

    def apply(self, u_eng):
        self.x = self.m.A @ self.x + self.m.B @ SPEC.inputs_to_model(u_eng)


def start_auto(ctrl, plant, u_eng=U_NOM, t0=0.0):
    for k in range(3):
        ctrl.step(plant.y(), t0 + k, u_eng)
        plant.apply(u_eng)
    ok, why = ctrl.set_auto(True, u_eng)
    assert ok, why
    return t0 + 3


def run(ctrl, plant, t, n, check=True):
    """n closed-loop samples; asserts the hard limits on every command."""
    moves = []
    prev = ctrl.last_command
    for k in range(n):
        mv = ctrl.step(plant.y(), t + k)
        if check and mv.send:
            assert_within_limits(mv.commands, prev, ctrl.settings.limits)
        prev = mv.commands
        plant.apply(mv.commands)
        moves.append(mv)
    return moves


def assert_within_limits(cmd, prev, limits, tol=1e-9):
    assert np.all(np.isfinite(cmd))
    assert np.all(cmd >= np.asarray(limits.minimum) - tol)
    assert np.all(cmd <= np.asarray(limits.maximum) + tol)
    assert np.all(np.abs(cmd - prev) <= np.asarray(limits.max_rate) * 1.0 + tol)


def independent_prediction(model, x_aug, u_prev, P, M):
    """Free response and dynamic matrix by simulating the augmented model (no matrices
    from the controller): y(k+j) = C x(k+j) + d, u held after M moves."""
    n, nu = model.n_states, model.n_inputs
    x0, d = x_aug[:n], x_aug[n:]

    def sim(moves):
        u = np.tile(u_prev, (P + 1, 1))
        for m in range(M):
            u[m:] += moves[m]
        return (model.simulate(u, x0)[1:] + d).reshape(-1)

    zero = np.zeros((M, nu))
    free = sim(zero)
    cols = []
    for m, i in itertools.product(range(M), range(nu)):
        mv = zero.copy()
        mv[m, i] = 1.0
        cols.append(sim(mv) - free)
    return free, np.column_stack(cols)


def zero_innovation_measurement(ctrl):
    est = ctrl.estimator
    return est.C @ est.x + Y_NOM


@pytest.mark.parametrize('M, tau_ref', [(1, 0.0), (3, 0.0), (1, 20.0)])
def test_unconstrained_move_equals_least_squares(model, M, tau_ref):
    wide = InputLimits((60.0, 0.1), (400.0, 100.0), (50.0, 50.0))
    ctrl = make(model, limits=wide, control_horizon=M,
                reference_time_constant_s=(tau_ref, tau_ref))
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([212.0, 365.0])
    plant.d = np.array([-0.3, 4.0])
    t += len(run(ctrl, plant, t, 8))
    y = zero_innovation_measurement(ctrl)       # posterior = prior: we know the QP's state
    x_aug = ctrl.estimator.x.copy()
    u_prev = SPEC.inputs_to_model(ctrl.last_command)
    mv = ctrl.step(y, t)
    P = ctrl.settings.prediction_horizon
    free, theta = independent_prediction(model, x_aug, u_prev, P, M)
    a = np.exp(-1.0 / tau_ref) if tau_ref else 0.0
    sp = ctrl.setpoint - Y_NOM
    y_dev = y - Y_NOM
    r = np.concatenate([sp - a ** j * (sp - y_dev) for j in range(1, P + 1)])
    wq = np.sqrt(np.tile([3.0, 1.0], P))
    wr = np.sqrt(np.tile([0.01, 0.1], M))
    lhs = np.vstack([wq[:, None] * theta, np.diag(wr)])
    rhs = np.concatenate([wq * (r - free), np.zeros(M * 2)])
    du_ref = np.linalg.lstsq(lhs, rhs, rcond=None)[0].reshape(M, 2)
    planned = np.array([SPEC.inputs_to_model(p) for p in mv.planned_inputs])
    du = np.diff(np.vstack([u_prev, planned]), axis=0)
    assert mv.status == 'ok' and mv.solver_status == 'solved (polished)'
    assert np.all(np.abs(du_ref[0]) > [1.0, 1e-3])              # a real, non-trivial move
    np.testing.assert_allclose(du, du_ref, rtol=1e-4, atol=1e-6 * np.abs(du_ref).max())
    pred_ref = (free + theta @ du_ref.reshape(-1)).reshape(P, 2) + Y_NOM
    np.testing.assert_allclose(mv.predicted_outputs, pred_ref, rtol=0, atol=1e-5)


def _box_qp_by_enumeration(H, f, lo, hi):
    """Exact minimiser of du' H du + f' du on a box by trying every active set."""
    n = len(f)
    best, best_val = None, np.inf
    for pattern in itertools.product((None, 'lo', 'hi'), repeat=n):
        fixed = {i: (lo[i] if p == 'lo' else hi[i]) for i, p in enumerate(pattern) if p}
        free = [i for i in range(n) if i not in fixed]
        x = np.zeros(n)
        for i, v in fixed.items():
            x[i] = v
        if free:
            rhs = -0.5 * f[free] - H[np.ix_(free, list(fixed))] @ x[list(fixed)]
            x[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        if np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12):
            val = x @ H @ x + f @ x
            if val < best_val:
                best, best_val = x, val
    return best


def test_constrained_move_satisfies_kkt_and_matches_enumeration(model):
    ctrl = make(model)
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([212.5, 375.0])
    t += len(run(ctrl, plant, t, 2))
    y = zero_innovation_measurement(ctrl)
    x_aug = ctrl.estimator.x.copy()
    n_prev = ctrl.last_command
    u_prev = SPEC.inputs_to_model(n_prev)
    mv = ctrl.step(y, t)
    P = ctrl.settings.prediction_horizon
    free, theta = independent_prediction(model, x_aug, u_prev, P, 1)
    q = np.tile([3.0, 1.0], P)
    H = theta.T @ (q[:, None] * theta) + np.diag([0.01, 0.1])
    f = -2.0 * theta.T @ (q * (np.tile(ctrl.setpoint - Y_NOM, P) - free))
    # bounds written out independently: |dN| <= 5 rpm through N^1.8, |dF| <= 0.1 kg/h
    n_lo, n_hi = max(110.0, n_prev[0] - 5.0), min(170.0, n_prev[0] + 5.0)
    lo = np.array([n_lo ** 1.8 - n_prev[0] ** 1.8, max(2.0, n_prev[1] - 0.1) - n_prev[1]])
    hi = np.array([n_hi ** 1.8 - n_prev[0] ** 1.8, min(10.0, n_prev[1] + 0.1) - n_prev[1]])
    du = SPEC.inputs_to_model(mv.commands) - u_prev
    grad = 2.0 * H @ du + f
    scale = np.abs(f) + np.abs(2.0 * H @ du)
    at_hi = du >= hi - 1e-7 * (hi - lo)
    at_lo = du <= lo + 1e-7 * (hi - lo)
    assert at_hi[1], 'the feed-rate rate limit should be active for a 25 psi step'
    for i in range(2):
        if at_hi[i]:
            assert grad[i] <= 1e-6 * scale[i]
        elif at_lo[i]:
            assert grad[i] >= -1e-6 * scale[i]
        else:
            assert abs(grad[i]) <= 1e-5 * scale[i]
    np.testing.assert_allclose(du, _box_qp_by_enumeration(H, f, lo, hi), rtol=1e-5,
                               atol=1e-9)


def test_screw_rate_limit_maps_exactly_through_the_transform(model):
    """A large T_m step saturates |dN| at exactly 5 rpm although R weighs u1 = N^1.8."""
    ctrl = make(model, move_weights=(1e-9, 0.1))
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([216.0, 350.0])
    moves = run(ctrl, plant, t, 3)
    np.testing.assert_allclose([m.commands[0] for m in moves], [145.0, 150.0, 155.0],
                               rtol=0, atol=1e-6)
    assert not any(m.clamped for m in moves)   # the QP itself met the limit


def test_planned_moves_respect_rate_limits_in_rpm(model):
    """M = 5: later moves are bounded conservatively, so the plan never exceeds 5 rpm/s."""
    ctrl = make(model, control_horizon=5, move_weights=(1e-9, 0.1))
    plant = Plant(model, np.array([168.0, 6.0]))
    t = start_auto(ctrl, plant, np.array([168.0, 6.0]))
    ctrl.set_setpoint([200.0, 340.0])
    tol = np.array([1e-3, 1e-4])   # planned (not applied) moves: solver tolerance
    for mv in run(ctrl, plant, t, 20):
        plan = mv.planned_inputs
        assert np.all(np.abs(np.diff(plan, axis=0)) <= RATE + tol)
        assert np.all(plan >= np.array([110.0, 2.0]) - tol)
        assert np.all(plan <= np.array([170.0, 10.0]) + tol)


def test_offset_free_under_constant_output_disturbance(model):
    ctrl = make(model)
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    t += len(run(ctrl, plant, t, 20))
    plant.d = np.array([-0.7, 12.0])
    run(ctrl, plant, t, 1200)
    np.testing.assert_allclose(plant.y(), Y_NOM, atol=2e-3)


def test_setpoint_filter_shapes_a_setpoint_change_and_not_a_disturbance(model):
    """A 1 degC step of the T_m set-point is approached as sp + a^k (w0 - sp), a =
    exp(-ts/tau); an output disturbance with the set-point unchanged gets the same moves as
    without the filter; in MANUAL the filtered set-point follows the measured T_m."""
    tau = 120.0
    a = np.exp(-1.0 / tau)
    filt, plain = make(model, setpoint_time_constant_s=(tau, 0.0)), make(model)
    plants = [Plant(model), Plant(model)]
    t = [start_auto(c, p) for c, p in zip((filt, plain), plants)]
    np.testing.assert_array_equal(filt.active_setpoint, Y_NOM)   # MANUAL: measured = nominal
    # a disturbance alone: every move as without the filter
    for p in plants:
        p.d = np.array([-0.7, 12.0])
    m_f = run(filt, plants[0], t[0], 60)
    m_p = run(plain, plants[1], t[1], 60)
    np.testing.assert_allclose([m.commands for m in m_f], [m.commands for m in m_p],
                               rtol=0, atol=1e-9)
    # a set-point change: the filtered set-point, and a slower first move than without it
    sp = Y_NOM + np.array([1.0, 0.0])
    for c in (filt, plain):
        c.set_setpoint(sp)
    k0 = t[0] + 60
    first_f = filt.step(plants[0].y(), k0).commands - m_f[-1].commands
    first_p = plain.step(plants[1].y(), k0).commands - m_p[-1].commands
    np.testing.assert_allclose(filt.active_setpoint, [sp[0] - a, sp[1]], atol=1e-12)
    assert 0.0 < first_f[0] < first_p[0]
    for k in range(1, 120):
        filt.step(plants[0].y(), k0 + k)
    np.testing.assert_allclose(filt.active_setpoint[0], sp[0] - a ** 120, atol=1e-9)
    # MANUAL: the filtered T_m set-point is the measured T_m, so AUTO starts from it
    filt.set_auto(False)
    y = plants[0].y() + np.array([2.5, 0.0])
    filt.step(y, k0 + 200, U_NOM)
    np.testing.assert_allclose(filt.active_setpoint, [y[0], sp[1]], atol=1e-12)
    assert plain.active_setpoint.tolist() == sp.tolist()          # no filter: the set-point


def _mismatched_plant_spec():
    """g11 gain +20 %, g22 gain -20 %, plus the N -> P_m path (eq. 6.6) linearised into u1:
    du2/du1 = -(1/9) N^-2 at 140 rpm."""
    k21 = -(1.0 / 9.0) / 140.0 ** 2
    chans = []
    for ch in SPEC.channels:
        factor = {'melt_temperature<-screw_speed': 1.2, 'melt_pressure<-feed_rate': 0.8}
        chans.append(replace(ch, num=tuple(c * factor.get(ch.label, 1.0) for c in ch.num)))
    chans.append(ChannelSpec('melt_pressure', 'screw_speed', 'continuous',
                             tuple(c * k21 for c in (-89.23, -191.3, 2.259)),
                             (1.0, 0.4518, 0.05643, 0.002522)))
    return replace(SPEC, name='mismatch', channels=tuple(chans))


def test_offset_free_under_model_mismatch(model):
    plant_model = discretise(_mismatched_plant_spec())
    assert plant_model.dc_gain()[1, 0] < 0       # the N -> P_m path the MPC model lacks
    ctrl = make(model)
    plant = Plant(plant_model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([212.0, 370.0])
    t += len(run(ctrl, plant, t, 1200))
    plant.d = np.array([-0.5, 8.0])
    run(ctrl, plant, t, 1200)
    np.testing.assert_allclose(plant.y(), [212.0, 370.0], atol=5e-3)


def test_bumpless_manual_to_auto(model):
    u_manual = np.array([150.0, 7.0])
    plant = Plant(model, u_manual)
    ctrl = make(model)
    for k in range(5):
        mv = ctrl.step(plant.y(), k, u_manual)
        assert mv.mode is Mode.MANUAL and not mv.send and mv.status == 'manual'
        np.testing.assert_array_equal(mv.commands, u_manual)
        plant.apply(u_manual)
    ctrl.set_setpoint(plant.y())
    assert ctrl.set_auto(True) == (True, '')
    first = ctrl.step(plant.y(), 5)
    assert first.send and first.mode is Mode.AUTO
    np.testing.assert_allclose(first.commands, u_manual, rtol=0, atol=1e-6)


def test_first_auto_move_is_rate_limited_from_the_manual_input(model):
    u_manual = np.array([150.0, 7.0])
    plant = Plant(model, u_manual)
    ctrl = make(model)
    t = start_auto(ctrl, plant, u_manual)
    ctrl.set_setpoint([218.0, 420.0])
    first = ctrl.step(plant.y(), t)
    assert np.all(np.abs(first.commands - u_manual) <= RATE + 1e-9)


def test_auto_is_refused_with_a_reason(model):
    ctrl = make(model)
    assert ctrl.set_auto(True) == (False, 'no valid measured inputs yet')
    ctrl.step(np.array([np.nan, 350.0]), 0.0, U_NOM)
    ok, why = ctrl.set_auto(True)
    assert not ok and 'estimator not initialised' in why
    ctrl.step(Y_NOM, 1.0, np.array([105.0, 6.0]))
    ok, why = ctrl.set_auto(True)
    assert not ok and "outside the bounds for ['screw_speed']" in why
    assert ctrl.mode is Mode.MANUAL


def test_nan_then_timeout_holds_with_error_and_resumes_bumplessly(model):
    ctrl = make(model, guard=GuardSettings(fault_timeout_s=5.0))
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([212.0, 365.0])
    t += len(run(ctrl, plant, t, 30))
    prev = ctrl.last_command
    statuses = []
    for k in range(12):
        y = plant.y()
        y[1] = np.nan
        mv = ctrl.step(y, t + k)
        assert_within_limits(mv.commands, prev, ctrl.settings.limits)
        statuses.append((mv.status, mv.level))
        if mv.status == 'hold_measurement':
            np.testing.assert_array_equal(mv.commands, prev)
            assert 'melt_pressure missing/NaN for' in mv.message
        prev = mv.commands
        plant.apply(mv.commands)
    assert statuses[:6] == [('degraded', Level.WARN)] * 6        # within the 5 s timeout
    assert statuses[6:] == [('hold_measurement', Level.ERROR)] * 6
    t += 12
    resumed = ctrl.step(plant.y(), t)
    assert resumed.status == 'ok' and resumed.level is Level.OK
    assert_within_limits(resumed.commands, prev, ctrl.settings.limits)


def test_implausible_value_is_a_fault_too(model):
    ctrl = make(model, guard=GuardSettings(fault_timeout_s=2.0))
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    levels = []
    for k in range(5):
        y = plant.y()
        y[0] = 5000.0
        mv = ctrl.step(y, t + k)
        levels.append(mv.level)
        plant.apply(mv.commands)
    assert levels == [Level.WARN] * 3 + [Level.ERROR] * 2
    assert 'outside [100, 350]' in mv.message


def test_failed_solve_holds_the_last_move(model):
    ctrl = make(model, solver_time_limit_s=1e-9)
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([212.0, 370.0])
    mv = ctrl.step(plant.y(), t)
    assert mv.status == 'hold_solver' and mv.level is Level.ERROR
    assert mv.solver_status == 'run time limit reached'
    assert 'QP failed (run time limit reached): holding inputs' in mv.message
    np.testing.assert_array_equal(mv.commands, U_NOM)


def test_iteration_limit_is_rescued_only_by_a_certified_polish(model):
    """After 10 ADMM iterations the polished point passes the KKT check and equals the
    fully converged move; the status says so."""
    moves = []
    for kwargs in (dict(solver_max_iter=10), dict(solver_eps=1e-9)):
        ctrl = make(model, **kwargs)
        plant = Plant(model)
        t = start_auto(ctrl, plant)
        ctrl.set_setpoint([212.0, 370.0])
        moves.append(ctrl.step(plant.y(), t))
    assert moves[0].solver_status == 'maximum iterations reached (polished)'
    assert moves[0].status == 'ok'
    np.testing.assert_allclose(moves[0].commands, moves[1].commands, rtol=1e-9)


def test_soft_output_bound_is_respected_and_never_infeasible(model):
    ctrl = make(model, output_max=(np.inf, 360.0), soft_linear_weight=1e5)
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([211.0, 370.0])
    moves = run(ctrl, plant, t, 400)
    assert plant.y()[1] <= 360.0 + 0.05
    assert all(m.status == 'ok' for m in moves)
    # a bound the plant is already far beyond (and cannot leave within the dead time):
    # the slack keeps the QP feasible, the limits hold
    hard = make(model, output_max=(np.inf, 300.0))
    plant = Plant(model)
    t = start_auto(hard, plant)
    moves = run(hard, plant, t, 5)
    assert all(m.status == 'ok' for m in moves)


def test_reset_reinitialises_without_a_bump(model):
    ctrl = make(model)
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([211.5, 355.0])
    t += len(run(ctrl, plant, t, 40))
    prev = ctrl.last_command
    ctrl.reset()
    assert not ctrl.estimator.initialised
    mv = ctrl.step(plant.y(), t)
    assert ctrl.estimator.initialised and mv.send
    np.testing.assert_allclose(ctrl.estimator.innovation, 0.0, atol=1e-9)
    assert_within_limits(mv.commands, prev, ctrl.settings.limits)


def test_update_settings_keeps_auto_and_continuity(model):
    ctrl = make(model)
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([211.5, 360.0])
    t += len(run(ctrl, plant, t, 10))
    prev = ctrl.last_command
    ctrl.update_settings(replace(ctrl.settings, output_weights=(5.0, 1.0),
                                 estimator=EstimatorSettings(0.5)))
    assert ctrl.mode is Mode.AUTO and ctrl.estimator.initialised
    mv = ctrl.step(plant.y(), t)
    assert_within_limits(mv.commands, prev, ctrl.settings.limits)
    assert ctrl.settings.output_weights == (5.0, 1.0)


def test_tightened_bounds_are_accepted_and_the_command_returns_at_the_rate_limit(model):
    """Issue 13: a live tightening below the AUTO command is accepted (never 'switch to
    MANUAL first'); the command walks back inside at the rate limit, then the QP resumes."""
    ctrl = make(model)
    plant = Plant(model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([212.0, 350.0])
    t += len(run(ctrl, plant, t, 20))
    prev = ctrl.last_command
    assert prev[0] > 141.0
    narrow = replace(ctrl.settings, limits=InputLimits((110.0, 2.0), (125.0, 10.0), (5.0, 0.1)))
    ctrl.set_setpoint([230.0, 350.0])     # pulls N up: the bound must win
    ctrl.update_settings(narrow)
    assert ctrl.mode is Mode.AUTO
    statuses = []
    for _ in range(15):
        mv = ctrl.step(plant.y(), t)
        plant.apply(mv.commands)
        t += 1.0
        assert abs(mv.commands[0] - prev[0]) <= 5.0 + 1e-9, 'rate limit while returning'
        assert abs(mv.commands[1] - prev[1]) <= 0.1 + 1e-9
        statuses.append(mv.status)
        prev = mv.commands
    assert statuses[0] == 'returning' and 'returning' not in statuses[-3:]
    assert prev[0] <= 125.0 + 1e-9


def test_manual_mode_reports_free_prediction_and_does_not_send(model):
    ctrl = make(model)
    mv = ctrl.step(Y_NOM, 0.0, U_NOM)
    assert not mv.send and mv.solver_status == 'none'
    assert mv.predicted_outputs.shape == (70, 2)
    np.testing.assert_allclose(mv.predicted_outputs, np.tile(Y_NOM, (70, 1)), atol=1e-9)


@pytest.mark.parametrize('seed', range(5))
def test_polish_qp_matches_enumeration_on_random_box_qps(seed):
    rng = np.random.default_rng(seed)
    n = 3
    L = rng.normal(size=(n, n))
    H = L @ L.T + 0.1 * np.eye(n)
    f = rng.normal(size=n) * 3
    lo, hi = -rng.uniform(0.1, 1, n), rng.uniform(0.1, 1, n)
    exact = _box_qp_by_enumeration(H, f, lo, hi)
    # duals from the exact point: box row i has y_i = -(2 H x + f)_i at an active bound
    grad = 2 * H @ exact + f
    active = (np.isclose(exact, lo) | np.isclose(exact, hi))
    y = np.where(active, -grad, 0.0)
    x_rough = exact + rng.normal(size=n) * 1e-4
    x, ok = polish_qp(2 * H, f, np.eye(n), lo, hi, x_rough, y)
    assert ok
    np.testing.assert_allclose(x, exact, atol=1e-12)
    # a wrong active-set guess is not certified
    _, ok_wrong = polish_qp(2 * H, f, np.eye(n), lo, hi, x_rough, -y + 1.0)
    assert not ok_wrong or np.allclose(_, exact)


def _qp_by_enumeration(P, q, A, l, u):
    """Exact minimiser of 1/2 x'Px + q'x on l <= Ax <= u by trying every active set."""
    n, m = P.shape[0], A.shape[0]
    best, best_val = None, np.inf
    for k in range(n + 1):
        for rows in itertools.combinations(range(m), k):
            for sides in itertools.product((l, u), repeat=k):
                b = np.array([side[r] for side, r in zip(sides, rows)])
                aa = A[list(rows)]
                kkt = np.block([[P, aa.T], [aa, np.zeros((k, k))]])
                try:
                    x = np.linalg.solve(kkt, np.r_[-q, b])[:n]
                except np.linalg.LinAlgError:
                    continue
                ax = A @ x
                if np.all(ax >= l - 1e-9) and np.all(ax <= u + 1e-9):
                    val = 0.5 * x @ P @ x + q @ x
                    if val < best_val:
                        best, best_val = x, val
    return best


@pytest.mark.parametrize('seed', range(6))
def test_active_set_qp_matches_enumeration_on_random_qps(seed):
    rng = np.random.default_rng(100 + seed)
    n, m = 3, 7
    L = rng.normal(size=(n, n))
    P = L @ L.T + 0.05 * np.eye(n)
    q = rng.normal(size=n) * 4
    A = rng.normal(size=(m, n))
    l, u = -rng.uniform(0.2, 1.0, m), rng.uniform(0.2, 1.0, m)
    l[rng.random(m) < 0.3] = -np.inf                                  # one-sided rows
    x, ok = active_set_qp(P, q, A, l, u, np.zeros(n))                 # 0 is feasible
    assert ok
    np.testing.assert_allclose(x, _qp_by_enumeration(P, q, A, l, u), atol=1e-9)
    # polish_qp with a useless guess falls back to it
    x2, ok2 = polish_qp(P, q, A, l, u, np.ones(n) * 5, np.zeros(m), x_feasible=np.zeros(n))
    assert ok2
    np.testing.assert_allclose(x2, x, atol=1e-12)


def test_polish_qp_handles_a_degenerate_active_set():
    """min (x - 2)^2 s.t. x <= 1 written three times: rank-deficient active rows."""
    P, q = np.array([[2.0]]), np.array([-4.0])
    A = np.ones((3, 1))
    x, ok = polish_qp(P, q, A, np.full(3, -np.inf), np.ones(3), np.array([0.99]),
                      np.array([0.7, 0.7, 0.6]))
    assert ok and x[0] == pytest.approx(1.0, abs=1e-14)


@pytest.mark.parametrize('kwargs, match', [
    (dict(prediction_horizon=0), 'prediction_horizon: must be an integer >= 1'),
    (dict(control_horizon=80), 'control_horizon: must not exceed'),
    (dict(output_weights=(-1.0, 1.0)), 'output_weights: must be >= 0'),
    (dict(move_weights=(0.0, 0.1)), r'move_weights: must be > 0'),
    (dict(output_min=(200.0, 400.0), output_max=(220.0, 300.0)), 'need output_min < output_max'),
    (dict(reference_time_constant_s=(-1.0, 0.0)), 'reference_time_constant_s: must be >= 0'),
    (dict(setpoint_time_constant_s=(0.0, -5.0)), 'setpoint_time_constant_s: must be >= 0'),
    (dict(setpoint_time_constant_s=(0.0, float('nan'))), 'setpoint_time_constant_s: expected'),
    (dict(ts=0.0), 'ts: must be a positive number'),
    (dict(move_weights=(0.01, float('nan'))), 'move_weights: expected finite numbers'),
])
def test_settings_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MpcSettings(**kwargs)


def test_setpoint_filter_default_fits_any_number_of_outputs(model):
    """The empty default means no filter on a 2x2 and on a single-output controller; a
    filter with the wrong number of entries is refused naming it."""
    assert MpcSettings().setpoint_time_constant_s == ()
    np.testing.assert_array_equal(make(model).active_setpoint, Y_NOM)
    with pytest.raises(ValueError, match='setpoint_time_constant_s: 1 entries for a model '
                                         'with 2'):
        make(model, setpoint_time_constant_s=(60.0,))


def test_settings_checked_against_the_model(model):
    with pytest.raises(ValueError, match='output_weights: 3 entries for a model with 2'):
        make(model, output_weights=(1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match='model: sampled at 1.0 s but settings.ts is 2.0 s'):
        make(model, ts=2.0)
    ctrl = make(model)
    with pytest.raises(ValueError, match='measurement: expected 2 values'):
        ctrl.step(np.zeros(3), 0.0)
    with pytest.raises(ValueError, match='setpoint: .* plausibility band'):
        ctrl.set_setpoint([211.0, np.nan])


def test_steps_closer_than_ts_move_by_the_time_that_passed(model):
    """A starved node's timer firing twice in a row (sim time 0.1 s apart): the second
    command is within rate x 0.1 s of the first, so the drive never receives two full rate
    steps at once; at a normal spacing the move is again worth the whole sample."""
    plant = Plant(model)
    ctrl = make(model)
    t = start_auto(ctrl, plant)
    ctrl.set_setpoint([220.0, 420.0])           # far away: every move wants the full rate
    first = ctrl.step(plant.y(), t)
    second = ctrl.step(plant.y(), t + 0.1)
    assert np.all(np.abs(second.commands - first.commands) <= RATE * 0.1 + 1e-9)
    assert abs(second.commands[0] - first.commands[0]) > 0.0
    third = ctrl.step(plant.y(), t + 1.1)
    assert np.all(np.abs(third.commands - second.commands) <= RATE + 1e-9)
    assert abs(third.commands[0] - second.commands[0]) > 5.0 * 0.1 * 2   # not held to 0.1 s
