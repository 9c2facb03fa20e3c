"""Per-step cost of the thesis MPC (estimator + QP + clamp) in a closed loop.

Runs ``MpcController.step`` against the discretised thesis model (the controller's own
model, so the loop is deterministic) through set-point steps, output-disturbance steps and
measurement noise, for control horizons M = 1, 5, 10 at P = 70 (and M = 1 with soft output
bounds, and the project tuning on ``thesis_ch6_coupled``). Prints p50 / p99 / max of the wall time (``time.perf_counter``) and of the thread
CPU time (``time.thread_time``, which excludes time the process waited for a core: the
machine is shared), plus the solver iterations.

Usage::

    .venv/bin/python bench/bench_mpc_timing.py [--steps 3000] [--seed 1] [--results-dir DIR]

With ``--results-dir docs/results`` it also writes ``mpc_timing.md`` and ``mpc_timing.json``
there (:mod:`tse_bringup.results_page`).
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')   # small matrices: no BLAS threads
os.environ.setdefault('OMP_NUM_THREADS', '1')

import time  # noqa: E402

import numpy as np  # noqa: E402

from tse_bringup.results_page import ResultsPage  # noqa: E402
from tse_mpc.lti_model import discretise  # noqa: E402
from tse_mpc.model_file import load_model_file  # noqa: E402
from tse_mpc.mpc_core import MpcController, MpcSettings  # noqa: E402


def run_case(label: str, settings: MpcSettings, steps: int, rng: np.random.Generator,
             model_file: str = 'thesis_ch6') -> dict:
    spec = load_model_file(model_file)
    model = discretise(spec)
    t0 = time.perf_counter()
    ctrl = MpcController(model, settings)
    build_ms = (time.perf_counter() - t0) * 1e3
    y_nom, u = spec.output_nominal(), spec.input_nominal()
    x = model.steady_state(spec.inputs_to_model(u))
    d = np.zeros(2)
    wall, cpu, iters = [], [], []
    statuses: dict[str, int] = {}
    for k in range(steps):
        if k == 3:
            ctrl.set_auto(True, u)
        if k % 600 == 100:
            ctrl.set_setpoint(y_nom + [rng.uniform(-1.5, 1.5), rng.uniform(-25, 25)])
        if k % 600 == 400:
            d = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-10, 10)])
        y = model.C @ x + y_nom + d + rng.normal(0.0, [0.02, 1.0])
        w0, c0 = time.perf_counter(), time.thread_time()
        mv = ctrl.step(y, float(k), u)
        c1, w1 = time.thread_time(), time.perf_counter()
        if k >= 3:
            wall.append(w1 - w0)
            cpu.append(c1 - c0)
            iters.append(mv.iterations)
            statuses[mv.solver_status] = statuses.get(mv.solver_status, 0) + 1
        u = mv.commands
        x = model.A @ x + model.B @ spec.inputs_to_model(u)
    wall_ms, cpu_ms = np.array(wall) * 1e3, np.array(cpu) * 1e3

    def pct(a):
        return f'p50 {np.percentile(a, 50):6.3f}  p99 {np.percentile(a, 99):6.3f}  ' \
               f'max {a.max():7.3f}'

    print(f'{label:<28} build {build_ms:6.1f} ms | wall ms {pct(wall_ms)} | '
          f'cpu ms {pct(cpu_ms)} | iter p50 {int(np.median(iters))} max {max(iters)}')
    print(f'{"":<28} solver statuses {statuses}')

    def stats(a):
        return {'p50': float(np.percentile(a, 50)), 'p99': float(np.percentile(a, 99)),
                'max': float(a.max())}

    return {'case': label, 'model': model_file, 'build_ms': build_ms,
            'wall_ms': stats(wall_ms), 'cpu_ms': stats(cpu_ms),
            'iterations': {'p50': int(np.median(iters)), 'max': int(max(iters))},
            'solver_statuses': statuses}


def table_row(r: dict) -> list[str]:
    """The figures ``run_case`` printed, with its rounding."""
    w, c = r['wall_ms'], r['cpu_ms']
    return [r['case'], f'{r["build_ms"]:.1f}', f'{w["p50"]:.3f}', f'{w["p99"]:.3f}',
            f'{w["max"]:.3f}', f'{c["p50"]:.3f}', f'{c["p99"]:.3f}', f'{c["max"]:.3f}',
            str(r['iterations']['p50']), str(r['iterations']['max']),
            ', '.join(f'{k}: {v}' for k, v in r['solver_statuses'].items())]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--steps', type=int, default=3000)
    parser.add_argument('--seed', type=int, default=1)
    parser.add_argument('--results-dir', default='',
                        help="write mpc_timing.md/.json here (e.g. docs/results; '' = do not)")
    args = parser.parse_args()
    page = ResultsPage(
        'mpc_timing', 'Thesis MPC: compute time per controller step',
        note=f'`MpcController.step` (estimator + QP + clamp) in a closed loop against the '
             f'discretised thesis model (the controller\'s own, so the loop is deterministic): '
             f'{args.steps} steps (the first 3 in MANUAL are not counted), seed {args.seed}, '
             'a random set-point step every 600 steps (k = 100 mod 600; uniform within '
             '±1.5 °C, ±25 psi of nominal), an output disturbance step every 600 (k = 400 '
             'mod 600; ±0.5 °C, ±10 psi) and white measurement noise (σ 0.02 °C, 1 psi); '
             f'`OPENBLAS_NUM_THREADS={os.environ.get("OPENBLAS_NUM_THREADS")}`. Wall time '
             '(`time.perf_counter`) and thread CPU time (`time.thread_time`, which leaves out '
             'the time the process waited for a core) per step, in ms; build = constructing '
             'the controller. Cases: P = 70 with M = 1 (the thesis), 5 and 10; M = 1 with soft '
             'P_m bounds 320–380 psi; the project tuning (Q = diag(3, 0.001), '
             'R = diag(0.0001, 0.1)) on `thesis_ch6_coupled`; the robust tuning of graph '
             '`closed_loop_mpc_robust` (P = 300, its node parameters). Target: p99 below 5 ms '
             'at P = 70, M = 1.')
    print(f'load average before: {os.getloadavg()}, cores: {os.cpu_count()}')
    base = MpcSettings()
    cases = [('P=70 M=1 (thesis)', base),
             ('P=70 M=5', MpcSettings(control_horizon=5)),
             ('P=70 M=10', MpcSettings(control_horizon=10)),
             ('P=70 M=1 soft P_m bounds', MpcSettings(output_min=(-np.inf, 320.0),
                                                      output_max=(np.inf, 380.0)))]
    results = []
    for label, settings in cases:
        results.append(run_case(label, settings, args.steps, np.random.default_rng(args.seed)))
    # the project tuning (config/mpc_node.tuned.params.yaml): 65 states with g21
    results.append(run_case('P=70 M=1 project tuning',
                            MpcSettings(output_weights=(3.0, 0.001), move_weights=(0.0001, 0.1)),
                            args.steps, np.random.default_rng(args.seed),
                            model_file='thesis_ch6_coupled'))
    # the robust tuning, as graph closed_loop_mpc_robust configures its node
    from tse_bringup.graph_description import GraphDescription
    from tse_mpc.mpc_node import MpcNode, mpc_parameters
    node = next(n for n in GraphDescription.load('closed_loop_mpc_robust').nodes
                if n.name == 'mpc_robust')
    robust = mpc_parameters(node.effective_parameters())
    results.append(run_case('P=300 M=1 robust tuning', MpcNode.settings_from(robust),
                            args.steps, np.random.default_rng(args.seed),
                            model_file=robust['model_file']))
    print(f'load average after: {os.getloadavg()}')
    if args.results_dir:
        page.table(['case', 'build ms', 'wall p50 ms', 'wall p99 ms', 'wall max ms',
                    'cpu p50 ms', 'cpu p99 ms', 'cpu max ms', 'iter p50', 'iter max',
                    'solver statuses (steps)'], [table_row(r) for r in results])
        data = {'steps': args.steps, 'seed': args.seed, 'cases': results}
        print(f'results: {page.write(args.results_dir, data)}')


if __name__ == '__main__':
    main()
