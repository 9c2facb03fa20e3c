#!/usr/bin/env python3
"""Monte-Carlo robustness of the ch. 7 controllers: plants drawn from Table 7.1's standard errors.

N plants are drawn (:mod:`tse_mpc.local_model_draws`): the simulator's eq. 7.3 plant
(``thesis_ch7``) with every regime's (beta, gamma) drawn around the fit of Table 7.1 with its
standard errors (independent normals: the thesis gives no covariance, so the static gains
spread wider than the fit's own uncertainty), draws that are not stable rejected and counted.
On each plant the n-PI and the shipped n-MPC (``nmpc_global``, graph
``closed_loop_nmpc_global``) run the ``speed_range`` staircase on their nominal models, the
same plant seed on every draw (so the draws differ by the model only), through the nodes' loop
code (:func:`bench_mismatch.run_ch7`: :func:`tse_mpc.closed_loop.run_closed_loop`, violations
counted on what the plant applied and measured). Per draw: IAE, TV(N), violations of both and
issue 15's target (n-MPC IAE <= 1.10 x the n-PI's on the same plant, TV(N) <= a third, zero
violations); the fraction of draws meeting each; a run that raises is reported as failed,
never dropped. The speed of each run (sim s per wall s, one core) is printed: the target is
500x real time. Prints a line per draw; writes ``robustness_ch7.md/.json`` and a figure with
``--results-dir``.

Usage::

    .venv/bin/python bench/bench_robustness_ch7.py [--draws 20] [--seed 0] [--draw-seed 1]
        [--hold 900] [--settle 600] [--results-dir docs/results]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import bench_mismatch as mm  # noqa: E402
from tse_bringup.results_page import ResultsPage  # noqa: E402
from tse_mpc.local_model_draws import (LocalModelDraw, draw_local_models,  # noqa: E402
                                       load_local_uncertainty)
from tse_sim.mismatch_set import PlantVariant  # noqa: E402

PAGE = 'robustness_ch7'
CONTROLLERS = (mm.NPI, mm.SHIPPED_NMPC)


def draw_variant(draw: LocalModelDraw) -> PlantVariant:
    """The ``thesis_ch7`` plant with the drawn local models."""
    return PlantVariant(f'draw{draw.index}', 7, f'eq. 7.3, Table 7.1 drawn (draw {draw.index})',
                        'thesis_ch7', {'melt_temperature.multimodel.beta': list(draw.beta),
                                       'melt_temperature.multimodel.gamma': list(draw.gamma)},
                        kind='eq73')


def run_draw(draw: LocalModelDraw, args: argparse.Namespace) -> dict:
    """Both controllers on one drawn plant; the verdict and figures (or why it failed)."""
    pv = draw_variant(draw)
    results, failed = {}, {}
    for c in CONTROLLERS:
        try:
            results[(c, pv.name)] = mm.run_ch7(c, pv, args.seed, args.hold, args.settle)
        except Exception as exc:     # reported as a failed run, never dropped
            failed[c] = f'{type(exc).__name__}: {exc}'
            traceback.print_exc()
    out = {'draw': draw.index, 'gains': draw.gains(), 'beta': draw.beta, 'gamma': draw.gamma,
           'failed': failed, 'runs': {c: r for (c, _), r in results.items()}}
    if failed:
        out.update(met=False, text='failed: ' + '; '.join(f'{c}: {m}' for c, m in
                                                          failed.items()))
        return out
    ok, text = mm.ch7_verdict(results, pv.name)
    g, p = results[(mm.SHIPPED_NMPC, pv.name)], results[(mm.NPI, pv.name)]
    out.update(met=bool(ok), text=text, iae_ratio=g['iae'] / p['iae'],
               tv_ratio=g['tv_n'] / p['tv_n'])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--draws', type=int, default=20, help='plants drawn')
    ap.add_argument('--seed', type=int, default=0, help='plant noise seed (every draw)')
    ap.add_argument('--draw-seed', type=int, default=1, help='seed of the draws')
    ap.add_argument('--hold', type=float, default=900.0, help='speed_range tread (s)')
    ap.add_argument('--settle', type=float, default=600.0, help='speed_range first tread (s)')
    ap.add_argument('--results-dir', default='',
                    help=f"write {PAGE}.md/.json and {PAGE}.png here ('' = do not)")
    args = ap.parse_args(argv)
    page = ResultsPage(PAGE, 'ch. 7 controllers on plants drawn from Table 7.1 (Monte Carlo, '
                             'pure Python)', note=_note(args))
    unc = load_local_uncertainty()
    draws = draw_local_models(unc, args.draws, np.random.default_rng(args.draw_seed))
    rows, runs, speeds = [], [], {c: [] for c in CONTROLLERS}
    sim_s = mm.speed_range_staircase(hold_s=args.hold, settle_s=args.settle).duration_s
    nominal = LocalModelDraw(-1, unc.beta, unc.gamma).gains()
    rejected = [d for d in draws if d.rejected]
    for d in rejected:
        print(f'[draw {d.index}] rejected: {d.rejected}', flush=True)
    accepted = [d for d in draws if not d.rejected]
    for k, d in enumerate(accepted, 1):
        t0 = time.perf_counter()
        r = run_draw(d, args)
        runs.append(r)
        for c, run in r['runs'].items():
            speeds[c].append(sim_s / run['wall_s'])
        rows.append(_row(d, r, unc.ts_s))
        print(f'[draw {k}/{len(accepted)}] ' + ' | '.join(str(x) for x in rows[-1])
              + f'  [{time.perf_counter() - t0:.1f} s]', flush=True)
    summary = _summary(runs, len(draws), len(rejected))
    for line in summary:
        print(' | '.join(str(x) for x in line))
    speed_rows = [[c, len(v), f'{min(v):.0f}' if v else '—', f'{np.median(v):.0f}' if v else '—',
                   'MET' if v and min(v) >= 500 else 'NOT MET'] for c, v in speeds.items()]
    for line in speed_rows:
        print('speed: ' + ' | '.join(str(x) for x in line))
    if args.results_dir:
        page.table(['target', 'draws meeting it', 'of', 'fraction'], summary,
                   caption=f'{len(draws)} plants drawn, {len(rejected)} rejected (not '
                           f'stable); targets over the accepted draws, a failed run counts '
                           f'as not met.')
        page.text('Nominal static gains K_i = gamma_i / (1 + beta_i): '
                  + ' / '.join(f'{k:.3f}' for k in nominal) + ' degC/rpm.')
        page.table(HEADER, rows, caption='Per draw: the drawn local static gains and time '
                                         'constants, both controllers\' IAE, TV(N) and '
                                         'violations, the verdict.')
        page.table(['controller', 'runs', 'slowest x real time', 'median x real time',
                    'target >= 500x'], speed_rows,
                   caption=f'Speed of one run ({sim_s:.0f} s of sim time) on one core, sim s '
                           f'per wall s.')
        if rejected:
            page.table(['draw', 'why rejected'], [[d.index, d.rejected] for d in rejected])
        png = Path(args.results_dir) / f'{PAGE}.png'
        _figure(runs, nominal, png)
        page.figure(png, 'IAE and TV(N) ratios per draw', args.results_dir)
        print(f'results: {page.write(args.results_dir, {"runs": runs, "rejected": [vars(d) for d in rejected], "speed_x_real_time": speeds})}')
    return 0


HEADER = ['draw', 'K1 / K2 / K3 degC/rpm', 'tau1 / tau2 / tau3 s', 'n-PI IAE °C·s',
          'n-MPC IAE °C·s', 'IAE ratio', 'n-PI TV(N) rpm', 'n-MPC TV(N) rpm', 'TV ratio',
          'violations n-PI / n-MPC', 'verdict']


def _row(d: LocalModelDraw, r: dict, ts_s: float) -> list:
    k = ' / '.join(f'{g:.3f}' for g in d.gains())
    tau = ' / '.join(f'{t:.1f}' for t in d.time_constants_s(ts_s))
    if r['failed']:
        return [d.index, k, tau, '—', '—', '—', '—', '—', '—', '—', r['text']]
    p, g = r['runs'][mm.NPI], r['runs'][mm.SHIPPED_NMPC]
    return [d.index, k, tau, f'{p["iae"]:.1f}', f'{g["iae"]:.1f}', f'{r["iae_ratio"]:.2f}',
            f'{p["tv_n"]:.1f}', f'{g["tv_n"]:.1f}', f'{r["tv_ratio"]:.2f}',
            f'{p["violations"]} / {g["violations"]}', 'met' if r['met'] else 'NOT met']


def _summary(runs: list[dict], n_drawn: int, n_rejected: int) -> list[list]:
    n = len(runs)

    def count(pred) -> list:
        m = sum(1 for r in runs if not r['failed'] and pred(r))
        return [m, n, f'{m / n:.2f}' if n else '—']

    return [
        ['n-MPC IAE <= 1.10 x n-PI IAE', *count(lambda r: r['iae_ratio'] <= mm.IAE_MARGIN)],
        ['n-MPC TV(N) <= n-PI TV(N) / 3', *count(lambda r: r['tv_ratio'] <= mm.TV_FRACTION)],
        ['n-MPC zero violations', *count(lambda r: r['runs'][mm.SHIPPED_NMPC]['violations']
                                         == 0)],
        ['n-PI zero violations', *count(lambda r: r['runs'][mm.NPI]['violations'] == 0)],
        ['all of issue 15 (n-MPC)', *count(lambda r: r['met'])],
        ['runs failed (either controller)', sum(1 for r in runs if r['failed']), n, '—'],
    ]


def _figure(runs: list[dict], nominal: tuple[float, ...], path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    ok = [r for r in runs if not r['failed']]
    k_mean = [float(np.mean(np.array(r['gains']) / np.array(nominal))) for r in ok]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for a, key, limit, label in ((ax[0], 'iae_ratio', mm.IAE_MARGIN, 'IAE n-MPC / n-PI'),
                                 (ax[1], 'tv_ratio', mm.TV_FRACTION, 'TV(N) n-MPC / n-PI')):
        a.scatter(k_mean, [r[key] for r in ok], c=['tab:green' if r['met'] else 'tab:red'
                                                   for r in ok])
        a.axhline(limit, color='k', ls='--', lw=1, label=f'target {limit:.2f}')
        a.set_xlabel('mean drawn static gain / nominal')
        a.set_ylabel(label)
        a.legend()
        a.grid(alpha=0.3)
    fig.suptitle('speed_range on plants drawn from Table 7.1 (green: issue 15 target met)')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _note(args: argparse.Namespace) -> str:
    return (f'{args.draws} plants drawn (draw seed {args.draw_seed}) by '
            f'`tse_mpc.local_model_draws`: `thesis_ch7` (eq. 7.3) with every regime\'s beta and '
            f'gamma drawn from independent normals with Table 7.1\'s standard errors (no '
            f'covariance in the thesis, so the gains spread wider than the fit\'s own '
            f'uncertainty: 7 / 7 / 10 % at 1 sigma). Controllers on their nominal models: '
            f'`{mm.NPI}` and `{mm.SHIPPED_NMPC}` (tuning of graph `closed_loop_nmpc_global`); '
            f'`speed_range` (first tread {args.settle:.0f} s, treads {args.hold:.0f} s), plant '
            f'seed {args.seed} on every draw, through `bench_mismatch.run_ch7` (the nodes\' '
            f'loop code; violations counted on what the plant applied and measured). Target '
            f'(issue 15): n-MPC IAE <= 1.10 x the n-PI\'s on the same plant, TV(N) <= a '
            f'third, zero violations. Nothing was tuned on these draws.')


if __name__ == '__main__':
    sys.exit(main())
