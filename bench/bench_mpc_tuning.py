"""Tuning sweep of the 2x2 MPC against the PI baseline on the thesis ch. 6 scenarios.

The same four runs as ``tse scenario`` (``regulation`` 1200 s, ``pp_disturbance`` 1200 s with
polypropylene at 305 s, ``tm_step`` and ``pm_step`` 900 s with the step at 120 s; controller
enabled at 5 s) in pure Python on :class:`tse_sim.plant.ExtruderPlant` (``thesis_ch6``, all
noise and disturbances on), sensors at 10 Hz, P_m through the EWMA filter (alpha 0.03), the
controller at 1 s on the latest values. The metrics are the scenario report's
(:mod:`tse_mpc.loop_metrics`): IAE on the raw measurement resampled at 1 s from the enable
time on; settling/recovery on a 10 s moving average; steady-state error over the last 60 s.

Each tuning is given as ``name:key=value,key=value`` with keys ``q_tm``, ``q_pm``, ``r_u1``,
``r_f``, ``P``, ``M``, ``d_tm``, ``d_pm`` (estimator disturbance ratios), ``w_u1``, ``w_f``
(input noise ratios), ``rate_n`` (rpm/s), ``sp_tm``, ``sp_pm`` (set-point filter time
constants, s), ``model`` (a model file name). ``pi`` is the PI baseline. Prints one line per (tuning, scenario) with the mean
over the seeds and the spread (min..max), then the wins against the PI.

Usage::

    .venv/bin/python bench/bench_mpc_tuning.py [--seeds 0,1,2] [--scenarios a,b]
        [--no-drift] [--results-dir DIR] TUNING [TUNING ...]

    .venv/bin/python bench/bench_mpc_tuning.py --seeds 0,1,2 \\
        thesis: fast:r_u1=0.002 pi

With ``--results-dir docs/results`` it also writes ``mpc_tuning.md`` and ``mpc_tuning.json``
there (:mod:`tse_bringup.results_page`).
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from tse_bringup.results_page import ResultsPage  # noqa: E402
from tse_mpc.estimator import EstimatorSettings  # noqa: E402
from tse_mpc.limits import InputLimits  # noqa: E402
from tse_mpc.loop_metrics import (integral_errors, moving_average,  # noqa: E402
                                  settling_time, steady_state_error)
from tse_mpc.model_file import load_model_file  # noqa: E402
from tse_mpc.mpc_core import MpcController, MpcSettings  # noqa: E402
from tse_mpc.mpc_loop import MpcLoop  # noqa: E402
from tse_mpc.pi_control import PiController  # noqa: E402
from tse_sim.events import PolypropyleneAddition  # noqa: E402
from tse_sim.plant import Commands, ExtruderPlant  # noqa: E402
from tse_sim.profile import load_profile  # noqa: E402

SCENARIOS = {  # name -> (duration s, event time s, set-point changes [(t, T_m, P_m)])
    'regulation': (1200.0, None, []),
    'pp_disturbance': (1200.0, 305.0, []),
    'tm_step': (900.0, None, [(120.0, 212.0, 350.0)]),
    'pm_step': (900.0, None, [(120.0, 211.0, 370.0)]),
}
T_ENABLE_S = 5.0
BANDS = (0.2, 5.0)


def make_controller(tuning: dict[str, str]):
    """An MPC (or the PI for ``{'kind': 'pi'}``) from a tuning dictionary."""
    spec = load_model_file(tuning.get('model', 'thesis_ch6'))
    if tuning.get('kind') == 'pi':
        return PiController(spec)
    settings = MpcSettings(
        prediction_horizon=int(tuning.get('P', 70)), control_horizon=int(tuning.get('M', 1)),
        output_weights=(float(tuning.get('q_tm', 3.0)), float(tuning.get('q_pm', 1.0))),
        move_weights=(float(tuning.get('r_u1', 0.01)), float(tuning.get('r_f', 0.1))),
        limits=InputLimits(max_rate=(float(tuning.get('rate_n', 5.0)), 0.1)),
        setpoint_time_constant_s=(float(tuning.get('sp_tm', 0.0)),
                                  float(tuning.get('sp_pm', 0.0))),
        estimator=EstimatorSettings((float(tuning.get('d_tm', 1.0)),
                                     float(tuning.get('d_pm', 1.0))),
                                    (float(tuning.get('w_u1', 0.0)),
                                     float(tuning.get('w_f', 0.0)))))
    return MpcController(spec, settings, minimal=tuning.get('realisation', 'check'))


def run_once(tuning: dict[str, str], scenario: str, seed: int,
             overrides: dict | None = None) -> dict[str, float]:
    """One closed-loop run; the scenario report's metrics."""
    duration, t_event, changes = SCENARIOS[scenario]
    plant = ExtruderPlant(load_profile('thesis_ch6', overrides=overrides or {}), seed=seed,
                          dt_s=0.1)
    plant.reset()
    sp = np.array([211.0, 350.0])
    # the mpc node's loop (EWMA of P_m, a sample every 1 s, AUTO at T_ENABLE_S); this bench
    # has always started AUTO from the measured inputs (its figures are kept so)
    loop = MpcLoop(make_controller(tuning), [140.0, 6.0], ts_s=1.0, dt_s=0.1, pm_alpha=0.03,
                   enable_at_s=T_ENABLE_S, start_from_commands=False)
    loop.set_setpoint(*sp)
    rows = []
    event_done = False
    for i in range(int(duration * 10)):
        cmd = loop.commands
        meas = plant.step(Commands(float(cmd[0]), float(cmd[1])))
        t = meas.time_s
        if i % 10 == 0:      # the set-point and event changes land on controller samples
            for (tc, tm_sp, pm_sp) in changes:
                if t >= tc:
                    sp = np.array([tm_sp, pm_sp])
            if t_event is not None and not event_done and t >= t_event:
                plant.inject(PolypropyleneAddition(0.5, 20.0))
                event_done = True
            loop.set_setpoint(*sp)
        pm_raw = meas.die_melt_pressure_psi
        mv = loop.sample(t, meas.die_melt_temperature_c, pm_raw, meas.screw_speed_rpm,
                         meas.feed_rate_kg_h)
        if mv is None:
            continue
        if t >= T_ENABLE_S:
            assert loop.auto, loop.enable_message
        tm = meas.die_melt_temperature_c
        cmd = loop.commands
        rows.append((t, tm if tm is not None else np.nan,
                     pm_raw if pm_raw is not None else np.nan, sp[0], sp[1], cmd[0], cmd[1]))
    a = np.array(rows)
    sel = a[:, 0] >= T_ENABLE_S
    a = a[sel]
    t = a[:, 0]
    out: dict[str, float] = {}
    for j, cv in enumerate(('T_m', 'P_m')):
        y, r = a[:, 1 + j], a[:, 3 + j]
        out[f'iae_{cv}'] = integral_errors(t, r, y)[0]
        out[f'sse_{cv}'] = steady_state_error(t, r, y, 60.0)
        ys = moving_average(y, 10)
        out[f'dev_{cv}'] = float(np.nanmax(np.abs(ys - r)))
        pre = t < (changes[0][0] if changes else (t_event or t[-1]))
        out[f'noise2s_{cv}'] = float(2 * np.nanstd(y[pre] - ys[pre]))
        if changes and r[-1] != r[0]:
            out[f'settle_{cv}'] = settling_time(t, ys, r[-1], BANDS[j], changes[0][0])
        elif t_event is not None:
            out[f'settle_{cv}'] = settling_time(t, ys, r[-1], BANDS[j], t_event)
    du = np.abs(np.diff(a[:, 5:7], axis=0)).max(axis=0)
    out['max_dN'], out['max_dF'] = float(du[0]), float(du[1])
    out['tv_N'] = float(np.abs(np.diff(a[:, 5])).sum())
    return out


def parse_tuning(text: str) -> tuple[str, dict[str, str]]:
    if text == 'pi':
        return 'pi', {'kind': 'pi'}
    name, _, rest = text.partition(':')
    items = dict(kv.split('=', 1) for kv in rest.split(',') if kv)
    return name or 'mpc', items


def _scenario_text(name: str) -> str:
    """``name`` with its duration and events, for the results page."""
    if name not in SCENARIOS:
        return f'`{name}`'
    duration, t_event, changes = SCENARIOS[name]
    parts = [f'{duration:.0f} s']
    if t_event is not None:
        parts.append(f'polypropylene at {t_event:.0f} s')
    parts += [f'set-points T_m {tm:g} °C, P_m {pm:g} psi at {t:.0f} s' for t, tm, pm in changes]
    return f'`{name}` ' + ', '.join(parts)


def _cell(v: np.ndarray) -> str:
    """A table cell with the rounding the bench prints; '—' where the metric is undefined."""
    if np.all(np.isnan(v)):
        return '—'
    return f'{np.mean(v):.2f} ({np.min(v):.1f}..{np.max(v):.1f})'


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('tunings', nargs='+', help="'pi' or name:key=value,...")
    ap.add_argument('--seeds', default='0,1,2')
    ap.add_argument('--scenarios', default=','.join(SCENARIOS))
    ap.add_argument('--no-drift', action='store_true',
                    help='switch off the hour-scale wander and the heat-loss drift')
    ap.add_argument('--results-dir', default='',
                    help="write mpc_tuning.md/.json here (e.g. docs/results; '' = do not)")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(',')]
    scenarios = args.scenarios.split(',')
    page = ResultsPage(
        'mpc_tuning', 'MPC tunings against the PI on the ch. 6 scenarios (pure Python)',
        note='Closed loops on `ExtruderPlant` (`thesis_ch6`, 0.1 s step, all noise and '
             'disturbances on' + (' except the hour-scale wander and the heat-loss drift'
                                  if args.no_drift else '') + '), sensors at 10 Hz, P_m '
             'through the EWMA filter (α 0.03), the controller at 1 s, enabled at 5 s. '
             'Scenarios: ' + '; '.join(_scenario_text(sc) for sc in scenarios)
             + f'. Seeds {args.seeds}. Tunings: '
             + ', '.join(f'`{t}`' for t in args.tunings) + ' (`pi` = the PI baseline; an '
             'empty key list = the thesis tuning on `thesis_ch6`). Metrics of the scenario '
             'report (`tse_mpc.loop_metrics`): IAE on the raw measurement resampled at 1 s '
             'from the enable time; settling on a 10 s moving average (bands 0.2 °C, 5 psi); '
             'steady-state error over the last 60 s; dev = largest deviation of the 10 s '
             'average; noise2s = 2σ of the measurement about its 10 s average before the '
             'first event; max_dN = largest screw-speed move per second; tv_N = total '
             'variation of N. Cells: mean over the seeds (min..max); — = not defined for the '
             'scenario (the bench prints nan). Target: MPC IAE below the PI\'s on both CVs.')
    overrides = {'noise.wander.enabled': False, 'noise.drift.enabled': False} \
        if args.no_drift else {}
    results: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    wall: dict[tuple[str, str], float] = {}
    rows, win_rows = [], []
    keys = ('iae_T_m', 'iae_P_m', 'settle_T_m', 'settle_P_m', 'sse_T_m', 'dev_P_m', 'noise2s_P_m',
            'max_dN', 'tv_N')
    for text in args.tunings:
        name, tuning = parse_tuning(text)
        for sc in scenarios:
            t0 = time.perf_counter()
            runs = [run_once(tuning, sc, s, overrides) for s in seeds]
            agg = {k: np.array([r.get(k, np.nan) for r in runs]) for k in keys}
            results[(name, sc)] = agg
            cells = '  '.join(f'{k} {np.mean(v):8.2f} ({np.min(v):.1f}..{np.max(v):.1f})'
                              for k, v in agg.items())
            wall[(name, sc)] = time.perf_counter() - t0
            print(f'{name:>10} {sc:>15}  {cells}  [{wall[(name, sc)]:.1f} s]', flush=True)
            rows.append([name, sc, *(_cell(v) for v in agg.values()),
                         f'{wall[(name, sc)]:.1f}'])
    if any(n == 'pi' for n, _ in results):
        print('\nwins against the PI (mean IAE over the seeds; per seed in brackets):')
        for (name, sc), agg in results.items():
            if name == 'pi':
                continue
            base = results[('pi', sc)]
            cells = []
            win_row = [name, sc]
            for cv in ('T_m', 'P_m'):
                k = f'iae_{cv}'
                per_seed = int(np.sum(agg[k] < base[k]))
                cells.append(f'{cv} {np.mean(agg[k]):.1f} vs {np.mean(base[k]):.1f} '
                             f'[{per_seed}/{len(seeds)}]')
                win_row += [f'{np.mean(agg[k]):.1f}', f'{np.mean(base[k]):.1f}',
                            f'{per_seed}/{len(seeds)}']
            print(f'{name:>10} {sc:>15}  ' + '  '.join(cells))
            win_rows.append(win_row)
    if args.results_dir:
        page.table(['tuning', 'scenario', *keys, 'wall s'], rows,
                   caption='Mean over the seeds (min..max); wall s = wall time of the seeds of '
                           'that row.')
        if win_rows:
            page.table(['tuning', 'scenario', 'IAE T_m', 'PI IAE T_m', 'seeds better T_m',
                        'IAE P_m', 'PI IAE P_m', 'seeds better P_m'], win_rows,
                       caption='Wins against the PI: mean IAE over the seeds, and the seeds '
                               'where the tuning\'s IAE is below the PI\'s.')
        data = {'seeds': seeds, 'scenarios': scenarios, 'tunings': args.tunings,
                'no_drift': args.no_drift,
                'runs': [{'tuning': n, 'scenario': sc, 'wall_s': wall[(n, sc)],
                          'per_seed': {k: v.tolist() for k, v in agg.items()}}
                         for (n, sc), agg in results.items()]}
        print(f'results: {page.write(args.results_dir, data)}')


if __name__ == '__main__':
    main()
