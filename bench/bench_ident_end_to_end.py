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
    ap.add_argument('--progress', action='store_true', help='progress bars of the runs')
    args = ap.parse_args(argv)

    out = args.out.resolve() / time.strftime('%Y%m%d-%H%M%S')
    settings = EndToEndSettings(out_dir=out, excitation_rtf=args.rtf,
                                closed_loop_rtf=args.closed_loop_rtf,
                                seeds=tuple(range(args.seeds)),
                                excitation_seed=args.excitation_seed,
                                reuse_runs=tuple(args.reuse) if args.reuse else None)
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
    if args.figures:
        args.figures.mkdir(parents=True, exist_ok=True)
        for key, name in (('speed', 'rbs_speed'), ('feed', 'rbs_feed')):
            src = Path(result['excitation'][key]['run_dir']) / f'{name}_ident.png'
            dst = args.figures / f'ident_{name}.png'
            shutil.copyfile(src, dst)
            print(f'figure: {dst}')
        for key in ('tm_speed', 'pm_feed'):
            run = result['excitation']['speed' if key == 'tm_speed' else 'feed']['run_dir']
            for kind in ('step', 'residuals'):
                src = Path(run) / 'ident' / key / f'{kind}.png'
                dst = args.figures / f'ident_{key}_{kind}.png'
                shutil.copyfile(src, dst)
                print(f'figure: {dst}')
        if result.get('closed_loop'):
            dst = comparison_figure(result, args.figures / 'ident_mpc_comparison.png')
            print(f'figure: {dst}')
    ok = all(c['target_met'] for c in result.get('comparison', {}).values())
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
