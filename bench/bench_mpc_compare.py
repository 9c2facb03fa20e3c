"""The thesis MPC problem solved three ways: our OSQP controller, python-control, dense scipy.

At several states of a closed loop (set-point steps, output disturbances) the controller's
QP (eq. 6.12 with the hard input bounds and rate limits) is solved

* by :class:`tse_mpc.mpc_core.MpcController` (OSQP, prediction matrices built once),
* by python-control's ``control.optimal.solve_ocp`` on the disturbance-augmented model, with
  the move-blocking of the control horizon M written into a time-varying update function,
* by a dense formulation with scipy (free response and dynamic matrix from simulation,
  SLSQP with the exact gradient and the same linear constraints),

and the first moves are compared (in rpm and kg/h) together with the solve times. The
estimator state is the controller's own (measurement equal to its prediction, so the
posterior equals the prior that all three see).

Usage::

    .venv/bin/python bench/bench_mpc_compare.py [--horizon 1] [--points 4] [--ocp-points 3]
"""
from __future__ import annotations

import argparse
import os
import time
import warnings

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import control as ct  # noqa: E402
import numpy as np  # noqa: E402
from scipy.optimize import minimize  # noqa: E402

from tse_mpc.lti_model import discretise  # noqa: E402
from tse_mpc.model_file import load_model_file  # noqa: E402
from tse_mpc.mpc_core import MpcController, MpcSettings  # noqa: E402

SPEC = load_model_file('thesis_ch6')
Y_NOM = SPEC.output_nominal()


def problem_at(ctrl: MpcController) -> dict:
    """Everything the alternative solvers need, taken from the controller's state."""
    s = ctrl.settings
    prev = ctrl.last_command
    u_prev = SPEC.inputs_to_model(prev)
    lo0, hi0 = s.limits.model_first_move(SPEC, prev, s.ts)
    later = [s.limits.model_later_rate(SPEC, prev, s.ts, m) for m in range(1, s.control_horizon)]
    u_lo, u_hi = s.limits.model_amplitude(SPEC)
    return dict(x=ctrl.estimator.x.copy(), u_prev=u_prev, prev=prev,
                rate_lo=[lo0 - u_prev] + [a for a, _ in later],
                rate_hi=[hi0 - u_prev] + [b for _, b in later], u_lo=u_lo, u_hi=u_hi,
                r=ctrl.setpoint - Y_NOM, P=s.prediction_horizon, M=s.control_horizon,
                Q=np.asarray(s.output_weights), R=np.asarray(s.move_weights))


def dense_scipy(model, pb) -> tuple[np.ndarray, float]:
    """Dense formulation: simulate free response and unit moves, SLSQP with exact gradient."""
    t0 = time.perf_counter()
    n, nu, P, M = model.n_states, model.n_inputs, pb['P'], pb['M']
    x0, d = pb['x'][:n], pb['x'][n:]

    def sim(moves):
        u = np.tile(pb['u_prev'], (P + 1, 1))
        for m in range(M):
            u[m:] += moves[m]
        return (model.simulate(u, x0)[1:] + d).reshape(-1)

    free = sim(np.zeros((M, nu)))
    cols = []
    for m in range(M):
        for i in range(nu):
            e = np.zeros((M, nu))
            e[m, i] = 1.0
            cols.append(sim(e) - free)
    theta = np.column_stack(cols)
    scale = np.tile(np.asarray(pb['rate_hi'][0]) - np.asarray(pb['rate_lo'][0]), M)
    ts = theta * scale
    q = np.tile(pb['Q'], P)
    rr = np.tile(pb['R'], M) * scale ** 2
    err = np.tile(pb['r'], P) - free
    H = ts.T @ (q[:, None] * ts) + np.diag(rr)
    f = -2.0 * ts.T @ (q * err)
    bounds = [(lo / sc, hi / sc) for lo, hi, sc in
              zip(np.concatenate(pb['rate_lo']), np.concatenate(pb['rate_hi']), scale)]
    cons = []
    for m in range(1, M):
        for i in range(nu):
            row = np.zeros(M * nu)
            row[i:(m + 1) * nu:nu] = scale[i:(m + 1) * nu:nu]
            cons.append({'type': 'ineq', 'fun': lambda z, r=row, i=i: r @ z - (pb['u_lo'][i]
                                                                               - pb['u_prev'][i]),
                         'jac': lambda z, r=row: r})
            cons.append({'type': 'ineq', 'fun': lambda z, r=row, i=i: (pb['u_hi'][i]
                                                                       - pb['u_prev'][i]) - r @ z,
                         'jac': lambda z, r=row: -r})
    res = minimize(lambda z: z @ H @ z + f @ z, np.zeros(M * nu), jac=lambda z: 2 * H @ z + f,
                   bounds=bounds, constraints=cons, method='SLSQP',
                   options={'ftol': 1e-14, 'maxiter': 500})
    return res.x[:nu] * scale[:nu], time.perf_counter() - t0


def python_control(model, pb) -> tuple[np.ndarray, float, str]:
    """control.optimal.solve_ocp on [x; d; u] with moves only at t < M (move blocking)."""
    t0 = time.perf_counter()
    n, nu, ny, P, M = model.n_states, model.n_inputs, model.n_outputs, pb['P'], pb['M']
    A, B, C = model.A, model.B, model.C
    scale = np.asarray(pb['rate_hi'][0]) - np.asarray(pb['rate_lo'][0])

    def update(t, xs, v, params):
        x, d, u = xs[:n], xs[n:n + ny], xs[n + ny:]
        du = scale * v if t < M - 0.5 else np.zeros(nu)
        u_new = u + du
        return np.concatenate([A @ x + B @ u_new, d, u_new])

    def output(t, xs, v, params):
        return C @ xs[:n] + xs[n:n + ny]

    sys = ct.nlsys(update, output, dt=1, states=n + ny + nu, inputs=nu, outputs=ny,
                   name='mpc_aug')
    Q, R, r = pb['Q'], pb['R'], pb['r']

    def stage(xs, v):
        e = r - (C @ xs[:n] + xs[n:n + ny])
        return float(e @ (Q * e) + (scale * v) @ (R * (scale * v)))

    def terminal(xs, v):
        e = r - (C @ xs[:n] + xs[n:n + ny])
        return float(e @ (Q * e))

    lo = np.minimum(*[np.asarray(v) / scale for v in (pb['rate_lo'][0], pb['rate_hi'][0])])
    hi = np.maximum(*[np.asarray(v) / scale for v in (pb['rate_lo'][0], pb['rate_hi'][0])])
    for m in range(1, M):   # one box for all steps: the tightest over the control horizon
        lo = np.maximum(lo, np.asarray(pb['rate_lo'][m]) / scale)
        hi = np.minimum(hi, np.asarray(pb['rate_hi'][m]) / scale)
    constraints = [ct.optimal.input_range_constraint(sys, lo, hi)]
    if M > 1:
        lb = np.r_[np.full(n + ny, -np.inf), pb['u_lo']]
        ub = np.r_[np.full(n + ny, np.inf), pb['u_hi']]
        constraints.append(ct.optimal.state_range_constraint(sys, lb, ub))
    x0 = np.concatenate([pb['x'], pb['u_prev']])
    res = ct.optimal.solve_ocp(sys, np.arange(P + 1.0), x0, stage, constraints,
                               terminal_cost=terminal, print_summary=False,
                               minimize_options={'ftol': 1e-10, 'maxiter': 300})
    status = 'success' if res.success else f'not converged: {res.message}'
    return scale * np.asarray(res.inputs)[:, 0], time.perf_counter() - t0, status


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--horizon', type=int, default=1, help='control horizon M')
    parser.add_argument('--points', type=int, default=6, help='states compared (max 8)')
    parser.add_argument('--ocp-points', type=int, default=3, help='of those, also solve_ocp')
    parser.add_argument('--seed', type=int, default=2)
    args = parser.parse_args()
    warnings.filterwarnings('ignore', message='unable to solve optimal control problem')
    warnings.filterwarnings('ignore', message='At least one constraint is unbounded')
    rng = np.random.default_rng(args.seed)
    model = discretise(SPEC)
    ctrl = MpcController(model, MpcSettings(control_horizon=args.horizon))
    u = SPEC.input_nominal()
    x = model.steady_state(SPEC.inputs_to_model(u))
    d = np.zeros(2)
    # right after the set-point steps (rate limits active), after the disturbance, settled
    sample_at = set([11, 301, 13, 152, 60, 450, 302, 600][:args.points])
    rows = []
    for k in range(601):
        if k == 3:
            assert ctrl.set_auto(True, u)[0]
        if k in (10, 300):
            ctrl.set_setpoint(Y_NOM + [rng.uniform(-1.5, 1.5), rng.uniform(-25, 25)])
        if k == 150:
            d = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-10, 10)])
        if k in sample_at:
            est = ctrl.estimator
            y = est.C @ est.x + Y_NOM          # zero innovation: posterior == prior
            pb = problem_at(ctrl)
            mv = ctrl.step(y, float(k))
            ours = SPEC.inputs_to_model(mv.commands) - pb['u_prev']
            dense, t_dense = dense_scipy(model, pb)
            entry = dict(k=k, ours=ours, t_ours=mv.solve_time_s, t_step=mv.step_time_s,
                         dense=dense, t_dense=t_dense, prev=pb['prev'])
            if len([r for r in rows if 'ocp' in r]) < args.ocp_points:
                entry['ocp'], entry['t_ocp'], entry['ocp_status'] = python_control(model, pb)
            rows.append(entry)
        else:
            y = model.C @ x + Y_NOM + d
            mv = ctrl.step(y, float(k), u)
        u = mv.commands
        x = model.A @ x + model.B @ SPEC.inputs_to_model(u)

    def eng(prev, du):
        return SPEC.inputs_from_model(SPEC.inputs_to_model(prev) + du) - prev

    print(f'P = {ctrl.settings.prediction_horizon}, M = {args.horizon}; first moves in rpm and '
          'kg/h; times in ms')
    print(f'{"k":>4} {"ours dN":>9} {"ours dF":>9} | {"dense dN":>9} {"dense dF":>9} '
          f'{"|diff|":>9} | {"ocp dN":>9} {"ocp dF":>9} {"|diff|":>9} | {"t_qp":>7} '
          f'{"t_step":>7} {"t_dense":>8} {"t_ocp":>9}')
    worst_dense = worst_ocp = 0.0
    for r in rows:
        o, de = eng(r['prev'], r['ours']), eng(r['prev'], r['dense'])
        diff_d = np.abs(o - de) / np.array([5.0, 0.1])      # relative to one rate step
        worst_dense = max(worst_dense, float(diff_d.max()))
        line = (f'{r["k"]:>4} {o[0]:9.5f} {o[1]:9.6f} | {de[0]:9.5f} {de[1]:9.6f} '
                f'{diff_d.max():9.2e} | ')
        if 'ocp' in r:
            oc = eng(r['prev'], r['ocp'])
            diff_o = np.abs(o - oc) / np.array([5.0, 0.1])
            worst_ocp = max(worst_ocp, float(diff_o.max()))
            line += f'{oc[0]:9.5f} {oc[1]:9.6f} {diff_o.max():9.2e} | '
            t_ocp = f'{r["t_ocp"] * 1e3:9.1f}'
        else:
            line += f'{"-":>9} {"-":>9} {"-":>9} | '
            t_ocp = f'{"-":>9}'
        line += (f'{r["t_ours"] * 1e3:7.3f} {r["t_step"] * 1e3:7.3f} '
                 f'{r["t_dense"] * 1e3:8.2f} {t_ocp}')
        print(line)
    t_q = np.median([r['t_ours'] for r in rows])
    t_s = np.median([r['t_step'] for r in rows])
    t_d = np.median([r['t_dense'] for r in rows])
    print(f'median times: our QP {t_q * 1e3:.3f} ms, our whole step {t_s * 1e3:.3f} ms, dense '
          f'scipy {t_d * 1e3:.2f} ms (ratio dense/our step {t_d / t_s:.0f}x)')
    for r in rows:
        if 'ocp_status' in r:
            print(f'solve_ocp at k={r["k"]}: {r["ocp_status"]}')
    ocp = [r['t_ocp'] for r in rows if 't_ocp' in r]
    if ocp:
        print(f'python-control solve_ocp median {np.median(ocp) * 1e3:.0f} ms (ratio to our '
              f'step {np.median(ocp) / t_s:.0f}x)')
    tol = 1e-3
    print(f'first moves agree within {tol:g} of a rate step: dense '
          f'{"yes" if worst_dense < tol else "NO"} (worst {worst_dense:.2e}), solve_ocp '
          f'{"yes" if ocp and worst_ocp < tol else "NO"} (worst {worst_ocp:.2e})')


if __name__ == '__main__':
    main()
