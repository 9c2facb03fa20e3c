"""Measure the cost of one ExtruderPlant.step() (target < 100 us, for 100x real time).

Run: .venv/bin/python bench/bench_plant_core.py [--steps N] [--repeats R]
Prints microseconds per step for each packaged profile with noise on and off (best and median
of R repeats of N steps, CPU time of this process, so other load on the machine counts less).
"""
from __future__ import annotations

import argparse
import statistics
import time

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
    args = ap.parse_args()
    print(f'{"profile":<12} {"noise":<6} {"best us/step":>13} {"median us/step":>15}')
    for profile in ('thesis_ch6', 'thesis_ch7'):
        for noise in (True, False):
            best, med = bench(profile, noise, args.steps, args.repeats)
            print(f'{profile:<12} {str(noise):<6} {best:13.1f} {med:15.1f}')


if __name__ == '__main__':
    main()
