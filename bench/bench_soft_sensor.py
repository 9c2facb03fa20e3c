"""Melt-index soft sensor: identified on one simulated day, judged on others.

Run: .venv/bin/python bench/bench_soft_sensor.py [--train-seed 100] [--train-hours 24]
     [--seeds 1 2] [--hours 24] [--save-model FILE] [--results-dir DIR] [--jobs 2]

1. **Training run** (``--train-seed``): the ch. 6 plant with its material and lab, open loop:
   the operator changes the blend every 2 h (a new level in 0.3..0.7), the screw speed every
   37 min (125..155 rpm) and the feed every 53 min (5..7 kg/h); the lab takes a container
   every 30 min (result 20 min later). The soft sensor is fitted on that record with the
   toolbox (:func:`tse_ident.soft_sensor_fit.fit_soft_sensor_report`, the code of
   ``tse-ident softsensor``); ``--save-model`` writes the file the node ships with.
2. **Evaluation runs** (``--seeds``, other plants' noise and other lab samples): a day with two
   grade changes, 30 -> 70 % HDPE1 at 6 h and back at 15 h, the MPC in AUTO holding the
   recipe's T_m and P_m (node defaults), the blend stepped by the recipe; the soft sensor
   (fitted file, node defaults, bias update from the lab) against the simulator's true die
   MI, and against what an operator without it has: the last lab result, held.
   Target (issue 12): soft-sensor RMSE below half the RMSE of the held lab value.

The profile's T_m heat-loss drift (-0.5 degC/h, unbounded) is switched off for these day-long
runs: in 24 h it would take T_m 12 degC down and the MPC's screw speed to its bound; the
hour-scale wander stays on.  With ``--results-dir docs/results`` it writes ``soft_sensor.md``
/ ``.json`` and the figure of the first seed.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from tse_bringup.results_page import ResultsPage  # noqa: E402
from tse_ident.soft_sensor_fit import fit_soft_sensor_report, write_soft_sensor_file  # noqa
from tse_mpc.quality_metrics import estimate_rmse, wire_checks  # noqa: E402
from tse_mpc.quality_study import (GradeChange, MPC_LIMITS, grade_of,  # noqa: E402
                                   run_grade_changes)
from tse_sim.lab_samples import LabSampler  # noqa: E402
from tse_sim.plant import Commands, ExtruderPlant  # noqa: E402
from tse_sim.profile import load_profile  # noqa: E402

NO_DRIFT = {'noise': {'drift': {'enabled': False}}}
T_ENABLE_S = 600.0


def make_plant(seed: int) -> ExtruderPlant:
    """The ch. 6 plant with its material section, heat-loss drift off (module docstring)."""
    return ExtruderPlant(load_profile('thesis_ch6', overrides=NO_DRIFT), seed=seed)


def make_lab(seed: int) -> LabSampler:
    """The simulated lab: a container every 30 min, result 20 min later, +-3 % (2 sigma)."""
    return LabSampler(rng=np.random.default_rng([seed, 7]))


def training_record(seed: int, hours: float, progress: bool = True) -> dict:
    """The open-loop training day (module docstring): 10 Hz arrays and the lab results."""
    plant = make_plant(seed)
    lab = make_lab(seed)
    rng = np.random.default_rng([seed, 11])
    n_steps = int(round(hours * 3600.0 / plant.dt_s))
    out = {k: np.empty(n_steps) for k in ('t', 'tm', 'pm', 'n', 'f')}
    plant.reset()
    n_cmd, f_cmd, w_cmd = 139.0, 6.0, 0.5
    results = []
    for i in range(n_steps):
        t = i * plant.dt_s
        if i % int(7200 / plant.dt_s) == 0:
            w_cmd = float(rng.uniform(0.3, 0.7))
        if i % int(2220 / plant.dt_s) == 0 and i:
            n_cmd = float(rng.uniform(125.0, 155.0))
        if i % int(3180 / plant.dt_s) == 0 and i:
            f_cmd = float(rng.uniform(5.0, 7.0))
        m = plant.step(Commands(n_cmd, f_cmd, w_cmd))
        lab.step(m.time_s, m.melt_index_g_10min, m.viscosity_pa_s)
        results.extend(lab.pop_ready(m.time_s))
        out['t'][i] = m.time_s
        for key, v in (('tm', m.die_melt_temperature_c), ('pm', m.die_melt_pressure_psi),
                       ('n', m.screw_speed_rpm), ('f', m.feed_rate_kg_h)):
            out[key][i] = np.nan if v is None else v
        if progress and i % int(3600 / plant.dt_s) == 0:
            print(f'  training: {t / 3600:4.1f} / {hours:g} h', file=sys.stderr, flush=True)
    out['lab'] = results
    return out


def grades(plant: ExtruderPlant):
    """The two grades of issue 12 (30 and 70 % HDPE1) with the recipe set-points the plant's
    steady offsets give at the nominal N and F."""
    def grade(w):
        o = plant.material_offsets(w)
        return grade_of(w, o.melt_index_g_10min, o.die_melt_temperature_c,
                        o.die_melt_pressure_psi)
    return grade(0.3), grade(0.7)


def evaluate(seed: int, hours: float, soft_sensor_file: str) -> dict:
    """One evaluation day; the figures and the 1 Hz series for the plot."""
    plant = make_plant(seed)
    g30, g70 = grades(plant)
    t0 = time.perf_counter()
    rec = run_grade_changes(
        plant, lambda n, f, w: Commands(n, f, w), make_lab(seed), g30,
        [GradeChange(6 * 3600.0, g70), GradeChange(15 * 3600.0, g30)], hours * 3600.0,
        quality=False, planned=False, soft_sensor_file=soft_sensor_file,
        enable_at_s=T_ENABLE_S)
    wall = time.perf_counter() - t0
    tick, wire = rec.arrays()
    first_lab = min((r.sample_end_s for r in rec.lab_results), default=np.inf) + 1200.0
    t_from = first_lab                      # both scored from the first lab result on
    soft, n = estimate_rmse(tick['t'], tick['mi_true'], tick['mi_soft'], t_from)
    held, _ = estimate_rmse(tick['t'], tick['mi_true'], tick['mi_lab_last'], t_from)
    sel = tick['t'] >= t_from
    err = np.abs(tick['mi_soft'][sel] - tick['mi_true'][sel])
    cover = float(np.mean(err <= 2.0 * tick['mi_soft_std'][sel]))
    statuses = rec.soft_status
    hold = sum(1 for s in statuses if s.startswith('hold'))
    checks = {name: wire_checks(wire['t'], wire[col], lo, hi, rate, T_ENABLE_S).to_dict()
              for name, col, lo, hi, rate in (
                  ('N', 'n_cmd', MPC_LIMITS.minimum[0], MPC_LIMITS.maximum[0],
                   MPC_LIMITS.max_rate[0]),
                  ('F', 'f_cmd', MPC_LIMITS.minimum[1], MPC_LIMITS.maximum[1],
                   MPC_LIMITS.max_rate[1]))}
    step = 10
    return {'seed': seed, 'hours': hours, 'wall_s': wall, 'scored_from_s': t_from,
            'samples': n, 'rmse_soft': soft, 'rmse_last_lab': held,
            'ratio': soft / held if held > 0 else np.nan, 'two_sigma_coverage': cover,
            'hold_ticks': hold, 'lab_results': len(rec.lab_results), 'mpc_wire': checks,
            'series': {k: tick[k][::step].tolist() for k in ('t', 'mi_true', 'mi_soft',
                                                             'mi_soft_std', 'mi_lab_last')},
            'lab': [(r.sample_start_s, r.sample_end_s, r.melt_index_g_10min)
                    for r in rec.lab_results]}


def plot(res: dict, path: Path) -> Path:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    s = {k: np.asarray(v) for k, v in res['series'].items()}
    h = s['t'] / 3600.0
    fig, ax = plt.subplots(figsize=(10, 4.2))
    ax.plot(h, s['mi_true'], 'k-', lw=1.2, label='true MI at the die (simulator)')
    ax.fill_between(h, s['mi_soft'] - 2 * s['mi_soft_std'], s['mi_soft'] + 2 * s['mi_soft_std'],
                    color='C0', alpha=0.2, lw=0, label='soft sensor ±2σ')
    ax.plot(h, s['mi_soft'], 'C0-', lw=1.0, label='soft sensor')
    ax.step(h, s['mi_lab_last'], 'C3-', where='post', lw=1.0, label='last lab result, held')
    lab = np.asarray(res['lab'])
    if lab.size:
        ax.plot(0.5 * (lab[:, 0] + lab[:, 1]) / 3600.0, lab[:, 2], 'C3o', ms=4,
                label='lab result at its sample time')
    ax.set_xlabel('time (h)')
    ax.set_ylabel('melt index (g/10 min)')
    ax.set_title(f'Soft sensor vs last lab value, seed {res["seed"]}: RMSE '
                 f'{res["rmse_soft"]:.3f} vs {res["rmse_last_lab"]:.3f} g/10 min')
    ax.grid(alpha=0.3)
    ax.legend(loc='upper right', fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--train-seed', type=int, default=100)
    ap.add_argument('--train-hours', type=float, default=24.0)
    ap.add_argument('--seeds', type=int, nargs='+', default=[1, 2])
    ap.add_argument('--hours', type=float, default=24.0)
    ap.add_argument('--save-model', default='',
                    help='write the fitted tse-soft-sensor/1 file here (default: a temporary '
                    'file)')
    ap.add_argument('--jobs', type=int, default=2, help='evaluation runs in parallel')
    ap.add_argument('--results-dir', default='',
                    help='write soft_sensor.md/.json and the figure here')
    args = ap.parse_args()
    page = ResultsPage('soft_sensor', 'Melt-index soft sensor against the held lab value')
    t0 = time.perf_counter()
    rec = training_record(args.train_seed, args.train_hours)
    fit = fit_soft_sensor_report(rec['t'], rec['tm'], rec['pm'], rec['n'], rec['f'],
                                 rec['lab'], 'thesis_ch6', name='soft_sensor_thesis_ch6',
                                 record=f'bench_soft_sensor.py training day, seed '
                                 f'{args.train_seed}, {args.train_hours:g} h',
                                 description='Melt-index soft sensor of the ch. 6 line, fitted '
                                 'on a simulated training day (bench/bench_soft_sensor.py)')
    print(fit.summary())
    out = Path(args.save_model) if args.save_model else Path(
        os.environ.get('TMPDIR', '/tmp')) / f'soft_sensor_{os.getpid()}.yaml'
    write_soft_sensor_file(fit.model, out, header='Fitted by bench/bench_soft_sensor.py on '
                           f'a simulated training day (seed {args.train_seed}); regenerate '
                           'with that command.')
    print(f'training: {time.perf_counter() - t0:.1f} s, soft-sensor file {out}')
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        results = list(pool.map(evaluate, args.seeds, [args.hours] * len(args.seeds),
                                [str(out)] * len(args.seeds)))
    rows = []
    for r in results:
        viol = sum(c['bound_violations'] + c['rate_violations'] for c in r['mpc_wire'].values())
        rows.append([r['seed'], f'{r["rmse_soft"]:.4f}', f'{r["rmse_last_lab"]:.4f}',
                     f'{r["ratio"]:.3f}', 'yes' if r['ratio'] < 0.5 else 'NO',
                     f'{100 * r["two_sigma_coverage"]:.1f} %', r['lab_results'], viol,
                     f'{r["wall_s"]:.0f}'])
        print(f'seed {r["seed"]}: RMSE soft {r["rmse_soft"]:.4f}, last lab held '
              f'{r["rmse_last_lab"]:.4f} g/10 min, ratio {r["ratio"]:.3f} (target < 0.5), '
              f'2-sigma coverage {100 * r["two_sigma_coverage"]:.1f} %, MPC wire violations '
              f'{viol}, {r["wall_s"]:.0f} s wall')
    met = sum(1 for r in results if r['ratio'] < 0.5)
    print(f'target met on {met} of {len(results)} seeds')
    if args.results_dir:
        m = fit.model.melt_index
        se = np.sqrt(np.diag(m.covariance))
        page.text(f'Training day: seed {args.train_seed}, {args.train_hours:g} h, '
                  f'{len(fit.used)} of {len(fit.samples)} lab samples used. Fitted '
                  'ln MI = c0 + a_T r_T + a_P r_P (+ bias):')
        page.table(['coefficient', 'value', 'standard error'],
                   [[n, f'{c:+.6g}', f'{s:.3g}'] for n, c, s in
                    zip(('c0', 'a_T (1/degC)', 'a_P (1/psi)'), m.coefficients, se)]
                   + [['R^2', f'{m.r_squared:.4f}', ''],
                      ['residual sigma (ln)', f'{m.residual_sigma:.4g}', '']])
        page.text(f'Evaluation: {args.hours:g} h per seed, 30 -> 70 % HDPE1 at 6 h, back at '
                  '15 h, MPC in AUTO on the recipe set-points, scored from the first lab '
                  'result on. Target: RMSE of the soft sensor < 0.5 x RMSE of the held lab '
                  f'value. Met on {met} of {len(results)} seeds.')
        page.table(['seed', 'RMSE soft (g/10 min)', 'RMSE last lab held', 'ratio',
                    'target', '|error| <= 2 sigma', 'lab results', 'MPC wire violations',
                    'wall (s)'], rows)
        fig_dir = Path(args.results_dir) / 'figures'
        fig_dir.mkdir(parents=True, exist_ok=True)
        fig = plot(results[0], fig_dir / 'soft_sensor_day.png')
        page.figure(fig, 'soft sensor, true MI and held lab value over a day',
                    args.results_dir)
        for r in results:
            r.pop('series')
        print(f'results: {page.write(args.results_dir, {"fit": fit.summary(), "runs": results})}')
    return 0 if met == len(results) else 1


if __name__ == '__main__':
    sys.exit(main())
