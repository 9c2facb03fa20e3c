#!/usr/bin/env python3
"""Monte Carlo accuracy of the PEM estimators on records simulated from the thesis models.

For each thesis model (eq. 4.13, 4.14, 5.4, 5.7 and the three local models of Table 7.1)
the record follows the thesis's experiment: an RBS (120 or 150 values, band [0, 0.08] or
[0, 0.06] of Nyquist, 60 s per value, levels 120/160 rpm, 4/8 kg/h or the regime's range),
the model's input transform and sample time, simulated from rest with the thesis's noise
polynomials (C over A). The innovation variance is set so that the TRUE model's
infinite-horizon fit on the record equals the fit the thesis reports (89, 59, 93, 71, 90, 88,
86 %). The estimator gets the first half (estimation) and is scored on the whole record.
An RBS draw whose estimation half holds only one level is redrawn (counted).

Eq. 4.14's C has a root at 1.464 (outside the unit circle): no prediction-error method can
estimate it; the truth used for the coverage is its minimum-phase spectral factor.

Targets (issue): estimates within 3 standard errors for >= 95 % of seeds; the +-2 sigma
interval covers the truth in 90-99 % of seeds; fit within 2 points of the true model's fit.

With ``--detrend linear`` both signals of the whole record are detrended first, as the
thesis did; the truth is then scored on the same detrended record.

Usage::

    .venv/bin/python bench/bench_ident_accuracy.py [--seeds 400] [--cases eq4.13,eq5.4]
        [--detrend linear] [--results-dir DIR]

With ``--results-dir docs/results`` it also writes ``ident_accuracy.md`` and
``ident_accuracy.json`` there (:mod:`tse_bringup.results_page`).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np
from scipy.signal import lfilter

from tse_bringup.results_page import ResultsPage
from tse_ident.errors import IdentificationError
from tse_ident.pem import estimate, simulate
from tse_ident.preprocess import detrend
from tse_ident.thesis_models import CASES
from tse_ident.validation import fit_percent


def noise_sigma(case, seed: int = 10_000) -> float:
    """Innovation s.d. giving the thesis fit for the true model on a reference record."""
    truth, _ = case.identifiable
    rng = np.random.default_rng(seed)
    u = case.model_input(case.physical_input(rng))
    x = simulate(truth, u)
    v = lfilter(truth.C, truth.A, rng.standard_normal(u.size))
    f = 1.0 - case.fit_percent / 100.0
    ratio = f / np.sqrt(1.0 - f * f)          # ||v|| / ||x - mean|| for that fit
    return float(ratio * np.linalg.norm(x - x.mean()) / np.linalg.norm(v))


def draw_input(case, rng):
    """RBS record whose estimation half holds both levels; returns (u, redraws)."""
    for redraws in range(100):
        x = case.physical_input(rng)
        half = x[:x.size // 2]
        if np.ptp(half) > 0:
            return case.model_input(x), redraws
    raise RuntimeError(f'{case.name}: no usable RBS in 100 draws')


def run_case(case, seeds: int, sigma: float, detrend_kind: str = 'none'):
    truth, _ = case.identifiable
    theta = truth.parameters
    z, dfit, redraws, failures, t_fit = [], [], 0, 0, 0.0
    for s in range(seeds):
        rng = np.random.default_rng(s)
        u, r = draw_input(case, rng)
        redraws += r
        y = simulate(truth, u, sigma * rng.standard_normal(u.size))
        if detrend_kind != 'none':          # the thesis's preprocessing (whole record)
            y, _ = detrend(y, detrend_kind)
            u, _ = detrend(u, detrend_kind)
        n = u.size // 2
        t0 = time.perf_counter()
        try:
            m = estimate(y[:n], u[:n], case.orders, case.ts)
        except IdentificationError:
            failures += 1
            continue
        t_fit += time.perf_counter() - t0
        z.append((m.parameters - theta) / np.sqrt(np.diag(m.covariance)))
        dfit.append(fit_percent(y, simulate(m, u)) - fit_percent(y, simulate(truth, u)))
    return np.array(z), np.array(dfit), redraws, failures, t_fit / max(len(z), 1), u.size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seeds', type=int, default=200)
    ap.add_argument('--cases', default=','.join(CASES))
    ap.add_argument('--detrend', choices=('none', 'constant', 'linear'), default='none',
                    help='detrend u and y of the whole record first (thesis: linear)')
    ap.add_argument('--results-dir', default='',
                    help="write ident_accuracy.md/.json here (e.g. docs/results; '' = do not)")
    args = ap.parse_args(argv)
    names = [c.strip() for c in args.cases.split(',') if c.strip()]
    page = ResultsPage(
        'ident_accuracy', 'Identification: Monte Carlo accuracy of the PEM estimators',
        note=f'Models {", ".join(names)}; {args.seeds} seeds per model (seeds 0..'
             f'{args.seeds - 1}), detrend {args.detrend}. Each record follows the thesis '
             'experiment (RBS of 60 s values, the model\'s input transform, sample time and '
             'noise polynomials), with the innovation variance set so that the true model\'s '
             'fit equals the thesis fit; the estimator gets the first half and is scored on '
             'the whole record. Targets: estimates within 3 standard errors for >= 95 % of '
             'seeds; the +-2 sigma interval covers the truth in 90-99 % of seeds; fit within '
             '2 points of the true model\'s fit for >= 95 % of seeds.')
    print(f'# tse_ident accuracy bench: {args.seeds} seeds per model, detrend {args.detrend}, '
          f'load avg {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores\n')
    rows, detail = [], []
    all_ok = True
    for name in names:
        case = CASES[name]
        sigma = noise_sigma(case)
        z, dfit, redraws, failures, t_fit, n = run_case(case, args.seeds, sigma, args.detrend)
        within3 = np.mean(np.abs(z) <= 3.0, axis=0)
        joint3 = np.mean(np.all(np.abs(z) <= 3.0, axis=1))
        cover2 = np.mean(np.abs(z) <= 2.0, axis=0)
        fit_ok = np.mean(np.abs(dfit) <= 2.0)
        ok = within3.min() >= 0.95 and 0.90 <= cover2.min() and cover2.max() <= 0.99 \
            and fit_ok >= 0.95
        all_ok &= ok
        rows.append((name, case.orders.label, n, case.ts, sigma, len(z), redraws, failures,
                     within3.min(), joint3, cover2.min(), cover2.max(), np.mean(cover2),
                     np.max(np.abs(dfit)), np.percentile(np.abs(dfit), 95), fit_ok, t_fit, ok))
        detail.append((name, case, z, cover2, within3))
    hdr = ('| model | structure | N | ts s | sigma_e | seeds | redraws | fail | within 3sd '
           '(min par) | all within 3sd | 2sd cover min | max | mean | |dfit| max | 95th pct '
           '| |dfit|<=2 | fit s | targets |')
    print(hdr)
    print('|' + '---|' * 18)
    cells = []                      # the printed cells, for the results page
    for r in rows:
        cells.append([r[0], r[1], str(r[2]), f'{r[3]:g}', f'{r[4]:.3g}', str(r[5]), str(r[6]),
                      str(r[7]), f'{r[8]:.3f}', f'{r[9]:.3f}', f'{r[10]:.3f}', f'{r[11]:.3f}',
                      f'{r[12]:.3f}', f'{r[13]:.2f}', f'{r[14]:.2f}', f'{r[15]:.3f}',
                      f'{r[16]:.3f}', 'PASS' if r[17] else 'FAIL'])
        print('| ' + ' | '.join(cells[-1]) + ' |')
    print('\n## Per parameter: +-2sd coverage, within 3sd, mean z (bias in sd units)\n')
    print('| model | parameter | truth | coverage 2sd | within 3sd | mean z | sd of z |')
    print('|---|---|---|---|---|---|---|')
    par_cells, par_data = [], []
    for name, case, z, cover2, within3 in detail:
        truth, scale = case.identifiable
        for i, pname in enumerate(truth.parameter_names):
            par_cells.append([name, pname, f'{truth.parameters[i]:.5g}', f'{cover2[i]:.3f}',
                              f'{within3[i]:.3f}', f'{np.mean(z[:, i]):+.3f}',
                              f'{np.std(z[:, i]):.3f}'])
            print('| ' + ' | '.join(par_cells[-1]) + ' |')
            par_data.append({'model': name, 'parameter': pname,
                             'truth': float(truth.parameters[i]),
                             'coverage_2sd': float(cover2[i]), 'within_3sd': float(within3[i]),
                             'mean_z': float(np.mean(z[:, i])), 'sd_z': float(np.std(z[:, i]))})
    notes = ('sigma_e is the innovation s.d. of the simulation (units of the output);'
             ' eq4.14 is scored against its minimum-phase C (root 1.464 mirrored to 0.683).')
    print(f'\nNotes: {notes}')
    verdict = f'ALL TARGETS {"MET" if all_ok else "NOT MET"}'
    print(f'\n{verdict}')
    if args.results_dir:
        keys = ('model', 'structure', 'N', 'ts_s', 'sigma_e', 'seeds', 'redraws', 'failures',
                'within_3sd_min_par', 'all_within_3sd', 'cover_2sd_min', 'cover_2sd_max',
                'cover_2sd_mean', 'abs_dfit_max', 'abs_dfit_95th_pct', 'abs_dfit_le_2',
                'fit_s', 'targets_met')
        data = {'seeds': args.seeds, 'detrend': args.detrend, 'cases': names,
                'models': [{k: (v.item() if isinstance(v, np.generic) else v)
                            for k, v in zip(keys, r)} for r in rows],
                'parameters': par_data, 'all_targets_met': bool(all_ok)}
        page.table(['model', 'structure', 'N', 'ts s', 'sigma_e', 'seeds', 'redraws', 'fail',
                    'within 3sd (min par)', 'all within 3sd', '2sd cover min',
                    '2sd cover max', '2sd cover mean', '|dfit| max', '|dfit| 95th pct',
                    '|dfit|<=2', 'fit s', 'targets'], cells,
                   caption='Per model (the PASS/FAIL column applies all three targets).')
        page.table(['model', 'parameter', 'truth', 'coverage 2sd', 'within 3sd', 'mean z',
                    'sd of z'], par_cells,
                   caption='Per parameter: +-2sd coverage, within 3sd, mean z (bias in sd '
                           'units).')
        page.text(f'Notes: {notes}')
        page.text(f'**{verdict}**')
        print(f'results: {page.write(args.results_dir, data)}')
    return 0 if all_ok else 1


if __name__ == '__main__':
    sys.exit(main())
