"""Speed of the robustness runner, and the identification fits its real run draws from.

``speed``: one ``tm_step`` run (900 s sim) of :func:`tse_mpc.robustness.run_scenario_loop`
(the MPC on ``thesis_ch6`` against :class:`tse_mpc.robustness.LtiPlant` at 0.1 s, sensor noise
on) after a warm-up run, repeated; prints sim seconds per wall second (target >= 500x on one
core) with the controller set-up counted apart, and with ``--profile`` the cProfile top list.

``make-fit DIR``: the thesis's two RBS experiments (sec. 4.5.3: screw speed, 120 values
120/160 rpm held 1 min, band [0, 0.08]; sec. 5.3: feed, 150 values 4/8 kg/h, band [0, 0.06])
on :class:`tse_sim.plant.ExtruderPlant` (``thesis_ch6``, all noise and disturbances on,
0.1 s step) in pure Python, written as CSV at 10 Hz, then ``tse-ident fit`` on each (eq. 4.13's
ARMAX(2,2,2,1) of T_m on N^1.8; eq. 5.4's P_m on F, ARMAX(2,2,1) with nk = 25): ``DIR/tm.json``
and ``DIR/pm.json`` carry the fits' covariances for ``tse scenario tm_step --robustness N
--model DIR/tm.json --model DIR/pm.json``. ``bench/robustness_fit/{tm,pm}.json`` are those
fits (``make-fit bench/robustness_fit``, the CSVs left out), the ones
``docs/results/robustness_tm_step_mpc.md`` was written from. The ROS route (``tse scenario rbs_speed``, then
``tse-ident fit`` on the bag, docs/identification.md) gives the same kind of file.

Usage::

    .venv/bin/python bench/bench_robustness.py speed [--repeats 3] [--profile]
    .venv/bin/python bench/bench_robustness.py make-fit DIR [--seed 0]
"""
from __future__ import annotations

import argparse
import cProfile
import csv
import os
from pathlib import Path
import pstats
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402


def speed(repeats: int, profile: bool) -> None:
    from tse_mpc import robustness as rb
    from tse_mpc.model_file import load_model_file

    nom = load_model_file('thesis_ch6')
    sc = rb.SCENARIOS['tm_step']
    rates = []
    for i in range(repeats + 1):
        t0 = time.perf_counter()
        plant = rb.LtiPlant(nom, rng=np.random.default_rng(i))
        ctrl = rb.make_controller('mpc', nom)
        setup = time.perf_counter() - t0
        m = rb.run_scenario_loop(plant, ctrl, sc)
        total = time.perf_counter() - t0
        rate = m['sim_s'] / total
        tag = 'warm-up' if i == 0 else f'run {i}'
        print(f'{tag:>8}: {m["sim_s"]:.0f} s sim in {total:.3f} s wall (set-up {setup:.3f} s, '
              f'loop {m["loop_wall_s"]:.3f} s, metrics {m["wall_s"] - m["loop_wall_s"]:.3f} s)'
              f' = {rate:.0f}x real time; targets {m["targets_met"]}', flush=True)
        if i:
            rates.append(rate)
    print(f'tm_step, one core: median {np.median(rates):.0f}x real time '
          f'(min {min(rates):.0f}x, max {max(rates):.0f}x over {repeats} runs; target 500x)')
    if profile:
        plant = rb.LtiPlant(nom)
        ctrl = rb.make_controller('mpc', nom)
        prof = cProfile.Profile()
        prof.runcall(rb.run_scenario_loop, plant, ctrl, sc)
        pstats.Stats(prof).sort_stats('tottime').print_stats(15)


def _rbs_run(values: np.ndarray, hold_s: float, which: int, seed: int, path: Path) -> None:
    """Nominal 60 s, the RBS, 120 s at nominal; CSV of t, N, F, T_m, P_m at 10 Hz."""
    from tse_sim.plant import Commands, ExtruderPlant
    from tse_sim.profile import load_profile

    plant = ExtruderPlant(load_profile('thesis_ch6'), seed=seed, dt_s=0.1)
    plant.reset()
    nominal = (140.0, 6.0)
    sched = [nominal] * 600
    for v in values:
        c = list(nominal)
        c[which] = float(v)
        sched += [tuple(c)] * int(round(hold_s * 10))
    sched += [nominal] * 1200
    with open(path, 'w', newline='') as fh:
        w = csv.writer(fh)
        w.writerow(['t', 'drive/screw_speed', 'feeder/feed_rate', 'die/melt_temperature',
                    'die/melt_pressure'])
        for n, f in sched:
            m = plant.step(Commands(n, f))

            def cell(v):
                return '' if v is None else f'{v:.6g}'
            w.writerow([f'{m.time_s:.1f}', cell(m.screw_speed_rpm), cell(m.feed_rate_kg_h),
                        cell(m.die_melt_temperature_c), cell(m.die_melt_pressure_psi)])


def make_fit(out: Path, seed: int) -> None:
    from tse_ident.cli import main as ident_main
    from tse_ident.excitation_design import rbs

    out.mkdir(parents=True, exist_ok=True)
    speed_seq = rbs(120, (0.0, 0.08), (120.0, 160.0), 60.0, rng=np.random.default_rng(2))
    feed_seq = rbs(150, (0.0, 0.06), (4.0, 8.0), 60.0, rng=np.random.default_rng(2))
    t0 = time.perf_counter()
    _rbs_run(np.asarray(speed_seq.values), 60.0, 0, seed, out / 'rbs_speed.csv')
    _rbs_run(np.asarray(feed_seq.values), 60.0, 1, seed + 1, out / 'rbs_feed.csv')
    print(f'RBS records in {time.perf_counter() - t0:.1f} s: {out}/rbs_speed.csv, '
          f'{out}/rbs_feed.csv', flush=True)
    tm = ['fit', str(out / 'rbs_speed.csv'), '--input', 'drive/screw_speed', '--output',
          'die/melt_temperature', '--transform', 'N**1.8', '--ts', '1', '--structure', 'armax',
          '--na', '2', '--nb', '2', '--nc', '2', '--nk', '1', '--save', str(out / 'tm.json')]
    pm = ['fit', str(out / 'rbs_feed.csv'), '--input', 'feeder/feed_rate', '--output',
          'die/melt_pressure', '--ts', '1', '--structure', 'armax', '--na', '2', '--nb', '2',
          '--nc', '1', '--nk', '25', '--save', str(out / 'pm.json')]
    for cmd in (tm, pm):
        print('tse-ident ' + ' '.join(cmd), flush=True)
        rc = ident_main(cmd)
        if rc:
            raise SystemExit(rc)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest='cmd', required=True)
    s = sub.add_parser('speed')
    s.add_argument('--repeats', type=int, default=3)
    s.add_argument('--profile', action='store_true')
    f = sub.add_parser('make-fit')
    f.add_argument('dir', type=Path)
    f.add_argument('--seed', type=int, default=0)
    args = ap.parse_args()
    if args.cmd == 'speed':
        speed(args.repeats, args.profile)
    else:
        make_fit(args.dir, args.seed)


if __name__ == '__main__':
    main()
