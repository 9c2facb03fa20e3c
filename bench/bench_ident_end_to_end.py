"""Identification end to end on the full node graph: RBS runs, fits, 2x2 model, MPC scenarios.

Runs (each node its own process, accelerated sim time; :mod:`tse_ident.end_to_end`):

1. ``rbs_speed`` (120 values 120/160 rpm, 1 min each, band 0.08) and ``rbs_feed`` (150 values
   4/8 kg/h, band 0.06) on graph ``ident_excitation``; the report of each fits its channels
   from the bag (thesis preprocessing, first half for estimation);
2. the combiner writes ONE tse-model/1 file G = [[g11, g12], [0, g22]] and builds the MPC on it;
3. ``tm_step`` and ``pm_step`` with the MPC on the identified model and on ``thesis_ch6``,
   same seeds.

Prints: fit per channel (eq. 4.8 on the whole record and on the second half), identified vs
thesis gains (eq. 6.5-6.8), IAE identified vs thesis per scenario with the ratio (target
<= 1.2), wall times. Everything measured in this run; ``e2e.json`` in the output directory
holds all numbers, ``--figures DIR`` copies the identification figures and draws the
closed-loop comparison (``ident_*.png``).

Usage::

    .venv/bin/python bench/bench_ident_end_to_end.py [--rtf 100] [--closed-loop-rtf 20]
        [--seeds 2] [--out runs/bench_e2e] [--figures docs/figures]
        [--reuse SPEED_RUN FEED_RUN]       # take the fits of finished excitation runs
        [--results-dir DIR]

With ``--results-dir docs/results`` it also writes ``ident_end_to_end.md`` and
``ident_end_to_end.json`` there (:mod:`tse_bringup.results_page`); the figures of
``--figures`` are linked from the page (copied next to it when ``--figures`` is not inside
the results directory).

The full run takes about 2.5 h of sim time of excitation (x100: ~5 min wall when the
simulator keeps up) plus 4 x seeds closed-loop runs of 15 min sim (x20: ~55 s wall each).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

from tse_bringup.results_page import ResultsPage  # noqa: E402
from tse_ident.end_to_end import (EndToEndSettings, comparison_figure,  # noqa: E402
                                  format_table, run_end_to_end)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rtf', type=float, default=100.0, help='excitation real-time factor')
    ap.add_argument('--closed-loop-rtf', type=float, default=20.0,
                    help='closed-loop real-time factor (default 20: at the scenarios\' 50 a '
                    'loaded 2-core machine starves the MPC node of measurements, which then '
                    'dominates the IAE difference)')
    ap.add_argument('--seeds', type=int, default=2, help='closed-loop seeds 0..N-1')
    ap.add_argument('--excitation-seed', type=int, default=0)
    ap.add_argument('--out', type=Path, default=Path('runs') / 'bench_e2e')
    ap.add_argument('--figures', type=Path, default=None,
                    help='write ident_*.png here (e.g. docs/figures)')
    ap.add_argument('--reuse', nargs=2, type=Path, default=None,
                    metavar=('SPEED_RUN', 'FEED_RUN'),
                    help='reuse finished rbs_speed / rbs_feed run directories')
    ap.add_argument('--delays', choices=('physics', 'search'), default='physics',
                    help="the model file's dead times: the thesis's or the ARX delay search's")
    ap.add_argument('--progress', action='store_true', help='progress bars of the runs')
    ap.add_argument('--results-dir', default='',
                    help="write ident_end_to_end.md/.json here (e.g. docs/results; '' = do not)")
    args = ap.parse_args(argv)
    page = ResultsPage(
        'ident_end_to_end', 'Identification end to end on the node graph',
        note=('Excitation runs `rbs_speed` (120 values 120/160 rpm, 1 min each, band 0.08) and '
              '`rbs_feed` (150 values 4/8 kg/h, band 0.06) on graph `ident_excitation` at '
              f'x{args.rtf:g}, plant seed {args.excitation_seed}'
              + (' (fits reused from finished runs)' if args.reuse else '') +
              '; each fits its channels from the bag (thesis preprocessing, first half for '
              f'estimation, {"searched" if args.delays == "search" else "the thesis"} dead '
              'times); the 2x2 model G = [[g11, g12], [0, g22]] is combined into one '
              'model file and the MPC built on it; `tm_step` and `pm_step` then run with the '
              'MPC on the identified model and on `thesis_ch6` at '
              f'x{args.closed_loop_rtf:g}, seed(s) {", ".join(map(str, range(args.seeds)))} '
              '(the same for both models). '
              'Target: IAE of the stepped variable with the identified model <= 1.2 x that '
              'with the thesis model.'))

    out = args.out.resolve() / time.strftime('%Y%m%d-%H%M%S')
    settings = EndToEndSettings(out_dir=out, excitation_rtf=args.rtf,
                                closed_loop_rtf=args.closed_loop_rtf,
                                seeds=tuple(range(args.seeds)),
                                excitation_seed=args.excitation_seed,
                                reuse_runs=tuple(args.reuse) if args.reuse else None,
                                delays=args.delays)
    t0 = time.monotonic()
    result = run_end_to_end(settings, progress=args.progress)
    total = time.monotonic() - t0
    print(f'bench_ident_end_to_end: out {out}')
    print(f'load average at the end: {", ".join(f"{x:.2f}" for x in os.getloadavg())} '
          f'({os.cpu_count()} cores)')
    print()
    print(format_table(result))
    print()
    print(f'model file: {result["model_file"]}')
    print(f'total wall time: {total:.1f} s')
    figures: list[tuple[Path, str]] = []
    if args.figures:
        args.figures.mkdir(parents=True, exist_ok=True)
        for key, name in (('speed', 'rbs_speed'), ('feed', 'rbs_feed')):
            src = Path(result['excitation'][key]['run_dir']) / f'{name}_ident.png'
            dst = args.figures / f'ident_{name}.png'
            shutil.copyfile(src, dst)
            print(f'figure: {dst}')
            figures.append((dst, f'{name}: identification'))
        for key in ('tm_speed', 'pm_feed'):
            run = result['excitation']['speed' if key == 'tm_speed' else 'feed']['run_dir']
            for kind in ('step', 'residuals'):
                src = Path(run) / 'ident' / key / f'{kind}.png'
                dst = args.figures / f'ident_{key}_{kind}.png'
                shutil.copyfile(src, dst)
                print(f'figure: {dst}')
                figures.append((dst, f'{key}: {kind}'))
        if result.get('closed_loop'):
            dst = comparison_figure(result, args.figures / 'ident_mpc_comparison.png')
            print(f'figure: {dst}')
            figures.append((Path(dst), 'closed loop, MPC on the identified vs the thesis model'))
    ok = all(c['target_met'] for c in result.get('comparison', {}).values())
    if args.results_dir:
        write_page(page, result, total, ok, figures, Path(args.results_dir))
    return 0 if ok else 1


def write_page(page: ResultsPage, result: dict, total: float, ok: bool,
               figures: list[tuple[Path, str]], out_dir: Path) -> None:
    """The tables of :func:`format_table` (same figures, same rounding) on the results page."""
    page.table(['channel', 'model', 'fit %', '2nd half fit %', 'thesis fit %', 'gain',
                'thesis gain', 'ratio', 'in G'],
               [[k, g['model'], f'{g["fit_percent"]:.1f}', f'{g["fit_validation_percent"]:.1f}',
                 f'{g["thesis_fit_percent"]:.0f}', f'{g["gain"]:.4g}', f'{g["thesis_gain"]:.4g}',
                 f'{g["gain_ratio"]:.3f}', 'yes' if g['in_mpc'] else 'no']
                for k, g in result.get('gains', {}).items()],
               caption='Identification (estimation: first half; fit % eq. 4.8 on the whole '
                       'record / on the second half).')
    page.table(['run', 'sim s', 'wall s', 'factor', 'wall s with start-up and report'],
               [[e['scenario'], f'{e["sim_time_s"]:.0f}', f'{e["wall_time_s"]:.1f}',
                 f'x{e["sim_time_s"] / e["wall_time_s"]:.1f}',
                 'reused run' if e.get('reused') else f'{e["total_wall_s"]:.1f}']
                for e in result.get('excitation', {}).values()],
               caption='Excitation runs, wall times.')
    cl = [[scen, m, str(len(rows)), f'{sum(r["total_wall_s"] for r in rows):.1f}']
          for scen, per_model in result.get('closed_loop', {}).items()
          for m, rows in per_model.items()]
    if cl:
        page.table(['scenario', 'model', 'runs', 'wall s'], cl,
                   caption='Closed-loop runs, wall times.')
    if result.get('comparison'):
        rows = []
        for scen, c in result['comparison'].items():
            other = 'P_m' if c['cv'] == 'T_m' else 'T_m'
            rows.append([scen, c['cv'], f'{c["iae_thesis"]:.2f}', f'{c["iae_identified"]:.2f}',
                         f'{c["ratio"]:.3f}', 'met' if c['target_met'] else 'NOT met', other,
                         f'{c[f"iae_{other}_thesis"]:.1f} / {c[f"iae_{other}_identified"]:.1f}'])
        page.table(['scenario', 'CV', 'IAE thesis', 'IAE ident.', 'ratio', 'target <= 1.2',
                    'other CV', 'other CV IAE thesis / ident.'], rows,
                   caption='Closed loop, MPC on the identified vs the thesis model (same seeds; '
                           'IAE over the run from the enable).')
    page.text(f'Model file: `{result["model_file"]}`. Total wall time: {total:.1f} s.')
    for path, alt in figures:
        if not path.resolve().is_relative_to(out_dir.resolve()):
            out_dir.mkdir(parents=True, exist_ok=True)
            path = Path(shutil.copy(path, out_dir / path.name))
        page.figure(path, alt, out_dir)
    print(f'results: {page.write(out_dir, result)}')


if __name__ == '__main__':
    sys.exit(main())
