"""``tse scenario speed_range --controller C --robustness N`` for the ch. 7 controllers (no ROS).

N plants are drawn from the local models' standard errors (:mod:`tse_mpc.local_model_draws`,
Table 7.1 for ``thesis_ch7``): the simulator's eq. 7.3 plant (``thesis_ch7``) with every
regime's beta and gamma drawn, draws that are not stable rejected and counted. On each plant
the scenario's controller and the n-PI (the reference of issue 15's target) run the
scenario's T_m staircase, each built as its graph's node builds it
(:func:`tse_mpc.nmpc_node.nmpc_factory`, :func:`tse_mpc.npi_node.npi_factory`), through the
nodes' loop code (:func:`tse_mpc.closed_loop.run_closed_loop` on
:class:`tse_mpc.multimodel_loop.MultimodelLoop`, the scheduler's weights from the measured
speed), the same plant seed on every draw. Violations are counted on what the plant applied
and measured (:func:`tse_mpc.speed_range.speed_range_metrics`). Per draw: IAE, TV(N),
violations of both, and the target (controller IAE <= 1.10 x the n-PI's on the same plant,
TV(N) <= a third, zero violations); a run that raises is reported as failed, never dropped.
"""
from __future__ import annotations

import json
import math
import os
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ['CH7_MODULES', 'IAE_MARGIN', 'TV_FRACTION', 'ControllerSetup', 'is_ch7_controller',
           'controller_setup', 'staircase_of', 'draw_overrides', 'run_draw', 'run']

#: Node modules whose controllers this runner plays.
CH7_MODULES = ('tse_mpc.nmpc_node', 'tse_mpc.npi_node')
#: Issue 15: the controller's IAE at most 10 % above the n-PI's, at most a third of its TV(N).
IAE_MARGIN = 1.10
TV_FRACTION = 1.0 / 3.0
REFERENCE = 'npi'
DT_S = 0.1


@dataclass(frozen=True)
class ControllerSetup:
    """A graph node's controller as the runner needs it."""

    name: str
    graph: str
    factory: Callable[[], Any]
    limits: Any
    ts_s: float
    model_file: str
    parameters: dict[str, Any]      # the node's full set: defaults, params files, inline values


def _graph_node(graph_name: str, node_name: str | None = None) -> tuple[Any, Any]:
    from tse_bringup.graph_description import GraphDescription, GraphError

    try:
        graph = GraphDescription.load(graph_name)
    except (GraphError, OSError) as exc:
        raise ValueError(f'graph {graph_name!r}: {exc}') from None
    if node_name is None:
        node = next((n for n in graph.nodes if n.module in CH7_MODULES), None)
    else:
        node = next((n for n in graph.nodes if n.name == node_name), None)
    if node is None:
        raise ValueError(f'graph {graph.name} has no ch. 7 controller node '
                         f'{node_name or ""}'.rstrip())
    return graph, node


def is_ch7_controller(scenario: Any) -> bool:
    """Whether the scenario's controller node is an n-PI or n-MPC node."""
    try:
        _, node = _graph_node(scenario.graph, scenario.controller)
    except ValueError:
        return False
    return node.module in CH7_MODULES


def controller_setup(graph_name: str, node_name: str | None = None) -> ControllerSetup:
    """The controller of ``node_name`` (default: the graph's n-PI/n-MPC node) as built from
    its graph's parameters; ValueError on a bad configuration."""
    from tse_mpc.multimodel_node import speed_limits
    from tse_mpc.nmpc_node import nmpc_factory
    from tse_mpc.npi_node import npi_factory

    graph, node = _graph_node(graph_name, node_name)
    if node.module not in CH7_MODULES:
        raise ValueError(f'{node.name} of graph {graph.name} is a {node.module} node, not an '
                         f'n-PI or n-MPC')
    overrides = node.effective_parameters()
    factory, p = (npi_factory if node.module == 'tse_mpc.npi_node' else nmpc_factory)(overrides)
    return ControllerSetup(node.name, graph.name, factory, speed_limits(p), float(p['ts_s']),
                           str(p['model_file']), p)


def staircase_of(scenario: Any) -> Any:
    """The T_m set-point schedule of the scenario's actions as a
    :class:`tse_mpc.speed_range.Staircase` (the first set-point from t = 0: the pure loop is
    in AUTO from the start; actions at or after the scenario's end are left out)."""
    from tse_mpc.speed_range import SetpointStep, Staircase

    steps: list[SetpointStep] = []
    for a in scenario.actions:
        if a.t_s >= scenario.duration_s:     # --duration cut the run before it
            continue
        s = a.spec
        if a.kind == 'set' and s.get('param') == 'setpoint.melt_temperature':
            t = 0.0 if not steps else float(a.t_s)
            if steps and t <= steps[-1].start_s:
                steps[-1] = SetpointStep(steps[-1].start_s, float(s['value']))
            else:
                steps.append(SetpointStep(t, float(s['value'])))
        elif a.kind == 'call' and str(s.get('service', '')).endswith('/enable'):
            continue
        else:
            raise ValueError(f'scenario {scenario.name}: action {a.describe()!r} has no '
                             'pure-Python counterpart (the ch. 7 robustness loop plays the '
                             'T_m set-points)')
    if not steps:
        raise ValueError(f'scenario {scenario.name}: no T_m set-point')
    return Staircase(tuple(steps), float(scenario.duration_s))


def draw_overrides(draw: Any) -> dict[str, Any]:
    """The ``thesis_ch7`` profile overrides of a drawn set of local models."""
    return {'melt_temperature.multimodel.beta': list(draw.beta),
            'melt_temperature.multimodel.gamma': list(draw.gamma)}


def _one_run(setup: ControllerSetup, overrides: dict[str, Any], stair: Any, seed: int,
             memberships: Any, band: float) -> dict[str, Any]:
    from tse_mpc.closed_loop import ClosedLoop, run_closed_loop
    from tse_mpc.multimodel_loop import MultimodelLoop
    from tse_mpc.speed_range import speed_range_metrics
    from tse_sim.plant import ExtruderPlant
    from tse_sim.profile import load_profile

    plant = ExtruderPlant(load_profile('thesis_ch7', overrides=overrides), seed=seed, dt_s=DT_S)
    loop = ClosedLoop(MultimodelLoop(setup.factory(), setup.limits), memberships,
                      ts_s=setup.ts_s, dt_s=DT_S)
    t0 = time.perf_counter()
    rec = run_closed_loop(plant, loop, stair.setpoint_at, stair.duration_s)
    wall = time.perf_counter() - t0
    m = speed_range_metrics(rec, stair, memberships, setup.limits, band,
                            controller_ts_s=setup.ts_s)
    return {'iae': m.iae_c_s, 'tv_n': m.total_variation_rpm,
            'violations': m.bound_violations + m.rate_violations + m.measured_bound_violations,
            'worst_dip_c': m.worst_crossing_dip_c,
            'worst_overshoot_c': m.worst_crossing_overshoot_c,
            'worst_kick_c': m.worst_crossing_kick_c,
            'wall_s': wall, 'x_real_time': stair.duration_s / wall}


def run_draw(draw: Any, setups: dict[str, ControllerSetup], stair: Any, seed: int,
             memberships: Any, band: float, controller: str) -> dict[str, Any]:
    """Every controller of ``setups`` on one drawn plant; the verdict of ``controller``
    against the n-PI (or why a run failed)."""
    out: dict[str, Any] = {'draw': draw.index, 'beta': list(draw.beta),
                           'gamma': list(draw.gamma), 'gains': list(draw.gains()),
                           'runs': {}, 'failed': {}}
    for name, setup in setups.items():
        try:
            out['runs'][name] = _one_run(setup, draw_overrides(draw), stair, seed,
                                         memberships, band)
        except Exception as exc:                  # reported, never dropped
            out['failed'][name] = f'{type(exc).__name__}: {exc}'
            traceback.print_exc()
    if out['failed']:
        out['met'] = False
        return out
    c, r = out['runs'][controller], out['runs'][REFERENCE]
    out['iae_ratio'] = c['iae'] / r['iae']
    out['tv_ratio'] = c['tv_n'] / r['tv_n']
    out['targets'] = {'iae_within_10pct_of_npi': out['iae_ratio'] <= IAE_MARGIN,
                      'tv_at_most_a_third_of_npi': out['tv_ratio'] <= TV_FRACTION,
                      'zero_violations': c['violations'] == 0}
    out['met'] = all(out['targets'].values())
    return out


def _line(r: dict[str, Any], k: int, n: int, controller: str) -> str:
    if r['failed']:
        return f'[draw {k}/{n}] #{r["draw"]} failed: {r["failed"]}'
    c, p = r['runs'][controller], r['runs'][REFERENCE]
    gains = '/'.join(f'{g:.3f}' for g in r['gains'])
    return (f'[draw {k}/{n}] #{r["draw"]} K {gains}: {controller} IAE {c["iae"]:.1f} TV '
            f'{c["tv_n"]:.1f} viol {c["violations"]}; npi IAE {p["iae"]:.1f} TV '
            f'{p["tv_n"]:.1f}; ratios {r["iae_ratio"]:.2f} / {r["tv_ratio"]:.2f}: '
            f'{"met" if r["met"] else "NOT met"} ({c["x_real_time"]:.0f}x real time)')


def run(args: Any, scenario: Any, root: Path) -> int:
    """The ch. 7 Monte Carlo; exit codes as :mod:`tse_bringup.robustness_run`."""
    from tse_bringup.robustness_run import (EXIT_BAD_ARGS, EXIT_BELOW_REQUIRED,
                                            EXIT_DRAW_FAILED, EXIT_OK)
    from tse_mpc.local_model_draws import draw_local_models, load_local_uncertainty
    from tse_mpc.memberships import RegimeMemberships
    from tse_mpc.multimodel import load_multimodel
    from tse_mpc.speed_range import noise_band_c
    from tse_sim.profile import load_profile

    n = int(args.robustness)
    try:
        if n < 1:
            raise ValueError(f'--robustness must be >= 1, got {n}')
        if args.model:
            raise ValueError('--model is for the ch. 6 channels; the ch. 7 draws come from '
                             "the controller's model_file (its std entries)")
        if args.no_noise or args.nominal_model != 'thesis_ch6':
            raise ValueError('--no-noise and --nominal-model are for the ch. 6 loop; the ch. 7 '
                             'plant is the simulator\'s thesis_ch7 with its noise')
        stair = staircase_of(scenario)
        setup = controller_setup(scenario.graph, scenario.controller)
        setups = {setup.name: setup}
        if setup.name != REFERENCE:
            setups[REFERENCE] = controller_setup('closed_loop_npi', REFERENCE)
        model_path = None if setup.model_file == 'thesis_ch7' else setup.model_file
        unc = load_local_uncertainty(model_path)
        if args.scale != 1.0:
            unc = type(unc)(unc.names, unc.beta, unc.gamma,
                            tuple(args.scale * s for s in unc.beta_std),
                            tuple(args.scale * s for s in unc.gamma_std), unc.ts_s)
    except (ValueError, OSError) as exc:
        print(f'tse scenario: {exc}', file=sys.stderr)
        return EXIT_BAD_ARGS
    spec = load_multimodel(None if setup.model_file == 'thesis_ch7' else setup.model_file)
    memberships = RegimeMemberships(spec.membership_settings('triangular'))
    prof = load_profile('thesis_ch7')
    band = noise_band_c(prof.noise.white_std['die/melt_temperature'],
                        prof.noise.surging.melt_temperature_std_c)
    draws = draw_local_models(unc, n, np.random.default_rng(args.seed))
    print(f'[tse] robustness {scenario.name} ({setup.name} of graph {setup.graph} against '
          f'{REFERENCE}), {n} draws of {", ".join(unc.names)} (std x {args.scale:g}), draw '
          f'seed {args.seed}, plant seed 0, {stair.duration_s:.0f} s sim each',
          file=sys.stderr)
    started, load_start = time.monotonic(), os.getloadavg()
    results, rejected = [], []
    accepted = [d for d in draws if not d.rejected]
    for d in draws:
        if d.rejected:
            rejected.append({'draw': d.index, 'reason': d.rejected})
            print(f'[draw] #{d.index} rejected: {d.rejected}', file=sys.stderr)
    for k, d in enumerate(accepted, 1):
        r = run_draw(d, setups, stair, 0, memberships, band, setup.name)
        results.append(r)
        print(_line(r, k, len(accepted), setup.name), file=sys.stderr, flush=True)
    wall = time.monotonic() - started
    summary = _summary(results, n, len(rejected), setup.name)
    out = {'scenario': scenario.name, 'controller': setup.name, 'graph': setup.graph,
           'parameters': setup.parameters, 'reference': REFERENCE, 'draw_seed': args.seed,
           'scale': args.scale, 'duration_s': stair.duration_s, 'summary': summary,
           'draws': results, 'rejected': rejected, 'wall_time_s': wall}
    root.mkdir(parents=True, exist_ok=True)
    path = root / 'robustness.json'
    path.write_text(json.dumps(out, indent=1, default=float) + '\n', encoding='utf-8')
    print(f'[tse] robustness: {path}', file=sys.stderr)
    print(json.dumps(summary, indent=2, default=float))
    if args.results_dir:
        _page(args, out, unc, load_start)
    if summary['failed']:
        return EXIT_DRAW_FAILED
    frac = summary['all_targets']['fraction']
    if args.require_fraction is not None and (frac or 0.0) < args.require_fraction:
        print(f'[tse] all-targets fraction {frac} below --require-fraction '
              f'{args.require_fraction:g}', file=sys.stderr)
        return EXIT_BELOW_REQUIRED
    return EXIT_OK


def _summary(results: list[dict[str, Any]], drawn: int, n_rejected: int, controller: str
             ) -> dict[str, Any]:
    ran = [r for r in results if not r['failed']]
    names = ('iae_within_10pct_of_npi', 'tv_at_most_a_third_of_npi', 'zero_violations')

    def frac(m: int) -> float | None:
        return m / len(results) if results else None

    targets = {}
    for t in names:
        m = sum(1 for r in ran if r['targets'][t])
        targets[t] = {'met': m, 'of': len(results), 'fraction': frac(m)}
    m = sum(1 for r in results if r['met'])
    speeds = {name: [r['runs'][name]['x_real_time'] for r in ran if name in r['runs']]
              for name in (controller, REFERENCE)}
    return {'draws': drawn, 'rejected_unstable': n_rejected, 'ran': len(results),
            'failed': len(results) - len(ran), 'targets': targets,
            'all_targets': {'met': m, 'of': len(results), 'fraction': frac(m)},
            'worst_iae_ratio': max((r['iae_ratio'] for r in ran), default=math.nan),
            'worst_tv_ratio': max((r['tv_ratio'] for r in ran), default=math.nan),
            'slowest_x_real_time': {k: min(v, default=math.nan) for k, v in speeds.items()}}


def _page(args: Any, out: dict[str, Any], unc: Any, started_load: Any) -> None:
    from tse_bringup.results_page import ResultsPage

    s, ctrl = out['summary'], out['controller']
    shown = ', '.join(f'{k}={v}' for k, v in sorted(out['parameters'].items()))
    page = ResultsPage(
        f'robustness_{out["scenario"]}_{ctrl}',
        f'Robustness of {ctrl} on {out["scenario"]}: {s["draws"]} plants drawn from Table 7.1',
        command=getattr(args, 'command_line', None), started_load=started_load,
        note=f'Pure-Python closed loops (`tse_bringup.robustness_ch7`): `{ctrl}` as graph '
             f'`{out["graph"]}` configures it ({shown or "defaults"}) and the reference '
             f'`{REFERENCE}`, both on their nominal models, against the `thesis_ch7` plant '
             f'(eq. 7.3) with every regime\'s beta and gamma drawn from independent normals '
             f'with the model file\'s standard errors x {out["scale"]:g} (the thesis gives no '
             f'covariance, so the static gains spread wider than the fit\'s own uncertainty), '
             f'draw seed {out["draw_seed"]}, plant noise seed 0 on every draw, the scenario\'s '
             f'T_m staircase from t = 0 ({out["duration_s"]:.0f} s). A draw that is not stable '
             f'is rejected and counted. Violations counted on what the plant applied and '
             f'measured. Target (issue 15): IAE <= 1.10 x the n-PI\'s on the same plant, '
             f'TV(N) <= a third of its, zero violations; fractions over the draws that ran, a '
             f'failed run counts as not met.')
    page.table(['regime', 'beta ± std', 'gamma ± std', 'static gain degC/rpm'],
               [[nm, f'{b:.4f} ± {sb:.3g}', f'{g:.5f} ± {sg:.2g}', f'{g / (1 + b):.4f}']
                for nm, b, g, sb, sg in zip(unc.names, unc.beta, unc.gamma, unc.beta_std,
                                            unc.gamma_std)], caption='Drawn parameters.')
    rows = [[k, v['met'], v['of'], _fmt(v['fraction'])] for k, v in s['targets'].items()]
    a = s['all_targets']
    rows.append(['**all targets**', a['met'], a['of'], _fmt(a['fraction'])])
    page.table(['target', 'met', 'of', 'fraction'], rows,
               caption=f'{s["draws"]} draws: {s["ran"]} run, {s["rejected_unstable"]} rejected '
                       f'as not stable, {s["failed"]} failed. Worst IAE ratio '
                       f'{_fmt(s["worst_iae_ratio"])}, worst TV(N) ratio '
                       f'{_fmt(s["worst_tv_ratio"])}.')
    drows = []
    for r in out['draws']:
        gains = ' / '.join(f'{g:.3f}' for g in r['gains'])
        if r['failed']:
            drows.append([r['draw'], gains, 'failed: ' + '; '.join(
                f'{k}: {v}' for k, v in r['failed'].items()), *([''] * 7)])
            continue
        c, p = r['runs'][ctrl], r['runs'][REFERENCE]
        drows.append([r['draw'], gains, 'met' if r['met'] else 'NOT met', f'{c["iae"]:.1f}',
                      f'{p["iae"]:.1f}', f'{r["iae_ratio"]:.2f}', f'{c["tv_n"]:.1f}',
                      f'{p["tv_n"]:.1f}', f'{r["tv_ratio"]:.2f}',
                      f'{c["violations"]} / {p["violations"]}'])
    for r in out['rejected']:
        drows.append([r['draw'], '—', 'rejected: ' + r['reason'], *([''] * 7)])
    page.table(['draw', 'K1 / K2 / K3 degC/rpm', 'verdict', f'{ctrl} IAE °C·s',
                f'{REFERENCE} IAE °C·s', 'IAE ratio', f'{ctrl} TV(N) rpm',
                f'{REFERENCE} TV(N) rpm', 'TV ratio', f'violations {ctrl} / {REFERENCE}'],
               drows, caption='Per draw.')
    speed = s['slowest_x_real_time']
    page.text('Speed, one core: the slowest run ' + ', '.join(
        f'`{k}` {_fmt(v, 0)}× real time' for k, v in speed.items()) + ' (target 500×).')
    png = Path(args.results_dir) / f'robustness_{out["scenario"]}_{ctrl}.png'
    _figure(out, png)
    page.figure(png, 'IAE and TV(N) ratios per draw', args.results_dir)
    print(f'[tse] results: {page.write(args.results_dir, out)}', file=sys.stderr)


def _figure(out: dict[str, Any], path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    ok = [r for r in out['draws'] if not r['failed']]
    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    x = [float(np.mean(r['gains'])) for r in ok]
    for a, key, limit, label in ((ax[0], 'iae_ratio', IAE_MARGIN, 'IAE / n-PI IAE'),
                                 (ax[1], 'tv_ratio', TV_FRACTION, 'TV(N) / n-PI TV(N)')):
        a.scatter(x, [r[key] for r in ok],
                  c=['tab:green' if r['met'] else 'tab:red' for r in ok])
        a.axhline(limit, color='k', ls='--', lw=1, label=f'target {limit:.2f}')
        a.set_xlabel('mean drawn static gain, degC/rpm')
        a.set_ylabel(f'{out["controller"]}: {label}')
        a.legend()
        a.grid(alpha=0.3)
    fig.suptitle(f'{out["scenario"]}, {out["controller"]} on plants drawn from Table 7.1 '
                 '(green: target met)')
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _fmt(v: Any, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '—'
    return f'{v:.{digits}f}'
