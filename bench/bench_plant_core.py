"""Measure the cost of one ExtruderPlant.step() (target < 100 us, for 100x real time).

Run: .venv/bin/python bench/bench_plant_core.py [--steps N] [--repeats R] [--results-dir DIR]
Prints microseconds per step for each packaged profile with noise on and off (best and median
of R repeats of N steps, CPU time of this process, so other load on the machine counts less).
With ``--results-dir docs/results`` it also writes ``plant_core.md`` and ``plant_core.json``
there (:mod:`tse_bringup.results_page`).
"""
from __future__ import annotations

import argparse
import statistics
import time

from tse_bringup.results_page import ResultsPage
from tse_sim.plant import Commands, ExtruderPlant
from tse_sim.profile import load_profile


def bench(profile: str, noise: bool, steps: int, repeats: int) -> tuple[float, float]:
    plant = ExtruderPlant(load_profile(profile), seed=1, noise=noise)
    cmds = [Commands(139.0 + 10.0 * ((k // 600) % 2), 6.0 + ((k // 900) % 2))
            for k in range(steps)]
    for c in cmds[:1000]:
        plant.step(c)
    per_step = []
    for _ in range(repeats):
        t0 = time.process_time()
        for c in cmds:
            plant.step(c)
        per_step.append((time.process_time() - t0) / steps * 1e6)
    return min(per_step), statistics.median(per_step)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--steps', type=int, default=20000)
    ap.add_argument('--repeats', type=int, default=5)
    ap.add_argument('--results-dir', default='',
                    help="write plant_core.md/.json here (e.g. docs/results; '' = do not)")
    args = ap.parse_args()
    page = ResultsPage('plant_core', 'Plant simulator: CPU time per step',
                       note=f'`ExtruderPlant.step()` (0.1 s of sim time), CPU time of the bench '
                            f'process, best / median of {args.repeats} x {args.steps} steps. '
                            'Target: below 100 µs, for 100x real time.')
    print(f'{"profile":<12} {"noise":<6} {"best us/step":>13} {"median us/step":>15}')
    rows, data = [], {}
    for profile in ('thesis_ch6', 'thesis_ch7'):
        for noise in (True, False):
            best, med = bench(profile, noise, args.steps, args.repeats)
            print(f'{profile:<12} {str(noise):<6} {best:13.1f} {med:15.1f}')
            rows.append([profile, 'on' if noise else 'off', round(best, 1), round(med, 1)])
            data[f'{profile}/noise_{"on" if noise else "off"}'] = {'best_us': best,
                                                                   'median_us': med}
    if args.results_dir:
        page.table(['profile', 'noise', 'best (µs/step)', 'median (µs/step)'], rows)
        print(f'results: {page.write(args.results_dir, data)}')


if __name__ == '__main__':
    main()
