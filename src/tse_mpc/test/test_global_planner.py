"""Global-model n-MPC (variant ``global``): move blocks, planner, closed loop on eq. 7.3."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import least_squares

from tse_mpc.control_move import Level
from tse_mpc.global_planner import GlobalPlanner, bounded_gauss_newton, move_blocks
from tse_mpc.memberships import thesis_ch7_memberships
from tse_mpc.multimodel import GlobalModel, thesis_ch7_spec
from tse_mpc.nmpc_control import MultimodelMpc, NmpcSettings
from tse_mpc.npi_control import SpeedLimits

SPEC = thesis_ch7_spec()
MEM = thesis_ch7_memberships()
GLOBAL = dict(variant='global', horizon=100, control_horizon=6, move_weight=0.3,
              disturbance_noise_ratio=0.2)


@pytest.mark.parametrize('p, m, expected', [
    (100, 6, (1, 2, 4, 8, 16, 69)), (10, 1, (10,)), (10, 3, (1, 2, 7)), (3, 6, (1, 2)),
    (1, 4, (1,)), (7, 3, (1, 2, 4))])
def test_move_blocks_double_and_fill_the_horizon(p: int, m: int, expected) -> None:
    assert move_blocks(p, m) == expected
    assert sum(move_blocks(p, m)) == p


def test_move_blocks_reject_bad_sizes() -> None:
    with pytest.raises(ValueError, match='horizon'):
        move_blocks(0, 2)
    with pytest.raises(ValueError, match='n_blocks'):
        move_blocks(10, 0)


def _closed_loop(settings: NmpcSettings, n0: float, setpoint: float, steps: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free loop on plant = eq. 7.3 (the controller's own model): T_m and N per sample."""
    plant = GlobalModel(SPEC)
    y = plant.reset(n0)
    c = MultimodelMpc(SPEC, settings)
    c.initialise(y, n0)
    u = n0
    ys, us = [], []
    for k in range(steps):
        u = c.step(y, setpoint, MEM.weights(u), 4.0 * k).commands[0]
        y = plant.step(u)
        ys.append(y)
        us.append(u)
    return np.array(ys), np.array(us)


@pytest.mark.parametrize('solver', ['trf', 'gauss_newton'])
@pytest.mark.parametrize('n0, setpoint', [(130.0, 208.3), (118.6, 209.5), (140.0, 211.57)])
def test_regime_crossing_step_without_kick_and_faster_than_the_fused_nmpc(
        n0: float, setpoint: float, solver: str) -> None:
    """On a plant that is its own model the global n-MPC crosses regimes with no overshoot
    beyond 0.02 degC and a lower IAE than the thesis's fused n-MPC, which plans with local
    gains 5-10x the static gain between 110 and 130 rpm; with either solver."""
    y0 = GlobalModel(SPEC).reset(n0)
    direction = np.sign(setpoint - y0)
    ys, us = _closed_loop(NmpcSettings(**GLOBAL, global_solver=solver), n0, setpoint,
                          225)          # 900 s
    fused, _ = _closed_loop(NmpcSettings(variant='fused'), n0, setpoint, 225)
    assert np.max(direction * (ys - setpoint)) < 0.02
    assert abs(ys[-1] - setpoint) < 0.03       # the last 0.02 degC near 130 rpm is slow
    iae, iae_fused = np.sum(np.abs(setpoint - ys)) * 4.0, np.sum(np.abs(setpoint - fused)) * 4.0
    assert iae < 0.9 * iae_fused, (iae, iae_fused)
    target = GlobalModel(SPEC).inverse_steady_state(setpoint, 95.0, 165.0)
    assert us[-1] == pytest.approx(target, abs=1.5)   # static slope 0.02 degC/rpm there


def test_plan_respects_bounds_and_the_first_move_rate() -> None:
    g = GlobalModel(SPEC)
    g.reset(130.0)
    lim = SpeedLimits(100.0, 140.0, 0.5)
    planner = GlobalPlanner(g, 100, 6, 1.0, 0.3, 0.01, lim, 4.0)
    plan = planner.solve(212.5, 0.0, 130.0)        # needs about 158 rpm: beyond the bound
    assert plan is not None and plan.status in ('solved',) or plan.status.startswith('max_nfev')
    assert plan.path.shape == (100,)
    assert np.all(plan.path <= 140.0 + 1e-9) and np.all(plan.path >= 100.0 - 1e-9)
    assert abs(plan.path[0] - 130.0) <= 0.5 * 4.0 + 1e-9
    assert plan.target_rpm == 140.0
    # outside the bounds (bounds tightened live): forced back at the rate limit
    planner.limits = SpeedLimits(100.0, 125.0, 0.5)
    plan = planner.solve(209.5, 0.0, 130.0)
    assert plan is not None and plan.path[0] == pytest.approx(128.0, abs=1e-6)


def test_failed_plan_holds_the_command(monkeypatch) -> None:
    c = MultimodelMpc(SPEC, NmpcSettings(**GLOBAL))
    c.initialise(209.5, 130.0)
    assert c.global_planner is not None
    monkeypatch.setattr(c.global_planner, 'solve', lambda *a, **k: None)
    m = c.step(209.5, 211.0, [0.0, 1.0, 0.0], 4.0)
    assert m.status == 'hold_solver' and m.level is Level.ERROR
    assert m.commands[0] == 130.0 and 'global-model plan failed' in m.message


def test_stale_measurement_acts_on_the_prediction_then_holds() -> None:
    c = MultimodelMpc(SPEC, NmpcSettings(**GLOBAL, fault_timeout_s=10.0))
    y = GlobalModel(SPEC).reset(140.0)
    c.initialise(y, 140.0)
    h = MEM.weights(140.0)
    c.step(y, 211.0, h, 0.0)
    m = c.step(float('nan'), 211.0, h, 4.0)
    assert m.level is Level.WARN and m.status == 'degraded' and m.commands[0] > 140.0
    m = c.step(float('nan'), 211.0, h, 8.0)
    held = m.commands[0]
    m = c.step(float('nan'), 211.0, h, 16.0)
    assert m.status == 'hold_measurement' and m.commands[0] == held


def test_disturbance_estimate_is_the_output_offset() -> None:
    """A constant offset on T_m ends up in the disturbance, not in N (no drift of the plan)."""
    plant = GlobalModel(SPEC)
    y = plant.reset(140.0)
    c = MultimodelMpc(SPEC, NmpcSettings(**GLOBAL))
    c.initialise(y, 140.0)
    u = 140.0
    for k in range(300):
        m = c.step(y - 0.4, 210.0, MEM.weights(u), 4.0 * k)
        u = m.commands[0]
        y = plant.step(u)
    assert m.disturbance[0] == pytest.approx(-0.4, abs=0.01)
    assert y - 0.4 == pytest.approx(210.0, abs=0.01)
    assert u == pytest.approx(GlobalModel(SPEC).inverse_steady_state(210.4, 95, 165), abs=0.1)


def test_scheduler_weights_of_another_shape_are_reported() -> None:
    """The global variant predicts h with its own memberships; a scheduler on another shape
    is a WARN with the reason (the move is still made), the matching one is not."""
    from tse_mpc.memberships import RegimeMemberships
    trap = RegimeMemberships(SPEC.membership_settings('trapezoidal'))
    c = MultimodelMpc(SPEC, NmpcSettings(**GLOBAL))
    y = GlobalModel(SPEC).reset(120.0)
    c.initialise(y, 120.0)
    ok = c.step(y, 209.4, MEM.weights(120.0), 0.0, 120.0)
    assert ok.status == 'ok', ok.message
    bad = c.step(y, 209.4, trap.weights(135.0), 4.0, 135.0)        # 0.25 apart
    assert bad.level is Level.WARN and bad.status == 'degraded' and bad.send
    assert 'membership_shape' in bad.message and 'triangular' in bad.message
    unknown_speed = c.step(y, 209.4, trap.weights(135.0), 8.0)
    assert unknown_speed.status == 'ok'


def _rosenbrock(x):
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def _rosenbrock_jac(x):
    return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])


@pytest.mark.parametrize('lb, ub, expected', [
    ((-2.0, -2.0), (2.0, 2.0), (1.0, 1.0)),         # minimum inside the box
    ((-2.0, -2.0), (0.5, 2.0), (0.5, 0.25)),        # x0 held at its upper bound
])
def test_bounded_gauss_newton_finds_the_bounded_minimum(lb, ub, expected) -> None:
    sol = bounded_gauss_newton(_rosenbrock, _rosenbrock_jac, np.array([-1.2, 1.0]),
                               np.array(lb), np.array(ub))
    ref = least_squares(_rosenbrock, [-1.2, 1.0], jac=_rosenbrock_jac, bounds=(lb, ub))
    assert sol.status > 0
    np.testing.assert_allclose(sol.x, expected, atol=1e-4)
    np.testing.assert_allclose(sol.x, ref.x, atol=1e-4)
    assert sol.cost <= ref.cost + 1e-10
    assert np.all(sol.x >= np.array(lb)) and np.all(sol.x <= np.array(ub))


@pytest.mark.parametrize('n0, setpoint', [(130.0, 208.3), (118.6, 209.5), (140.0, 211.57),
                                          (130.0, 212.5)])
def test_the_gauss_newton_plan_is_as_good_as_scipys(n0: float, setpoint: float) -> None:
    """Same problem, both solvers, from the same state: the bounded Levenberg-Marquardt's
    cost is within 1 % of trf's (or lower), and it keeps the bounds and the first-move rate."""
    lim = SpeedLimits(95.0, 165.0, 0.5)
    plans = {}
    for solver in ('trf', 'gauss_newton'):
        g = GlobalModel(SPEC)
        g.reset(n0)
        plans[solver] = GlobalPlanner(g, 100, 6, 1.0, 0.3, 0.01, lim, 4.0,
                                      solver=solver).solve(setpoint, 0.0, n0)
    trf, gn = plans['trf'], plans['gauss_newton']
    assert gn is not None and trf is not None
    assert gn.cost <= 1.01 * trf.cost + 1e-9, (gn.cost, trf.cost)
    assert np.all(gn.path >= 95.0 - 1e-9) and np.all(gn.path <= 165.0 + 1e-9)
    assert abs(gn.path[0] - n0) <= 0.5 * 4.0 + 1e-9
    with pytest.raises(ValueError, match='solver'):
        GlobalPlanner(GlobalModel(SPEC), 100, 6, 1.0, 0.3, 0.01, lim, 4.0, solver='newton')


def test_the_flat_start_runs_on_a_new_target_or_where_it_starts_below_the_warm_plan(
        monkeypatch) -> None:
    """Starts the solver is given: the first solve has only the flat path; an unchanged
    problem only the shifted plan (its flat start's cost is checked, not solved from); a
    set-point change both; a warm plan stuck far from the target loses to the flat start."""
    import tse_mpc.global_planner as gp
    seen: list[np.ndarray] = []
    real = gp.bounded_gauss_newton

    def spy(fun, jac, x0, lb, ub, **kw):
        seen.append(np.array(x0))
        return real(fun, jac, x0, lb, ub, **kw)

    monkeypatch.setattr(gp, 'bounded_gauss_newton', spy)
    lim = SpeedLimits(95.0, 165.0, 0.5)
    g = GlobalModel(SPEC)
    g.reset(130.0)
    planner = GlobalPlanner(g, 100, 6, 1.0, 0.3, 0.01, lim, 4.0, solver='gauss_newton')

    def starts(setpoint: float) -> int:
        seen.clear()
        plan = planner.solve(setpoint, 0.0, 130.0)
        assert plan is not None
        return len(seen)

    assert starts(g.steady_state(130.0)) == 1          # no previous plan: the flat one
    assert starts(g.steady_state(130.0)) == 1          # same problem: the shifted plan only
    assert starts(211.0) == 2                          # new target: both
    # the shifted plan stuck where it started (no iteration allowed) at the upper bound, the
    # target unchanged: the flat path starts below it, so it is solved from, and wins
    planner._last = np.full(6, 165.0)
    seen.clear()
    monkeypatch.setattr(gp, 'bounded_gauss_newton', lambda fun, jac, x0, lb, ub, **kw: (
        seen.append(np.array(x0)), real(fun, jac, x0, lb, ub,
                                        max_iter=0 if len(seen) == 1 else 50))[1])
    plan = planner.solve(211.0, 0.0, 130.0)
    assert len(seen) == 2 and plan is not None
    assert seen[1][-1] == pytest.approx(plan.target_rpm)       # the flat start
    assert plan.blocks[-1] < 160.0
