#!/usr/bin/env python3
"""Speed of the estimators, and a comparison with SIPPY on the same records.

Records: thesis eq. 4.13 (T_m vs u1 = N^1.8, ARMAX(2,2,2,1), t_s = 1 s) simulated with its
noise polynomial from an RBS of 60 s values: 7,200 samples (the thesis experiment: 120
values) and 72,000 samples (1,200 values). Targets: ARMAX(2,2,2,1) under 0.5 s on 7,200
samples and under 5 s on 72,000. Times are the median of ``--repeats`` runs after one
warm-up, wall clock, on the shared 2-core machine (the load average is printed).

SIPPY (``sippy-unipi`` from PyPI) is run in its own venv (never the project's): by default
``/tmp/sippy-venv`` (override with ``SIPPY_PYTHON=/path/to/python``); ``--install-sippy``
creates it with ``pip install sippy-unipi``. Its ARMAX methods ``ILLS`` (iterative least
squares) and ``OPT`` (CasADi/IPOPT prediction-error optimisation) get the same records; the
parameter error of both tools is measured against the truth, in units of tse_ident's
standard errors (``max |theta_hat - theta| / sd``) and as the relative error of the DC gain.

Usage::

    .venv/bin/python bench/bench_ident_speed.py [--repeats 5] [--install-sippy]
        [--sippy-opt-72k] [--results-dir DIR]

With ``--results-dir docs/results`` it also writes ``ident_speed.md`` and ``ident_speed.json``
there (:mod:`tse_bringup.results_page`).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tse_bringup.results_page import ResultsPage
from tse_ident.pem import ModelOrders, estimate, simulate
from tse_ident.thesis_models import CASES

SIPPY_VENV = Path('/tmp/sippy-venv')
SIPPY_HELPER = r'''
import json, sys, time
import numpy as np
from sippy_unipi import system_identification
data = np.load(sys.argv[1])
methods = sys.argv[2].split(',')
out = {}
for m in methods:
    y, u = data['y'], data['u']
    t0 = time.perf_counter()
    try:
        r = system_identification(y, u, 'ARMAX', ARMAX_orders=[2, 2, 2, 0], ARMAX_mod=m,
                                  max_iterations=200)
        dt = time.perf_counter() - t0
        num = np.atleast_1d(np.squeeze(np.array(r.NUMERATOR, dtype=float)))
        den = np.atleast_1d(np.squeeze(np.array(r.DENOMINATOR, dtype=float)))
        c = np.atleast_1d(np.squeeze(np.array(r.NUMERATOR_H, dtype=float)))
        out[m] = {'time_s': dt, 'A': den.tolist(), 'B': num.tolist(), 'C': c.tolist()}
    except Exception as exc:
        out[m] = {'error': f'{type(exc).__name__}: {exc}', 'time_s': time.perf_counter() - t0}
print(json.dumps(out))
'''


def record(n_values: int, seed: int):
    case = CASES['eq4.13']
    rng = np.random.default_rng(seed)
    from tse_ident.excitation_design import rbs
    x = rbs(n_values, case.band, case.levels, case.hold_s, rng=rng).sample(case.ts)
    u = case.model_input(x)
    sigma = 0.0134          # gives the thesis's 89 % fit (bench_ident_accuracy.py)
    y = simulate(case.model, u, sigma * rng.standard_normal(u.size))
    return y, u


def timed(fn, repeats):
    fn()
    ts = []
    out = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), float(np.min(ts)), out


def errors(theta, truth, sd):
    """max |theta - truth| / sd and relative DC-gain error."""
    a = np.r_[1.0, theta[:2]]
    b = theta[2:4]
    ta = truth.A
    tb = truth.B[1:]
    gain = b.sum() / a.sum()
    tgain = tb.sum() / ta.sum()
    z = np.max(np.abs(theta - truth.parameters) / sd)
    return float(z), float(abs(gain / tgain - 1.0))


def sippy_python() -> Path | None:
    env = os.environ.get('SIPPY_PYTHON')
    if env:
        return Path(env)
    py = SIPPY_VENV / 'bin' / 'python'
    return py if py.exists() else None


def install_sippy() -> str:
    r = subprocess.run(['python3', '-m', 'venv', str(SIPPY_VENV)], capture_output=True,
                       text=True)
    if r.returncode:
        return f'venv failed: {r.stderr.strip()}'
    r = subprocess.run([str(SIPPY_VENV / 'bin' / 'pip'), 'install', '-q', 'sippy-unipi'],
                       capture_output=True, text=True)
    return '' if r.returncode == 0 else f'pip install sippy-unipi failed: {r.stderr[-500:]}'


def run_sippy(py: Path, y, u, methods, timeout):
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / 'rec.npz'
        np.savez(f, y=y, u=u)
        h = Path(d) / 'helper.py'
        h.write_text(SIPPY_HELPER)
        try:
            r = subprocess.run([str(py), str(h), str(f), ','.join(methods)],
                               capture_output=True, text=True, timeout=timeout)
        except subprocess.TimeoutExpired:
            return {m: {'error': f'timeout after {timeout} s'} for m in methods}
        if r.returncode:
            return {m: {'error': r.stderr.strip()[-300:]} for m in methods}
        return json.loads(r.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repeats', type=int, default=5)
    ap.add_argument('--install-sippy', action='store_true')
    ap.add_argument('--sippy-opt-72k', action='store_true',
                    help='also run SIPPY OPT on 72,000 samples (minutes)')
    ap.add_argument('--sippy-timeout', type=float, default=900.0)
    ap.add_argument('--results-dir', default='',
                    help="write ident_speed.md/.json here (e.g. docs/results; '' = do not)")
    args = ap.parse_args(argv)
    page = ResultsPage(
        'ident_speed', 'Identification: estimator speed (and SIPPY on the same records)',
        note='Records of thesis eq. 4.13 (T_m vs u1 = N^1.8, ARMAX(2,2,2,1), t_s = 1 s) '
             'simulated with its noise polynomial from an RBS of 60 s values: 7,200 samples '
             '(120 values, seed 1) and 72,000 samples (1,200 values, seed 2). Wall clock, median '
             f'and minimum of {args.repeats} runs after one warm-up. Targets: ARMAX(2,2,2,1) '
             'under 0.5 s on 7,200 samples and under 5 s on 72,000 (the other structures have '
             'none). SIPPY (`sippy-unipi`, its own venv) ARMAX `ILLS` and `OPT` get the same '
             'records; parameter error in units of tse_ident\'s standard errors and relative '
             'DC-gain error.')
    speed_rows, sippy_rows, data = [], [], {'repeats': args.repeats, 'estimators': [],
                                             'sippy': None}
    print(f'# tse_ident speed bench, load avg {os.getloadavg()[0]:.1f} on {os.cpu_count()} '
          f'cores, median of {args.repeats}\n')
    truth = CASES['eq4.13'].model
    recs = {7200: record(120, 1), 72000: record(1200, 2)}
    targets = {7200: 0.5, 72000: 5.0}
    ok = True
    print('| estimator | N | median s | min s | target s | result |')
    print('|---|---|---|---|---|---|')
    models = {}
    structures = [('armax(2,2,2,1)', ModelOrders('armax', na=2, nb=2, nc=2, nk=1)),
                  ('arx(2,2,1)', ModelOrders('arx', na=2, nb=2, nk=1)),
                  ('oe(2,2,1)', ModelOrders('oe', nb=2, nf=2, nk=1)),
                  ('bj(2,2,2,2,1)', ModelOrders('bj', nb=2, nc=2, nd=2, nf=2, nk=1))]
    for label, o in structures:
        for n, (y, u) in recs.items():
            med, mn, m = timed(lambda: estimate(y, u, o, 1.0), args.repeats)
            target = targets[n] if label.startswith('armax') else None
            res = '' if target is None else ('PASS' if med < target else 'FAIL')
            ok &= res != 'FAIL'
            speed_rows.append([label, str(n), f'{med:.4f}', f'{mn:.4f}', f'{target or "-"}',
                               res])
            print('| ' + ' | '.join(speed_rows[-1]) + ' |')
            data['estimators'].append({'structure': label, 'N': n, 'median_s': med,
                                       'min_s': mn, 'target_s': target, 'result': res})
            if label.startswith('armax'):
                models[n] = m
    print('\n## Against SIPPY (ARMAX(2,2,2,1), same records)\n')
    py = sippy_python()
    note = ''
    if py is None and args.install_sippy:
        note = install_sippy()
        py = sippy_python()
    if py is None:
        sippy_text = (f'SIPPY not available ({note or "no venv; run with --install-sippy"}): '
                      'comparison skipped.')
        print(sippy_text)
    else:
        ver = subprocess.run([str(py), '-c', 'import importlib.metadata as m; '
                              'print(m.version("sippy_unipi"))'], capture_output=True, text=True)
        sippy_text = f'sippy_unipi {ver.stdout.strip() or "?"} from {py}'
        print(f'{sippy_text}\n')
        data['sippy'] = {'version': ver.stdout.strip() or None, 'python': str(py), 'runs': []}
        print('| tool | N | time s | max abs err / sd | DC gain rel. err | note |')
        print('|---|---|---|---|---|---|')
        for n, (y, u) in recs.items():
            m = models[n]
            sd = np.sqrt(np.diag(m.covariance))
            med, _, _ = timed(lambda: estimate(y, u, m.orders, 1.0), 1)
            z, g = errors(m.parameters, truth, sd)
            sippy_rows.append(['tse_ident PEM', str(n), f'{med:.3f}', f'{z:.2f}', f'{g:.2e}', ''])
            print(f'| tse_ident PEM | {n} | {med:.3f} | {z:.2f} | {g:.2e} | |')
            data['sippy']['runs'].append({'tool': 'tse_ident PEM', 'N': n, 'time_s': med,
                                          'max_abs_err_sd': z, 'dc_gain_rel_err': g})
            methods = ['ILLS', 'OPT'] if (n == 7200 or args.sippy_opt_72k) else ['ILLS']
            res = run_sippy(py, y, u, methods, args.sippy_timeout)
            for meth in methods:
                r = res.get(meth, {'error': 'no result'})
                if 'error' in r:
                    print(f'| SIPPY {meth} | {n} | {r.get("time_s", float("nan")):.3f} | - | - '
                          f'| {r["error"]} |')
                    sippy_rows.append([f'SIPPY {meth}', str(n),
                                       f'{r.get("time_s", float("nan")):.3f}', '-', '-',
                                       r['error']])
                    data['sippy']['runs'].append({'tool': f'SIPPY {meth}', 'N': n,
                                                  'time_s': r.get('time_s'),
                                                  'error': r['error']})
                    continue
                th = np.r_[r['A'][1:3], r['B'][-2:], r['C'][1:3]]
                z, g = errors(th, truth, sd)
                print(f'| SIPPY {meth} | {n} | {r["time_s"]:.3f} | {z:.2f} | {g:.2e} | |')
                sippy_rows.append([f'SIPPY {meth}', str(n), f'{r["time_s"]:.3f}', f'{z:.2f}',
                                   f'{g:.2e}', ''])
                data['sippy']['runs'].append({'tool': f'SIPPY {meth}', 'N': n,
                                              'time_s': r['time_s'], 'max_abs_err_sd': z,
                                              'dc_gain_rel_err': g})
            if not args.sippy_opt_72k and n == 72000:
                print('| SIPPY OPT | 72000 | - | - | - | skipped (use --sippy-opt-72k) |')
                sippy_rows.append(['SIPPY OPT', '72000', '-', '-', '-',
                                   'skipped (use --sippy-opt-72k)'])
    verdict = f'SPEED TARGETS {"MET" if ok else "NOT MET"}'
    print(f'\n{verdict}')
    if args.results_dir:
        data['speed_targets_met'] = bool(ok)
        page.table(['estimator', 'N', 'median s', 'min s', 'target s', 'result'], speed_rows,
                   caption='Estimation time per structure and record length.')
        page.text('Against SIPPY (ARMAX(2,2,2,1), same records): ' + sippy_text)
        if sippy_rows:
            page.table(['tool', 'N', 'time s', 'max abs err / sd', 'DC gain rel. err', 'note'],
                       sippy_rows)
        page.text(f'**{verdict}**')
        print(f'results: {page.write(args.results_dir, data)}')
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
