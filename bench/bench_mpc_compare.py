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

    .venv/bin/python bench/bench_mpc_compare.py [--horizon 1] [--points 6] [--ocp-points 3]
        [--seed 2] [--results-dir DIR]

``--ocp-points 0`` leaves out python-control (about a minute per solve). With
``--results-dir docs/results`` it also writes ``mpc_compare.md`` and ``mpc_compare.json``
there (:mod:`tse_bringup.results_page`).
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

from tse_bringup.results_page import ResultsPage  # noqa: E402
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
    parser.add_argument('--results-dir', default='',
                        help="write mpc_compare.md/.json here (e.g. docs/results; '' = do not)")
    args = parser.parse_args()
    page = ResultsPage(
        'mpc_compare', f'Thesis MPC problem solved three ways (M = {args.horizon})',
        note='The QP of the thesis MPC (eq. 6.12, hard input bounds and rate limits) at '
             f'{min(args.points, 8)} states of a 601-step closed loop on the discretised '
             f'`thesis_ch6` model (seed {args.seed}: random set-point steps at k = 10 and 300, '
             'an output disturbance step at k = 150; states right after the set-point steps, '
             'after the disturbance and settled), with control horizon '
             f'M = {args.horizon}, solved by the project\'s `MpcController` (OSQP), by a dense '
             'scipy formulation (SLSQP, exact gradient, same linear constraints) and '
             + (f'(at the first {min(args.ocp_points, args.points, 8)} of the states) by '
                'python-control\'s `control.optimal.solve_ocp` on the disturbance-augmented '
                'model' if args.ocp_points > 0 else
                'not by python-control (`--ocp-points 0`)') + '. Each solver '
             'gets the controller\'s own estimator state (zero innovation). First moves dN '
             '(rpm) and dF (kg/h); |diff| = largest difference to ours, relative to one rate '
             'step (5 rpm, 0.1 kg/h); times in ms (t_qp = our OSQP solve, t_step = our whole '
             'step). Criterion: first moves agree within 0.001 of a rate step (no time '
             'target).')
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

    head = (f'P = {ctrl.settings.prediction_horizon}, M = {args.horizon}; first moves in rpm '
            'and kg/h; times in ms')
    print(head)
    print(f'{"k":>4} {"ours dN":>9} {"ours dF":>9} | {"dense dN":>9} {"dense dF":>9} '
          f'{"|diff|":>9} | {"ocp dN":>9} {"ocp dF":>9} {"|diff|":>9} | {"t_qp":>7} '
          f'{"t_step":>7} {"t_dense":>8} {"t_ocp":>9}')
    worst_dense = worst_ocp = 0.0
    table, data = [], []
    for r in rows:
        o, de = eng(r['prev'], r['ours']), eng(r['prev'], r['dense'])
        diff_d = np.abs(o - de) / np.array([5.0, 0.1])      # relative to one rate step
        worst_dense = max(worst_dense, float(diff_d.max()))
        line = (f'{r["k"]:>4} {o[0]:9.5f} {o[1]:9.6f} | {de[0]:9.5f} {de[1]:9.6f} '
                f'{diff_d.max():9.2e} | ')
        cells = [str(r['k']), f'{o[0]:.5f}', f'{o[1]:.6f}', f'{de[0]:.5f}', f'{de[1]:.6f}',
                 f'{diff_d.max():.2e}']
        entry = {'k': r['k'], 'ours': o.tolist(), 'dense': de.tolist(),
                 'dense_diff': float(diff_d.max()), 't_qp_s': r['t_ours'],
                 't_step_s': r['t_step'], 't_dense_s': r['t_dense']}
        if 'ocp' in r:
            oc = eng(r['prev'], r['ocp'])
            diff_o = np.abs(o - oc) / np.array([5.0, 0.1])
            worst_ocp = max(worst_ocp, float(diff_o.max()))
            line += f'{oc[0]:9.5f} {oc[1]:9.6f} {diff_o.max():9.2e} | '
            t_ocp = f'{r["t_ocp"] * 1e3:9.1f}'
            cells += [f'{oc[0]:.5f}', f'{oc[1]:.6f}', f'{diff_o.max():.2e}']
            entry.update(ocp=oc.tolist(), ocp_diff=float(diff_o.max()), t_ocp_s=r['t_ocp'],
                         ocp_status=r['ocp_status'])
        else:
            line += f'{"-":>9} {"-":>9} {"-":>9} | '
            t_ocp = f'{"-":>9}'
            cells += ['-', '-', '-']
        line += (f'{r["t_ours"] * 1e3:7.3f} {r["t_step"] * 1e3:7.3f} '
                 f'{r["t_dense"] * 1e3:8.2f} {t_ocp}')
        print(line)
        table.append(cells + [f'{r["t_ours"] * 1e3:.3f}', f'{r["t_step"] * 1e3:.3f}',
                              f'{r["t_dense"] * 1e3:.2f}', t_ocp.strip()])
        data.append(entry)
    t_q = np.median([r['t_ours'] for r in rows])
    t_s = np.median([r['t_step'] for r in rows])
    t_d = np.median([r['t_dense'] for r in rows])
    summary = [f'median times: our QP {t_q * 1e3:.3f} ms, our whole step {t_s * 1e3:.3f} ms, '
               f'dense scipy {t_d * 1e3:.2f} ms (ratio dense/our step {t_d / t_s:.0f}x)']
    for r in rows:
        if 'ocp_status' in r:
            summary.append(f'solve_ocp at k={r["k"]}: {r["ocp_status"]}')
    ocp = [r['t_ocp'] for r in rows if 't_ocp' in r]
    if ocp:
        summary.append(f'python-control solve_ocp median {np.median(ocp) * 1e3:.0f} ms (ratio '
                       f'to our step {np.median(ocp) / t_s:.0f}x)')
    tol = 1e-3
    verdict = (f'first moves agree within {tol:g} of a rate step: dense '
               f'{"yes" if worst_dense < tol else "NO"} (worst {worst_dense:.2e}), solve_ocp '
               f'{"yes" if ocp and worst_ocp < tol else "NO"} (worst {worst_ocp:.2e})')
    for text in [*summary, verdict]:
        print(text)
    if args.results_dir:
        page.table(['k', 'ours dN', 'ours dF', 'dense dN', 'dense dF', 'dense |diff|',
                    'ocp dN', 'ocp dF', 'ocp |diff|', 't_qp ms', 't_step ms', 't_dense ms',
                    't_ocp ms'], table, caption=head + '.')
        page.text('\n'.join(f'- {t}' for t in summary))
        page.text(f'**{verdict}**')
        out = {'P': ctrl.settings.prediction_horizon, 'M': args.horizon, 'seed': args.seed,
               'points': data, 'median_t_qp_s': float(t_q), 'median_t_step_s': float(t_s),
               'median_t_dense_s': float(t_d),
               'median_t_ocp_s': float(np.median(ocp)) if ocp else None,
               'worst_dense_diff': worst_dense, 'worst_ocp_diff': worst_ocp if ocp else None,
               'tolerance': tol, 'dense_agrees': worst_dense < tol,
               'ocp_agrees': bool(ocp) and worst_ocp < tol}
        print(f'results: {page.write(args.results_dir, out)}')


if __name__ == '__main__':
    main()
