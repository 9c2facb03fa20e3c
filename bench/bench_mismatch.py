#!/usr/bin/env python3
"""Every controller on every plant of the model-mismatch set (pure Python, the nodes' loops).

The shipped simulator plants are the controllers' own models (``thesis_ch6`` runs the ch. 6
MPC's coefficients, ``thesis_ch7`` is eq. 7.3 with the scheduler's memberships). This bench
runs the controllers on the plants of :mod:`tse_sim.mismatch_set` instead:

- ch. 6: ``mpc`` (thesis tuning, model ``thesis_ch6``), ``mpc_tuned`` (the project tuning of
  graph ``closed_loop_mpc_tuned``, model ``thesis_ch6_coupled``) and ``pi`` (SIMC on
  ``thesis_ch6``), built by ``bench_mpc_tuning.make_controller``, and ``mpc_robust``, built
  from graph ``closed_loop_mpc_robust``'s node parameters (``mpc_from_parameters``), on the scenarios
  ``tm_step``, ``pm_step`` and ``pp_disturbance`` of ``bench_mpc_tuning.SCENARIOS``, in
  :class:`tse_mpc.mpc_loop.MpcLoop` (EWMA of P_m, a sample every 1 s, AUTO at 5 s bumpless
  from the held commands, as the node). Targets of the scenario report
  (:data:`tse_mpc.closed_loop_report.TARGETS`): tm_step T_m within ±0.2 °C of 212 in
  300 s and P_m moving less than its noise; pm_step P_m within ±5 psi of 370 in 180 s;
  pp_disturbance both back in 300 s; zero violations, counted on what the plant received
  (:func:`tse_mpc.loop_metrics.actuator_checks` on the command stream, the plant's held
  commands at every step and the measured N and F).
- ch. 7: ``npi``, ``nmpc`` (fused, thesis tuning), ``nmpc_blended``, ``nmpc_tuned`` (fused,
  move weight 0.5), ``mpc130`` and ``nmpc_global`` (graph ``closed_loop_nmpc_global``'s
  settings), built by ``bench_multimodel_speed_range.make_controller``, on ``speed_range``
  through :func:`tse_mpc.closed_loop.run_closed_loop`. On a Hammerstein plant the staircase
  takes N to the same speeds (its set-points are the Hammerstein static map at the speeds
  where eq. 7.3 gives the shipped set-points). Metrics of
  :func:`tse_mpc.speed_range.speed_range_metrics`.

Verdicts per plant (issue 15): the shipped n-MPC (``nmpc_global``) reaches an IAE within
10 % of the n-PI's or better at no more than a third of its TV(N); the ch. 6 controllers meet
the tm_step / pm_step / PP targets. The bench tunes nothing.

Usage::

    .venv/bin/python bench/bench_mismatch.py [--seed 0] [--seeds 3] [--jobs 2] [--quick]
        [--chapters 6,7]
        [--ch6-plants a,b] [--ch7-plants a,b] [--ch6-controllers ...] [--ch7-controllers ...]
        [--hold 900] [--results-dir docs/results]

``--seeds N`` runs every cell on seeds ``seed`` .. ``seed + N - 1`` (the plants' noise and,
on ``thesis_ch7``, its hour-scale wander differ) and counts, per plant, the seeds on which
each verdict holds: a failed seed is reported, never averaged away. ``--jobs`` runs the cells
in that many processes (the results do not depend on it). ``--quick``: the nominal and one
mismatched plant per chapter, treads of 300 s, the shipped controllers only (a smoke run). With ``--results-dir`` it writes ``mismatch.md`` and
``mismatch.json`` (:mod:`tse_bringup.results_page`).
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402

import bench_mpc_tuning as ch6_bench  # noqa: E402
import bench_multimodel_speed_range as ch7_bench  # noqa: E402
from tse_bringup.results_page import ResultsPage  # noqa: E402
from tse_mpc.closed_loop import ClosedLoop, run_closed_loop  # noqa: E402
from tse_mpc.closed_loop_report import (BANDS, LIMITS, NOMINAL, SMOOTH_S,  # noqa: E402
                                        targets_met)
from tse_mpc.loop_metrics import (MEASURED_TOL, actuator_checks, integral_errors,  # noqa: E402
                                  moving_average, piecewise_reference, settling_time)
from tse_mpc.memberships import RegimeMemberships  # noqa: E402
from tse_mpc.mpc_loop import MpcLoop  # noqa: E402
from tse_mpc.multimodel import GlobalModel, thesis_ch7_spec  # noqa: E402
from tse_mpc.multimodel_loop import MultimodelLoop  # noqa: E402
from tse_mpc.npi_control import SpeedLimits  # noqa: E402
from tse_mpc.speed_range import (KICK_WINDOW_S, Staircase, noise_band_c,  # noqa: E402
                                 speed_range_metrics, speed_range_staircase)
from tse_sim.events import PolypropyleneAddition  # noqa: E402
from tse_sim.mismatch_set import CH6_SET, CH7_SET, PlantVariant, variant  # noqa: E402
from tse_sim.plant import Commands  # noqa: E402
from tse_sim.profile import load_profile  # noqa: E402

PAGE = 'mismatch'
DT = 0.1
T_ENABLE_S = ch6_bench.T_ENABLE_S
CH6_SCENARIOS = ('tm_step', 'pm_step', 'pp_disturbance')
#: ch. 6 controllers: name -> tuning of ``bench_mpc_tuning.make_controller``
CH6_CONTROLLERS = {
    'mpc': {},
    'mpc_tuned': {'model': 'thesis_ch6_coupled', 'q_tm': '3.0', 'q_pm': '0.001',
                  'r_u1': '0.0001', 'r_f': '0.1'},
    'pi': {'kind': 'pi'},
    # built from its graph's node configuration, exactly as it ships
    'mpc_robust': {'graph': 'closed_loop_mpc_robust'},
}
#: ch. 7 controllers: name -> (builder name in bench_multimodel_speed_range, move weight)
CH7_CONTROLLERS = {
    'npi': ('npi', 1.0), 'nmpc': ('nmpc_fused', 1.0), 'nmpc_blended': ('nmpc_blended', 1.0),
    'nmpc_tuned': ('nmpc_fused', 0.5), 'mpc130': ('mpc_130', 1.0),
    'nmpc_global': ('nmpc_global', 1.0),
}
SHIPPED_NMPC = 'nmpc_global'
NPI = 'npi'
IAE_MARGIN = 1.10            # the n-MPC's IAE at most 10 % above the n-PI's
TV_FRACTION = 1.0 / 3.0      # at no more than a third of its TV(N)
CH7_LIMITS = SpeedLimits(95.0, 165.0, 5.0)
#: ``--no-drift``: the hour-scale wander and the heat-loss drift of ``thesis_ch7`` off (the
#: white noise and the surging stay), to tell a controller's kicks from slow disturbance; the
#: Hammerstein plants have neither.
NO_DRIFT = {'noise.wander.enabled': False, 'noise.drift.enabled': False}


# --------------------------------------------------------------------------- ch. 6

def ch6_controller(controller: str):
    """A fresh ch. 6 controller: from its graph's node parameters (``{'graph': name}``, the
    node named like the controller, as ``tse scenario --robustness`` builds it) or from a
    ``bench_mpc_tuning`` tuning dictionary."""
    tuning = CH6_CONTROLLERS[controller]
    if 'graph' in tuning:
        from tse_bringup.graph_description import GraphDescription
        from tse_mpc.mpc_node import mpc_from_parameters
        graph = GraphDescription.load(tuning['graph'])
        node = next(n for n in graph.nodes if n.name == controller)
        return mpc_from_parameters(node.effective_parameters())
    return ch6_bench.make_controller(tuning)


def run_ch6(controller: str, plant_variant: PlantVariant, scenario: str, seed: int = 0,
            extra_overrides: dict | None = None) -> dict:
    """One ch. 6 closed loop; the scenario report's metrics and target checks."""
    duration, t_event, changes = ch6_bench.SCENARIOS[scenario]
    plant = plant_variant.build(seed, DT, extra_overrides)
    plant.reset()
    held0 = plant.held_commands
    loop = MpcLoop(ch6_controller(controller),
                   [held0.screw_speed_rpm, held0.feed_rate_kg_h], ts_s=1.0, dt_s=DT,
                   pm_alpha=0.03, enable_at_s=T_ENABLE_S, start_from_commands=True)
    sp = np.array([NOMINAL['T_m'], NOMINAL['P_m']])
    loop.set_setpoint(*sp)
    n = int(round(duration / DT))
    rec = {k: np.empty(n) for k in ('t', 'tm', 'pm', 'n_meas', 'f_meas', 'n_held', 'f_held')}
    cmd_t, cmd_n, cmd_f = [], [], []
    event_done = False
    for i in range(n):
        cmd = loop.commands
        meas = plant.step(Commands(float(cmd[0]), float(cmd[1])))
        t = meas.time_s
        if i % 10 == 0:
            for (tc, tm_sp, pm_sp) in changes:
                if t >= tc - 1e-9:
                    sp = np.array([tm_sp, pm_sp])
            if t_event is not None and not event_done and t >= t_event:
                plant.inject(PolypropyleneAddition(0.5, 20.0))
                event_done = True
            loop.set_setpoint(*sp)
        held = plant.held_commands
        rec['t'][i] = t
        rec['tm'][i] = np.nan if meas.die_melt_temperature_c is None \
            else meas.die_melt_temperature_c
        rec['pm'][i] = np.nan if meas.die_melt_pressure_psi is None \
            else meas.die_melt_pressure_psi
        rec['n_meas'][i] = np.nan if meas.screw_speed_rpm is None else meas.screw_speed_rpm
        rec['f_meas'][i] = np.nan if meas.feed_rate_kg_h is None else meas.feed_rate_kg_h
        rec['n_held'][i], rec['f_held'][i] = held.screw_speed_rpm, held.feed_rate_kg_h
        move = loop.sample(t, meas.die_melt_temperature_c, meas.die_melt_pressure_psi,
                           meas.screw_speed_rpm, meas.feed_rate_kg_h)
        if move is not None and loop.auto:
            c = loop.commands          # the node publishes its commands every sample
            cmd_t.append(t)
            cmd_n.append(float(c[0]))
            cmd_f.append(float(c[1]))
    return ch6_metrics(rec, (np.array(cmd_t), np.array(cmd_n), np.array(cmd_f)), scenario)


def ch6_metrics(rec: dict, commands: tuple, scenario: str) -> dict:
    """IAE, settling/recovery, violations and targets as :func:`closed_loop_report`."""
    duration, t_event, changes = ch6_bench.SCENARIOS[scenario]
    t = rec['t']
    grid = np.arange(math.ceil(T_ENABLE_S), math.floor(t[-1]) + 1.0, 1.0)
    out: dict = {'cv': {}, 'inputs': {}}
    for j, cv in enumerate(('T_m', 'P_m')):
        y = rec['tm' if cv == 'T_m' else 'pm']
        ok = np.isfinite(y)
        y1 = np.interp(grid, t[ok], y[ok])
        cv_changes = [(tc, (tm, pm)[j]) for tc, tm, pm in changes
                      if (tm, pm)[j] != NOMINAL[cv]]
        r = piecewise_reference(grid, NOMINAL[cv], cv_changes)
        ys = moving_average(y1, int(SMOOTH_S))
        m = {'iae': integral_errors(grid, r, y1)[0]}
        first = cv_changes[0][0] if cv_changes else (t_event or grid[-1])
        pre = (grid >= T_ENABLE_S) & (grid < first)
        m['noise_2sigma_raw'] = float(2 * np.nanstd(y1[pre] - ys[pre])) if pre.sum() > 20 \
            else float('nan')
        if cv_changes:
            m['settling_time_s'] = settling_time(grid, ys, cv_changes[-1][1], BANDS[cv],
                                                 cv_changes[-1][0])
        elif t_event is not None:
            m['recovery_time_s'] = settling_time(grid, ys, NOMINAL[cv], BANDS[cv], t_event)
        m['max_deviation_smoothed_from_setpoint'] = float(np.nanmax(np.abs(ys - r)))
        out['cv'][cv] = m
    ct, cn, cf = commands
    for name, cmd, held, meas in (('N', cn, rec['n_held'], rec['n_meas']),
                                  ('F', cf, rec['f_held'], rec['f_meas'])):
        out['inputs'][name] = actuator_checks(
            (ct, cmd), LIMITS[name], setpoint=(t, held), measured=(t, meas),
            measured_tol=MEASURED_TOL[name], quantum_s=0.0, t_from_s=T_ENABLE_S + 1.0,
            command_from_s=T_ENABLE_S)
    out['violations'] = int(sum(v['bound_violations'] + v['rate_violations']
                                for v in out['inputs'].values()))
    checks = targets_met(scenario, out['cv'], out['violations'])
    out['targets_met'] = checks
    out['all_met'] = all(checks.values())
    return out


def _time_cell(m: dict) -> float:
    return m.get('settling_time_s', m.get('recovery_time_s', float('nan')))


def ch6_row(controller: str, plant: str, scenario: str, res: dict, seed: int = 0) -> list:
    """One row of the ch. 6 table."""
    tm, pm = res['cv']['T_m'], res['cv']['P_m']
    failed = [k for k, v in res['targets_met'].items() if not v]
    return [controller, plant, scenario, str(seed), f'{tm["iae"]:.1f}', f'{pm["iae"]:.0f}',
            _fmt_s(_time_cell(tm)), _fmt_s(_time_cell(pm)),
            f'{pm["max_deviation_smoothed_from_setpoint"]:.1f}/{pm["noise_2sigma_raw"]:.1f}'
            if scenario == 'tm_step' else '—',
            str(res['violations']), 'yes' if res['all_met'] else 'no: ' + ', '.join(failed)]


def _fmt_s(v: float) -> str:
    if v is None or not math.isfinite(v):
        return '—' if v is None or math.isnan(v) else 'never'
    return f'{v:.0f}'


CH6_HEADER = ['controller', 'plant', 'scenario', 'seed', 'IAE T_m °C·s', 'IAE P_m psi·s',
              'settle/recover T_m s', 'settle/recover P_m s', 'P_m dev/noise psi',
              'violations', 'targets met']


# --------------------------------------------------------------------------- ch. 7

def _ch7_args(move_weight: float, global_set: tuple[str, ...] = ()) -> argparse.Namespace:
    """The settings ``bench_multimodel_speed_range.make_controller`` reads (its defaults);
    ``global_set``: ``KEY=VALUE`` overrides of ``nmpc_global``'s settings."""
    return argparse.Namespace(ts=4.0, move_weight=move_weight, input_weight=0.01,
                              horizon=10, control_horizon=1, dist_ratio=1.0,
                              setpoint_weight=1.0, global_set=list(global_set))


def staircase_for(plant_variant: PlantVariant, plant, hold_s: float, settle_s: float
                  ) -> Staircase:
    """The ``speed_range`` staircase for this plant: the shipped one on an eq. 7.3 plant; on a
    Hammerstein plant the same treads at the same speeds (its static map there)."""
    stair = speed_range_staircase(hold_s=hold_s, settle_s=settle_s)
    if plant_variant.kind != 'hammerstein':
        return stair
    gm = GlobalModel(thesis_ch7_spec())
    steps = []
    for s in stair.steps:
        n = gm.inverse_steady_state(s.setpoint_c, 90.0, 170.0)
        steps.append(type(s)(s.start_s, round(plant.static_map(n), 3), f'{s.label} ({n:.0f} '
                                                                        f'rpm)'))
    return Staircase(tuple(steps), stair.duration_s)


def run_ch7(controller: str, plant_variant: PlantVariant, seed: int = 0,
            hold_s: float = 900.0, settle_s: float = 600.0,
            extra_overrides: dict | None = None, global_set: tuple[str, ...] = ()) -> dict:
    """One ``speed_range`` run; :func:`speed_range_metrics` as a dict (and the wall time).
    ``extra_overrides`` change a profile plant (e.g. :data:`NO_DRIFT`), ``global_set`` the
    settings of ``nmpc_global`` (``KEY=VALUE``)."""
    builder, mw = CH7_CONTROLLERS[controller]
    spec = thesis_ch7_spec()
    mem = RegimeMemberships(spec.membership_settings('triangular'))
    plant = plant_variant.build(seed, DT, extra_overrides)
    stair = staircase_for(plant_variant, plant, hold_s, settle_s)
    loop = ClosedLoop(MultimodelLoop(ch7_bench.make_controller(builder, _ch7_args(mw, global_set),
                                                               CH7_LIMITS), CH7_LIMITS),
                      mem, ts_s=4.0, dt_s=DT)
    t0 = time.perf_counter()
    rec = run_closed_loop(plant, loop, stair.setpoint_at, stair.duration_s)
    wall = time.perf_counter() - t0
    prof = load_profile('thesis_ch7')
    band = noise_band_c(prof.noise.white_std['die/melt_temperature'],
                        prof.noise.surging.melt_temperature_std_c)
    met = speed_range_metrics(rec, stair, mem, CH7_LIMITS, band, controller_ts_s=4.0)
    return {'iae': met.iae_c_s, 'tv_n': met.total_variation_rpm,
            'worst_dip': met.worst_crossing_dip_c,
            'worst_overshoot': met.worst_crossing_overshoot_c,
            'worst_kick': met.worst_crossing_kick_c,
            'violations': met.bound_violations + met.rate_violations
            + met.measured_bound_violations,
            'setpoints_c': [s.setpoint_c for s in stair.steps], 'wall_s': wall}


#: Speeds (rpm) of the static-gain table: the Table 7.1 speeds and between them.
GAIN_TABLE_SPEEDS_RPM = (100.0, 110.0, 115.0, 120.0, 125.0, 130.0, 140.0, 150.0, 160.0)


def static_gain_rows(speeds_rpm: tuple[float, ...] = GAIN_TABLE_SPEEDS_RPM) -> list[list[str]]:
    """dT_m/dN at steady state (degC/rpm, central difference over +-0.5 rpm) of the global
    model eq. 7.3 (what ``nmpc_global`` plans with) and of the Hammerstein plant (Table 7.1's
    local gains), and their ratio: where the plant is the more sensitive, the planner's
    moves are too large for it."""
    gm = GlobalModel(thesis_ch7_spec())
    ham = variant('hammerstein').build()
    rows = []
    for n in speeds_rpm:
        k_model = float(gm.steady_state(n + 0.5) - gm.steady_state(n - 0.5))
        k_plant = float(ham.static_map(n + 0.5) - ham.static_map(n - 0.5))
        rows.append([f'{n:.0f}', f'{k_model:.4f}', f'{k_plant:.4f}',
                     f'{k_plant / k_model:.2f}' if abs(k_model) > 1e-9 else '—'])
    return rows


CH7_HEADER = ['controller', 'plant', 'seed', 'IAE °C·s', 'TV(N) rpm', 'worst dip °C',
              'worst kick °C', 'worst overshoot °C', 'violations']


def ch7_row(controller: str, plant: str, r: dict, seed: int = 0) -> list:
    return [controller, plant, str(seed), f'{r["iae"]:.1f}', f'{r["tv_n"]:.1f}', f'{r["worst_dip"]:.3f}',
            f'{r["worst_kick"]:.3f}', f'{r["worst_overshoot"]:.3f}', str(r['violations'])]


def ch7_verdict(results: dict, plant: str) -> tuple[bool | None, str]:
    """Issue 15's ch. 7 target on one plant: (met, the figures in words); None if a
    controller is missing."""
    g, p = results.get((SHIPPED_NMPC, plant)), results.get((NPI, plant))
    if g is None or p is None:
        return None, 'not run'
    iae_ok = g['iae'] <= IAE_MARGIN * p['iae']
    tv_ok = g['tv_n'] <= TV_FRACTION * p['tv_n']
    viol_ok = g['violations'] == 0
    text = (f'IAE {g["iae"]:.1f} vs n-PI {p["iae"]:.1f} ({g["iae"] / p["iae"]:.2f}×, '
            f'{"ok" if iae_ok else "over 1.10"}); TV(N) {g["tv_n"]:.1f} vs {p["tv_n"]:.1f} '
            f'({g["tv_n"] / p["tv_n"]:.2f}×, {"ok" if tv_ok else "over 1/3"}); violations '
            f'{g["violations"]}')
    return iae_ok and tv_ok and viol_ok, text


# --------------------------------------------------------------------------- main

def _select(names: str, pool: tuple[PlantVariant, ...]) -> list[PlantVariant]:
    if not names:
        return list(pool)
    return [variant(n) for n in names.split(',')]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seed', type=int, default=0, help='first seed')
    ap.add_argument('--seeds', type=int, default=1, help='seeds seed .. seed + N - 1')
    ap.add_argument('--jobs', type=int, default=1, help='processes running the cells')
    ap.add_argument('--global-set', action='append', default=[], metavar='KEY=VALUE',
                    help='ch. 7: override a setting of nmpc_global (NmpcSettings field), '
                         'repeatable; the page says so')
    ap.add_argument('--no-drift', action='store_true',
                    help='ch. 7: eq. 7.3 plants without the hour-scale wander and the drift')
    ap.add_argument('--chapters', default='6,7')
    ap.add_argument('--ch6-plants', default='', help='comma list (default: all of CH6_SET)')
    ap.add_argument('--ch7-plants', default='', help='comma list (default: all of CH7_SET)')
    ap.add_argument('--ch6-controllers', default=','.join(CH6_CONTROLLERS))
    ap.add_argument('--ch7-controllers', default=','.join(CH7_CONTROLLERS))
    ap.add_argument('--ch6-scenarios', default=','.join(CH6_SCENARIOS))
    ap.add_argument('--hold', type=float, default=900.0, help='speed_range tread (s)')
    ap.add_argument('--settle', type=float, default=600.0, help='speed_range first tread (s)')
    ap.add_argument('--quick', action='store_true',
                    help='nominal + one mismatched plant per chapter, 300 s treads, shipped '
                         'controllers only')
    ap.add_argument('--results-dir', default='',
                    help=f"write {PAGE}.md/.json here (e.g. docs/results; '' = do not)")
    ap.add_argument('--page', default=PAGE,
                    help=f'name of the page (default {PAGE}; e.g. mismatch_ch7 for a run of '
                         'chapter 7 alone, so that the whole page is not replaced by a part)')
    args = ap.parse_args(argv)
    if args.quick:
        args.ch6_plants = args.ch6_plants or 'nominal,gain_x1.3'
        args.ch7_plants = args.ch7_plants or 'eq73,hammerstein'
        args.ch6_controllers = 'mpc_tuned' if args.ch6_controllers == ','.join(
            CH6_CONTROLLERS) else args.ch6_controllers
        args.ch7_controllers = f'{NPI},{SHIPPED_NMPC}' if args.ch7_controllers == ','.join(
            CH7_CONTROLLERS) else args.ch7_controllers
        args.hold, args.settle = 300.0, 300.0
    chapters = {int(c) for c in args.chapters.split(',') if c}
    out = run_bench(args, chapters)
    if args.results_dir:
        page = write_page(args, out)
        print(f'results: {page.write(args.results_dir, out)}')
    return 0


def _variations_text(args: argparse.Namespace) -> str:
    """What this run changed from the shipped set-up (empty: nothing)."""
    parts = []
    if getattr(args, 'global_set', None):
        parts.append(f'`{SHIPPED_NMPC}` run with ' + ', '.join(
            f'`{kv}`' for kv in args.global_set) + ' (not as shipped)')
    if getattr(args, 'no_drift', False):
        parts.append('eq. 7.3 plants without the hour-scale wander and the drift '
                     '(`--no-drift`)')
    return (' This run: ' + '; '.join(parts) + '.') if parts else ''


def _seeds_text(seeds: list[int]) -> str:
    return f'Seed {seeds[0]}' if len(seeds) == 1 else f'Seeds {seeds[0]}–{seeds[-1]}'


def seeds_of(args: argparse.Namespace) -> list[int]:
    """The seeds of a run: ``seed`` .. ``seed + seeds - 1``."""
    return list(range(args.seed, args.seed + max(1, int(getattr(args, 'seeds', 1)))))


def _run_cells(fn, cells: list[tuple], jobs: int, show) -> list:
    """``fn(*cell)`` for every cell, in order, in ``jobs`` processes (1: here); ``show(i,
    cell, result, wall_s)`` prints each as it comes (``wall_s`` None from a worker: its own
    time is not measured here)."""
    results: list = [None] * len(cells)
    if jobs <= 1:
        for i, cell in enumerate(cells):
            t0 = time.perf_counter()
            results[i] = fn(*cell)
            show(i, cell, results[i], time.perf_counter() - t0)
        return results
    from concurrent.futures import ProcessPoolExecutor
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = [pool.submit(fn, *cell) for cell in cells]
        for i, fut in enumerate(futures):
            results[i] = fut.result()
            show(i, cells[i], results[i], None)
    return results


def _ch6_cell(controller: str, plant: str, scenario: str, seed: int) -> dict:
    """:func:`run_ch6` on the plant named ``plant``: a cell a worker process can be sent (a
    Hammerstein variant's plant factory is a closure, which does not pickle)."""
    return run_ch6(controller, variant(plant), scenario, seed)


def _ch7_cell(controller: str, plant: str, seed: int, hold_s: float, settle_s: float,
              extra_overrides: dict | None, global_set: tuple[str, ...]) -> dict:
    """:func:`run_ch7` on the plant named ``plant`` (see :func:`_ch6_cell`)."""
    return run_ch7(controller, variant(plant), seed, hold_s, settle_s, extra_overrides,
                   global_set)


def run_bench(args: argparse.Namespace, chapters: set[int]) -> dict:
    """Run the selected chapters; the data of the page (rows, verdicts, per-run figures)."""
    seeds = seeds_of(args)
    jobs = int(getattr(args, 'jobs', 1))
    out: dict = {'seeds': seeds, 'ch6': {}, 'ch7': {}}
    if 6 in chapters:
        plants = _select(args.ch6_plants, CH6_SET)
        ctrls = args.ch6_controllers.split(',')
        scen = args.ch6_scenarios.split(',')
        cells = [(c, pv.name, sc, seed) for pv in plants for c in ctrls for seed in seeds
                 for sc in scen]
        rows: list = [None] * len(cells)

        def show6(i, cell, res, wall):
            c, plant, sc, seed = cell
            rows[i] = ch6_row(c, plant, sc, res, seed)
            print(f'[ch6 {i + 1}/{len(cells)}] ' + ' | '.join(rows[i])
                  + ('' if wall is None else f'  [{wall:.1f} s]'), flush=True)
        results = _run_cells(_ch6_cell, cells, jobs, show6)
        runs = [{'controller': c, 'plant': plant, 'scenario': sc, 'seed': seed, **res}
                for (c, plant, sc, seed), res in zip(cells, results)]
        verdicts = []
        for c in ctrls:
            for pv in plants:
                failed_seeds, failed = [], []
                for seed in seeds:
                    mine = [r for r in runs if r['controller'] == c and r['plant'] == pv.name
                            and r['seed'] == seed]
                    bad = [f'seed {seed} {r["scenario"]}: {k}' for r in mine
                           for k, v in r['targets_met'].items() if not v]
                    if bad:
                        failed_seeds.append(seed)
                        failed += bad
                met = len(seeds) - len(failed_seeds)
                verdicts.append([c, pv.name, 'met' if not failed else 'NOT met',
                                 f'{met} of {len(seeds)}', '; '.join(failed) or '—'])
        out['ch6'] = {'plants': {pv.name: pv.description for pv in plants}, 'rows': rows,
                      'verdicts': verdicts, 'runs': runs}
    if 7 in chapters:
        plants = _select(args.ch7_plants, CH7_SET)
        ctrls = args.ch7_controllers.split(',')
        extra = NO_DRIFT if getattr(args, 'no_drift', False) else None
        global_set = tuple(getattr(args, 'global_set', ()) or ())
        cells = [(c, pv.name, seed, args.hold, args.settle, extra, global_set)
                 for pv in plants for seed in seeds for c in ctrls]
        rows = [None] * len(cells)

        def show7(i, cell, r, wall):
            c, plant, seed = cell[:3]
            rows[i] = ch7_row(c, plant, r, seed)
            print(f'[ch7 {i + 1}/{len(cells)}] ' + ' | '.join(rows[i])
                  + f'  [{r["wall_s"]:.1f} s]', flush=True)
        found = _run_cells(_ch7_cell, cells, jobs, show7)
        by_seed: dict[int, dict] = {seed: {} for seed in seeds}
        for (c, plant, seed, *_), r in zip(cells, found):
            by_seed[seed][(c, plant)] = r
        verdicts, summary = [], []
        for pv in plants:
            oks = []
            for seed in seeds:
                ok, text = ch7_verdict(by_seed[seed], pv.name)
                oks.append(ok)
                verdicts.append([pv.name, str(seed),
                                 '—' if ok is None else ('met' if ok else 'NOT met'), text])
                print(f'[ch7 verdict] {pv.name} seed {seed}: {verdicts[-1][2]}: {text}',
                      flush=True)
            if any(ok is None for ok in oks):
                summary.append([pv.name, '—', 'not run'])
                continue
            failed = [str(seed) for seed, ok in zip(seeds, oks) if not ok]
            summary.append([pv.name, f'{oks.count(True)} of {len(seeds)}',
                            ', '.join(failed) or '—'])
        out['ch7'] = {'plants': {pv.name: pv.description for pv in plants}, 'rows': rows,
                      'verdicts': verdicts, 'summary': summary,
                      'runs': [{'controller': c, 'plant': plant, 'seed': seed, **r}
                               for (c, plant, seed, *_), r in zip(cells, found)]}
    return out


def write_page(args: argparse.Namespace, out: dict) -> ResultsPage:
    """The results page of a run."""
    page = ResultsPage(
        args.page, 'Every controller on every plant of the model-mismatch set (pure Python)',
        command=None,
        note=(f'{_seeds_text(seeds_of(args))}, one run per cell and seed; every seed is '
              f'judged on its own (a seed that fails is counted, not averaged). Plants: '
              f'`tse_sim.mismatch_set`'
              f'. ch. 6: `bench_mpc_tuning` scenarios in `MpcLoop` (EWMA α 0.03, 1 s samples, '
              f'AUTO at 5 s from the held commands), targets of `closed_loop_report.TARGETS`, '
              f'violations counted on the command stream, the held commands at every 0.1 s '
              f'plant step and the measured N, F (`actuator_checks`). ch. 7: `speed_range` '
              f'(first tread {args.settle:.0f} s, treads {args.hold:.0f} s) through '
              f'`run_closed_loop`; on a Hammerstein plant the treads go to the same speeds '
              f'(set-points from its own static map). Targets (issue 15): shipped n-MPC '
              f'(`{SHIPPED_NMPC}`) IAE ≤ 1.10 × n-PI IAE and TV(N) ≤ n-PI TV(N) / 3 on every '
              f'plant; the ch. 6 controller meets the tm_step / pm_step / pp_disturbance '
              f'targets on every plant. Two settings were chosen on this set, on seed 0, so '
              f'their seed-0 verdicts are in-sample and the other seeds\' are not: the move '
              f'weight 0.15 of `nmpc_global` (the `nmpc` node\'s default; 0.3 before), from '
              f'a sweep on seed 0 (move weight 0.1 / 0.15, disturbance ratio 0.2 / 0.4), and '
              f'the whole tuning of `mpc_robust` (graph `closed_loop_mpc_robust`, from a sweep '
              f'on seed 0 checked on seeds 1 and 2: design note '
              f'2026-12-25-ch6-robust-tuning); nothing else was tuned for this page.'
              + _variations_text(args)))
    if out['ch6']:
        page.table(['plant', 'what it changes'], list(out['ch6']['plants'].items()),
                   caption='ch. 6 plants (profile `thesis_ch6`).')
        page.table(CH6_HEADER, out['ch6']['rows'],
                   caption='ch. 6: controller × plant × scenario. settle/recover: settling '
                           'time after the set-point step, recovery time after the '
                           'polypropylene (10 s moving average; bands 0.2 °C, 5 psi; never = '
                           'not inside the band at the end). P_m dev/noise: largest 10 s-mean '
                           'P_m deviation vs 2σ of the raw noise (tm_step).')
        page.table(['controller', 'plant', 'verdict', 'seeds met', 'targets failed'],
                   out['ch6']['verdicts'],
                   caption='ch. 6 per controller and plant: all the targets of the three '
                           'scenarios, on every seed.')
    if out['ch7']:
        page.table(['plant', 'what it changes'], list(out['ch7']['plants'].items()),
                   caption='ch. 7 plants.')
        page.table(CH7_HEADER, out['ch7']['rows'],
                   caption='ch. 7: controller × plant on speed_range. worst dip / kick / '
                           'overshoot: largest inverse-response dip, overshoot within '
                           f'{KICK_WINDOW_S:.0f} s of the step and overshoot over the whole '
                           'tread, at treads where a weight changes by more than 0.25.')
        page.table(['N rpm', 'eq. 7.3 (model) °C/rpm', 'Hammerstein °C/rpm', 'plant / model'],
                   static_gain_rows(),
                   caption='ch. 7: static gain dT_m/dN of the global model eq. 7.3 (what '
                           f'`{SHIPPED_NMPC}` plans with) and of the Hammerstein plant (Table '
                           '7.1\'s local gains); a ratio above 1: the plant moves more than '
                           'the planner expects.')
        page.table(['plant', 'seeds met', 'seeds failed'], out['ch7']['summary'],
                   caption=f'ch. 7 per plant, issue 15\'s target: `{SHIPPED_NMPC}` against '
                           f'`{NPI}` on the same seed; plants met on every seed: '
                           f'{sum(1 for r in out["ch7"]["summary"] if r[2] == "—")} of '
                           f'{len(out["ch7"]["summary"])}.')
        page.table(['plant', 'seed', 'verdict', 'figures'], out['ch7']['verdicts'],
                   caption=f'ch. 7 per plant and seed: `{SHIPPED_NMPC}` against `{NPI}`.')
    return page


if __name__ == '__main__':
    sys.exit(main())
