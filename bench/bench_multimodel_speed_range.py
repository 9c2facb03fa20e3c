#!/usr/bin/env python3
"""Scenario ``speed_range`` in pure Python: n-PI, n-MPC (fused, blended), linear MPC at 130 rpm.

``mpc_130`` is the project's linear MPC core (:class:`tse_mpc.mpc_core.MpcController`) on
the 130 rpm local model with the same horizons and weights (it has no input weight). Each
controller runs against its own ``tse_sim`` ``thesis_ch7`` plant (same seed, 0.1 s
step, full noise and disturbances, F held at 6 kg/h) on the T_m staircase of
:func:`tse_mpc.speed_range.speed_range_staircase`; the scheduler's weights come from the
measured screw speed (triangular memberships unless ``--shape``). Violations are counted on
what the plant applied and measured (:func:`tse_mpc.speed_range.speed_range_metrics` on the
record's ``applied_rpm``), not on the limiter's output. Prints the metrics table
and writes ``metrics.json`` and one PNG per controller (T_m, set-point, noise band, N, h_i)
plus ``overview.png`` to ``--out``. The loop is the nodes' own code
(:func:`tse_mpc.closed_loop.run_closed_loop` on :class:`tse_mpc.multimodel_loop.MultimodelLoop`
and :mod:`tse_mpc.loop_controllers`): AUTO from t = 0, a controller sample every t_s, the
command sent to the drive every 0.1 s moved towards the controller's latest command within
the rate limit.

Usage::

    .venv/bin/python bench/bench_multimodel_speed_range.py [--out runs/speed_range/]
        [--seed 3] [--controllers npi,nmpc_fused,nmpc_blended,mpc_130] [--shape triangular]
        [--move-weight 1.0] [--horizon 10] [--hold 900] [--no-drift] [--no-plots]
        [--global-set KEY=VALUE] [--plant-set KEY=VALUE] [--results-dir DIR]

With ``--results-dir docs/results`` it also writes ``multimodel_speed_range.md`` and
``multimodel_speed_range.json`` there (:mod:`tse_bringup.results_page`), with copies of the
PNGs next to them (``multimodel_speed_range_overview.png``, ``multimodel_speed_range_<name>.png``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import yaml

from tse_bringup.base_node import parameters_with_defaults
from tse_bringup.graph_description import GraphDescription
from tse_bringup.results_page import ResultsPage
from tse_mpc.closed_loop import ClosedLoop, run_closed_loop
from tse_mpc.control_move import Level
from tse_mpc.estimator import EstimatorSettings
from tse_mpc.limits import InputLimits
from tse_mpc.loop_controllers import (
    LoopController, NmpcLoopController, NpiLoopController, SampleResult)
from tse_mpc.measurement_guard import GuardSettings
from tse_mpc.memberships import RegimeMemberships
from tse_mpc.model_file import model_from_dict
from tse_mpc.mpc_core import MpcController, MpcSettings
from tse_mpc.multimodel import local_tse_model, thesis_ch7_spec
from tse_mpc.multimodel_loop import MultimodelLoop
from tse_mpc.multimodel_node import common_specs
from tse_mpc.nmpc_control import MultimodelMpc, NmpcSettings
from tse_mpc.nmpc_node import nmpc_specs
from tse_mpc.npi_control import SpeedLimits, npi_from_spec
from tse_mpc.speed_range import (
    KICK_WINDOW_S, ClosedLoopRecord, noise_band_c, plot_speed_range, speed_range_metrics,
    speed_range_staircase)
from tse_sim.plant import ExtruderPlant
from tse_sim.profile import load_profile

CONTROLLERS = ('npi', 'nmpc_fused', 'nmpc_blended', 'mpc_130', 'nmpc_global')
GLOBAL_GRAPH = 'closed_loop_nmpc_global'
STEP_TIMES: dict[str, list[float]] = {}     # controller -> compute time of each n-MPC step (s)
DT = 0.1
PAGE = 'multimodel_speed_range'


class LinearMpcLoopController:
    """``mpc_130``: the project's linear MPC core behind the loop's per-sample verbs.

    It takes the scheduler's weights and ignores them (one model). It starts in AUTO from
    its initialisation (a MANUAL sample at t = 0, then AUTO), so it cannot track.
    """

    def __init__(self, core: MpcController, names: tuple[str, ...]) -> None:
        self.core = core
        self.names = names

    def initialise(self, y: float | None, u: float) -> None:
        self.core.step(np.array([y]), 0.0, np.array([u]))
        ok, why = self.core.set_auto(True, np.array([u]))
        if not ok:
            raise SystemExit(f'mpc_130: cannot switch to auto: {why}')

    def track(self, now_s, y, u, h, r, speed_rpm) -> None:
        raise NotImplementedError('mpc_130 runs in AUTO from the start')

    def step(self, now_s: float, y: float, r: float, h, speed_rpm: float,
             weights_reason: str = '') -> SampleResult:
        self.core.set_setpoint(np.array([r]))
        move = self.core.step(np.array([y]), now_s)
        return SampleResult(float(move.commands[0]), move.level, move.status, move.message,
                            step_time_s=move.step_time_s)

    def set_limits(self, limits: SpeedLimits) -> None:
        raise NotImplementedError('mpc_130: limits are fixed for a run')

    def reset(self) -> None:
        self.core.reset()


def make_controller(name: str, args: argparse.Namespace, limits: SpeedLimits
                    ) -> LoopController:
    """The controller ``name`` behind the loop's per-sample verbs."""
    spec = thesis_ch7_spec()
    mpc_settings = dict(ts_s=args.ts, limits=limits, move_weight=args.move_weight,
                        input_weight=args.input_weight, output_weight=1.0,
                        horizon=args.horizon, control_horizon=args.control_horizon,
                        disturbance_noise_ratio=args.dist_ratio)
    if name == 'npi':
        return NpiLoopController(npi_from_spec(spec, limits=limits, ts_s=args.ts,
                                               setpoint_weight=args.setpoint_weight),
                                 spec.names)
    if name == 'mpc_130':
        # the project's linear MPC core on the 130 rpm local model (no input weight w_u)
        core = MpcController(
            model_from_dict(local_tse_model(spec.regimes[1], with_noise=False)),
            MpcSettings(ts=args.ts, prediction_horizon=args.horizon, control_horizon=1,
                        output_weights=(1.0,), move_weights=(args.move_weight ** 2,),
                        limits=InputLimits((limits.u_min_rpm,), (limits.u_max_rpm,),
                                           (limits.rate_rpm_s,)),
                        reference_time_constant_s=(0.0,),
                        estimator=EstimatorSettings(disturbance_noise_ratio=args.dist_ratio),
                        guard=GuardSettings((100.0,), (350.0,), 10.0)))
        return LinearMpcLoopController(core, spec.names)
    if name not in ('nmpc_fused', 'nmpc_blended', 'nmpc_global'):
        raise SystemExit(f'unknown controller {name!r}; choose from {CONTROLLERS}')
    if name == 'nmpc_global':
        mpc_settings.update(global_settings(args))
    return NmpcLoopController(
        MultimodelMpc(spec, NmpcSettings(variant=name.split('_')[1], **mpc_settings)))


def _key_values(items: list[str]) -> dict:
    """``['key=value', ...]`` -> {key: value} (values parsed as YAML)."""
    out = {}
    for item in items:
        key, _, value = item.partition('=')
        out[key] = yaml.safe_load(value)
    return out


def global_settings(args: argparse.Namespace) -> dict:
    """``nmpc_global`` tuning: the n-MPC parameters graph ``closed_loop_nmpc_global`` starts its
    node with (the node's defaults, its params files and inline values) unless
    ``--global-set key=value`` overrides one (keys of :class:`NmpcSettings`)."""
    graph = GraphDescription.load(GLOBAL_GRAPH)
    node = next(n for n in graph.nodes if n.module == 'tse_mpc.nmpc_node')
    p = parameters_with_defaults(node.effective_parameters(), common_specs() + nmpc_specs(),
                                 node.name)
    if p['variant'] != 'global':
        raise SystemExit(f'graph {GLOBAL_GRAPH} runs variant {p["variant"]!r}, not global')
    fields = {f.name for f in dataclasses.fields(NmpcSettings)}
    params = {s.name: p[s.name] for s in nmpc_specs()
              if s.name in fields and s.name != 'variant'}
    return {**params, **_key_values(args.global_set)}


def _overrides(args: argparse.Namespace) -> dict:
    """``--no-drift``: switch off the hour-scale wander and the heat-loss drift only."""
    out = {'noise.wander.enabled': False, 'noise.drift.enabled': False} if args.no_drift \
        else {}
    out.update(_key_values(args.plant_set))    # model mismatch: the plant differs from Table 7.1
    return out


def run(name: str, args: argparse.Namespace) -> tuple[ClosedLoopRecord, float]:
    """One closed loop; returns the record and the wall time (s)."""
    limits = SpeedLimits(args.n_min, args.n_max, args.rate)
    spec = thesis_ch7_spec()
    mem = RegimeMemberships(spec.membership_settings(args.shape))
    stair = speed_range_staircase(hold_s=args.hold, settle_s=args.settle)
    plant = ExtruderPlant(load_profile('thesis_ch7', overrides=_overrides(args)), seed=args.seed,
                          dt_s=DT)
    loop = ClosedLoop(MultimodelLoop(make_controller(name, args, limits), limits), mem,
                      ts_s=args.ts, dt_s=DT)

    def on_sample(t: float, res: SampleResult) -> None:
        if name.startswith('nmpc'):
            STEP_TIMES.setdefault(name, []).append(res.step_time_s)
        if res.level >= Level.ERROR:
            print(f'[{name}] t={t:.0f} s {res.status}: {res.message}', file=sys.stderr)

    t0 = time.perf_counter()
    rec = run_closed_loop(plant, loop, stair.setpoint_at, stair.duration_s, on_sample)
    return rec, time.perf_counter() - t0


def overview(recs: dict[str, ClosedLoopRecord], band: float, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(2, 1, figsize=(11, 7), sharex=True)
    first = next(iter(recs.values()))
    tm = first.time_s / 60.0
    ax[0].step(tm, first.setpoint_c, where='post', color='k', lw=1.2, label='set-point')
    ax[0].fill_between(tm, first.setpoint_c - band, first.setpoint_c + band, step='post',
                       color='k', alpha=0.12)
    for name, rec in recs.items():
        ax[0].plot(tm, np.convolve(rec.melt_temperature_c, np.ones(50) / 50, mode='same'),
                   lw=0.8, label=f'{name} (5 s mean)')
        ax[1].step(tm, rec.command_rpm, where='post', lw=0.8, label=name)
    ax[0].set_ylabel('T_m [degC]')
    ax[1].set_ylabel('N command [rpm]')
    ax[1].set_xlabel('time [min]')
    ax[0].legend(fontsize=8)
    ax[1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--out', default='runs/speed_range/')
    ap.add_argument('--seed', type=int, default=3)
    ap.add_argument('--controllers', default=','.join(CONTROLLERS))
    ap.add_argument('--shape', default='triangular')
    ap.add_argument('--ts', type=float, default=4.0)
    ap.add_argument('--horizon', type=int, default=10)
    ap.add_argument('--control-horizon', type=int, default=1)
    ap.add_argument('--move-weight', type=float, default=1.0)
    ap.add_argument('--input-weight', type=float, default=0.01)
    ap.add_argument('--dist-ratio', type=float, default=1.0)
    ap.add_argument('--setpoint-weight', type=float, default=1.0)
    ap.add_argument('--hold', type=float, default=900.0)
    ap.add_argument('--settle', type=float, default=600.0)
    ap.add_argument('--n-min', type=float, default=95.0)
    ap.add_argument('--n-max', type=float, default=165.0)
    ap.add_argument('--rate', type=float, default=5.0)
    ap.add_argument('--global-set', action='append', default=[], metavar='KEY=VALUE',
                    help='override one nmpc_global setting of the graph (repeatable)')
    ap.add_argument('--plant-set', action='append', default=[], metavar='KEY=VALUE',
                    help='override a thesis_ch7 profile entry of the plant only (repeatable), '
                         'e.g. melt_temperature.multimodel.gamma=[0.0129,0.0126,0.0095]: the '
                         'controllers keep Table 7.1')
    ap.add_argument('--no-plots', action='store_true')
    ap.add_argument('--no-drift', action='store_true',
                    help='switch off the slow wander and drift (white noise and surging stay) '
                         'to tell kicks from slow disturbances')
    ap.add_argument('--results-dir', default='',
                    help=f"write {PAGE}.md/.json and the PNGs here (e.g. docs/results; '' = "
                         "do not)")
    args = ap.parse_args(argv)
    page = ResultsPage(
        PAGE, 'Multimodel control on `speed_range` (pure Python)',
        command=None if argv is None else [Path(sys.argv[0]).as_posix(), *argv],
        note=_page_note(args))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    prof = load_profile('thesis_ch7')
    band = noise_band_c(prof.noise.white_std['die/melt_temperature'],
                        prof.noise.surging.melt_temperature_std_c)
    spec = thesis_ch7_spec()
    mem = RegimeMemberships(spec.membership_settings(args.shape))
    limits = SpeedLimits(args.n_min, args.n_max, args.rate)
    stair = speed_range_staircase(hold_s=args.hold, settle_s=args.settle)
    results, recs = {}, {}
    for name in args.controllers.split(','):
        rec, wall = run(name, args)
        met = speed_range_metrics(rec, stair, mem, limits, band, controller_ts_s=args.ts)
        results[name] = {'metrics': met.row(), 'wall_s': wall,
                         'steps': [asdict(s) for s in met.steps]}
        if name in STEP_TIMES:
            ms = 1e3 * np.asarray(STEP_TIMES[name])
            results[name]['step_ms'] = {'p50': float(np.percentile(ms, 50)),
                                        'p99': float(np.percentile(ms, 99)),
                                        'max': float(ms.max())}
        recs[name] = rec
        if not args.no_plots:
            plot_speed_range(rec, band, out / f'{name}.png', spec.names,
                             f'speed_range: {name} (seed {args.seed})')
    if not args.no_plots:
        overview(recs, band, out / 'overview.png')
    cols = list(next(iter(results.values()))['metrics'])
    headline = (f'speed_range on thesis_ch7, seed {args.seed}, shape {args.shape}, '
                f'move weight {args.move_weight}, noise band +-{band:.3f} degC, '
                f'{stair.duration_s:.0f} s{", no wander/drift" if args.no_drift else ""}')
    print(headline)
    print(f'{"controller":<14}' + ''.join(f'{c:>18}' for c in cols) + f'{"wall s":>9}')
    metric_rows, step_rows = [], []
    for name, res in results.items():
        print(f'{name:<14}' + ''.join(f'{res["metrics"][c]:>18.3f}' for c in cols)
              + f'{res["wall_s"]:>9.1f}')
        metric_rows.append([name, *(f'{res["metrics"][c]:.3f}' for c in cols),
                            f'{res["wall_s"]:.1f}'])
    for name, res in results.items():
        if 'step_ms' in res:
            t = res['step_ms']
            print(f'{name}: compute per step p50 {t["p50"]:.2f} ms, p99 {t["p99"]:.2f} ms, '
                  f'max {t["max"]:.2f} ms')
            step_rows.append([name, f'{t["p50"]:.2f}', f'{t["p99"]:.2f}', f'{t["max"]:.2f}'])
    print('per tread: set-point degC: dip/kick/overshoot degC @ when the overshoot peaked (s '
          'after the step) [dominant regimes visited, * = crossing]')
    for name, res in results.items():
        print(f'  {name:<12} ' + ' '.join(_tread_cell(s, True) for s in res['steps'][1:]))
    (out / 'metrics.json').write_text(json.dumps(
        {'args': vars(args), 'noise_band_c': band, 'results': results}, indent=2))
    if args.results_dir:
        rdir = Path(args.results_dir)
        page.text(headline.replace('+-', '±').replace('degC', '°C') + '.')
        page.table(['controller', *cols, 'wall s'], metric_rows)
        if step_rows:
            page.table(['controller', 'p50 ms', 'p99 ms', 'max ms'], step_rows,
                       caption='Compute time per n-MPC step (wall time of the controller '
                               'step, every t_s).')
        treads = next(iter(results.values()))['steps'][1:]
        page.table(['set-point °C', *results],
                   [[f'{s["setpoint_c"]:.2f}', *(_tread_cell(res['steps'][1:][i], False)
                                                  for res in results.values())]
                    for i, s in enumerate(treads)],
                   caption='Per tread: dip/kick/overshoot °C @ when the overshoot peaked '
                           f'(s after the step; the kick is the overshoot within '
                           f'{KICK_WINDOW_S:.0f} s) [dominant regimes visited, * = crossing: a '
                           'weight changes by more than 0.25].')
        if not args.no_plots:
            rdir.mkdir(parents=True, exist_ok=True)
            for name in ['overview', *results]:
                dst = rdir / f'{PAGE}_{name}.png'
                shutil.copyfile(out / f'{name}.png', dst)
                page.figure(dst, f'speed_range: {name}', rdir)
        data = {'args': vars(args), 'noise_band_c': band, 'results': results}
        print(f'results: {page.write(rdir, data)}')
    return 0


def _tread_cell(s: dict, with_setpoint: bool) -> str:
    """One tread as the bench prints it: ``set-point: dip/kick/overshoot@s[regimes*]``."""
    head = f'{s["setpoint_c"]:.2f}: ' if with_setpoint else ''
    return (f'{head}{s["inverse_dip_c"]:.2f}/{s["kick_c"]:.2f}/{s["overshoot_c"]:.2f}'
            f'@{s["overshoot_at_s"]:.0f}'
            f'[{"".join(str(v + 1) for v in s["regimes_crossed"])}'
            f'{"*" if s["weight_change"] > 0.25 else ""}]')


def _page_note(args: argparse.Namespace) -> str:
    """What the results page measures, from the run's settings."""
    return (
        'Each controller against its own `tse_sim` `thesis_ch7` plant (seed '
        f'{args.seed}, 0.1 s step, full noise and disturbances'
        f'{" except the slow wander and drift" if args.no_drift else ""}, F held at 6 kg/h) on '
        f'the T_m staircase of `speed_range_staircase` (first tread {args.settle:.0f} s, then '
        f'seven treads of {args.hold:.0f} s across the three regimes and back); controllers '
        f'{", ".join(f"`{c}`" for c in args.controllers.split(","))}; scheduler weights from '
        f'the measured N ({args.shape} memberships); t_s {args.ts:g} s, horizon '
        f'{args.horizon}, control horizon {args.control_horizon}, move weight '
        f'{args.move_weight:g}, input weight {args.input_weight:g}, N within '
        f'{args.n_min:g}–{args.n_max:g} rpm at {args.rate:g} rpm/s'
        + (f'; plant changed: {", ".join(args.plant_set)}' if args.plant_set else '')
        + (f'; nmpc_global changed: {", ".join(args.global_set)}' if args.global_set else '')
        + '. Metrics: IAE of T_m; worst dip, kick (the overshoot within '
        f'{KICK_WINDOW_S:.0f} s of the step) and overshoot (over the whole tread) at treads '
        'where a weight changes by more than 0.25, on the 10 s moving average; TV(N) = total variation of the N command; violations = bound and '
        'rate violations of the N the plant applied (its held command at every 0.1 s step, '
        'the rate at that spacing) plus samples of the measured N outside the bounds by more '
        'than 1.5 rpm (drive offset and sensor noise). '
        'The bench prints no pass/fail; target: n-MPC below n-PI on IAE and TV, no kick '
        '(worst kick) beyond the T_m noise band (2σ of the white noise and the surging; its value is in '
        'the first line below).')


if __name__ == '__main__':
    sys.exit(main())
