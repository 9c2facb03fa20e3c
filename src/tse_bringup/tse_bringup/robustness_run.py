"""``tse scenario NAME --robustness N``: the Monte-Carlo robustness run (no ROS).

Maps a shipped ch. 6 scenario onto a :class:`tse_mpc.robustness.LoopScenario` (the enable
call, the set-point changes and the event time of its actions), loads the uncertain channels
(``--model``: fit JSONs with their covariance, or model files with ``std``), runs
:func:`tse_mpc.robustness.run_robustness` with one progress line per draw, and writes
``robustness.json`` in the run directory and, with ``--results-dir``, a results page.

``pp_disturbance``: the polypropylene addition is a material event of the simulator that an
LTI plant does not have; its effect on T_m and P_m is taken from
:class:`tse_sim.plant.ExtruderPlant` in open loop (``thesis_ch6``, noise and drift off: the
difference between a run with the event and one without) and added to every drawn plant's
outputs.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path
import sys
import time
from typing import Any

import numpy as np

__all__ = ['loop_scenario', 'pp_output_disturbance', 'run', 'EXIT_OK', 'EXIT_DRAW_FAILED',
           'EXIT_BAD_ARGS', 'EXIT_BELOW_REQUIRED']

EXIT_OK = 0
EXIT_DRAW_FAILED = 1
EXIT_BAD_ARGS = 2
EXIT_BELOW_REQUIRED = 4


def loop_scenario(scenario: Any, duration_s: float | None = None):
    """The :class:`~tse_mpc.robustness.LoopScenario` of a loaded ``Scenario``.

    Raises
    ------
    ValueError
        An action the pure-Python loop cannot play (anything but the controller's enable,
        its set-points and the polypropylene event), or no enable call.
    """
    from tse_mpc.closed_loop_report import NOMINAL
    from tse_mpc.robustness import LoopScenario

    enable = None
    sp = {'T_m': NOMINAL['T_m'], 'P_m': NOMINAL['P_m']}
    changes: dict[float, dict[str, float]] = {}
    event = None
    for a in scenario.actions:
        s = a.spec
        if a.kind == 'call' and s.get('service', '').endswith('/enable') and s.get('data'):
            enable = a.t_s if enable is None else enable
        elif a.kind == 'call' and s.get('service', '').endswith('event/polypropylene'):
            event = a.t_s
        elif a.kind == 'set' and s.get('param') in ('setpoint.melt_temperature',
                                                    'setpoint.melt_pressure'):
            cv = 'T_m' if s['param'].endswith('temperature') else 'P_m'
            changes.setdefault(a.t_s, {})[cv] = float(s['value'])
        else:
            raise ValueError(f'scenario {scenario.name}: action {a.describe()!r} at {a.t_s:g} s '
                             'has no pure-Python counterpart (the robustness loop plays the '
                             'enable call, T_m/P_m set-points and the polypropylene event)')
    if enable is None:
        raise ValueError(f'scenario {scenario.name}: no controller enable call')
    steps = []
    for t in sorted(changes):
        sp.update(changes[t])
        steps.append((t, sp['T_m'], sp['P_m']))
    return LoopScenario(scenario.name, float(duration_s or scenario.duration_s), float(enable),
                        tuple(steps), event)


def pp_output_disturbance(t_event_s: float, duration_s: float, dt_s: float = 0.1):
    """``f(t) -> (dT_m, dP_m)``: the polypropylene addition's effect on the simulator's outputs.

    Two open-loop runs of ``ExtruderPlant`` (``thesis_ch6``, noise, wander and drift off) at
    the nominal commands, one with ``PolypropyleneAddition(0.5, 20)`` at ``t_event_s`` (as the
    scenario's ``extruder_sim/event/polypropylene`` and ``bench_mpc_tuning`` do); the
    difference, linearly interpolated.
    """
    from tse_sim.events import PolypropyleneAddition
    from tse_sim.plant import Commands, ExtruderPlant
    from tse_sim.profile import load_profile

    over = {'noise.enabled': False, 'noise.wander.enabled': False,
            'noise.drift.enabled': False}
    n = int(round(duration_s / dt_s)) + 1
    out = []
    for with_event in (False, True):
        plant = ExtruderPlant(load_profile('thesis_ch6', overrides=over), seed=0, dt_s=dt_s)
        plant.reset()
        y = np.empty((n, 3))
        done = False
        for k in range(n):
            m = plant.step(Commands(140.0, 6.0))
            if with_event and not done and m.time_s >= t_event_s:
                plant.inject(PolypropyleneAddition(0.5, 20.0))
                done = True
            y[k] = (m.time_s, np.nan if m.die_melt_temperature_c is None
                    else m.die_melt_temperature_c,
                    np.nan if m.die_melt_pressure_psi is None else m.die_melt_pressure_psi)
        out.append(y)
    t = out[0][:, 0]
    d = out[1][:, 1:] - out[0][:, 1:]
    d[~np.isfinite(d)] = 0.0
    d[t < t_event_s] = 0.0

    def f(ts: float) -> tuple[float, float]:
        return float(np.interp(ts, t, d[:, 0])), float(np.interp(ts, t, d[:, 1]))
    f.peak = (float(np.max(np.abs(d[:, 0]))), float(np.max(np.abs(d[:, 1]))))  # type: ignore
    return f


def _fmt(v: Any, digits: int = 1) -> str:
    if v is None:
        return '—'
    if isinstance(v, bool):
        return 'yes' if v else 'no'
    if isinstance(v, float):
        if math.isinf(v):
            return 'inf'
        if math.isnan(v):
            return 'nan'
        return f'{v:.{digits}f}'
    return str(v)


def _line(rec: dict[str, Any], n: int) -> str:
    head = f'[tse] draw {rec["draw"] + 1}/{n}'
    gains = ', '.join(f'{k} {v:.4g}' for k, v in rec['gain'].items())
    if rec.get('rejected'):
        return f'{head}: REJECTED unstable ({rec["rejected"]}); gains {gains}'
    if rec.get('error'):
        return f'{head}: FAILED {rec["error"]}'
    cv = rec['cv']
    key = {cv_: ('settling_time_s' if 'settling_time_s' in cv[cv_] else 'recovery_time_s')
           for cv_ in cv}
    parts = [f'{c} IAE {cv[c]["iae"]:.1f} {key[c].split("_")[0]} '
             f'{_fmt(cv[c].get(key[c]), 0)} s' for c in cv if key[c] in cv[c]]
    met = rec['targets_met']
    ok = sum(met.values())
    missed = '' if ok == len(met) else ' (missed ' + ', '.join(
        k for k, v in met.items() if not v) + ')'
    return (f'{head}: {"; ".join(parts)}; violations {rec["violations_total"]}; targets '
            f'{ok}/{len(met)}{missed}; gains {gains}; '
            f'{rec["sim_s"] / rec["wall_s"]:.0f}x real time')


def graph_controller_factory(scenario: Any) -> tuple[Any, str]:
    """A factory of the controller the scenario's graph runs as node ``scenario.controller``,
    with the parameters the graph gives it (params files, inline), and a line saying so.

    Only ``tse_mpc.mpc_node`` controllers can run on the drawn linear plants (``mpc_tuned``
    ...); raises ValueError for any other (the ch. 7 controllers schedule local models over
    the speed range, which a linear plant drawn around one point does not exercise).
    """
    from tse_bringup.graph_description import GraphDescription, GraphError

    try:
        graph = GraphDescription.load(scenario.graph)
    except (GraphError, OSError) as exc:
        raise ValueError(f'graph {scenario.graph!r} of the scenario: {exc}') from None
    node = next((n for n in graph.nodes if n.name == scenario.controller), None)
    if node is None:
        raise ValueError(f'graph {graph.name} has no node {scenario.controller!r}')
    if node.module != 'tse_mpc.mpc_node':
        raise ValueError(f'--robustness runs mpc-node controllers (mpc, mpc_tuned, ...) and the '
                         f'pi, and the n-PI and n-MPC nodes of ch. 7 '
                         f'(tse_bringup.robustness_ch7); {scenario.controller} is a '
                         f'{node.module} node')
    from tse_mpc.mpc_node import mpc_from_parameters

    params = node.effective_parameters()
    mpc_from_parameters(params)                      # refuse a bad configuration up front
    shown = ', '.join(f'{k}={v}' for k, v in sorted(params.items()) if k != 'start_auto')
    return (lambda: mpc_from_parameters(params),
            f'controller: node {node.name} of graph {graph.name} ({shown})')


def run(args: Any, scenario: Any, root: Path) -> int:
    """The Monte Carlo of ``tse scenario NAME --robustness N``; the exit code
    (``tse_bringup.cli_scenario.EXIT_ROBUSTNESS`` says what each means)."""
    from tse_mpc.model_file import load_model_file
    from tse_mpc.robustness import load_uncertainty, run_robustness

    from tse_bringup import robustness_ch7

    if robustness_ch7.is_ch7_controller(scenario):
        return robustness_ch7.run(args, scenario, root)
    n = int(args.robustness)
    controller = scenario.controller or 'mpc'
    try:
        if n < 1:
            raise ValueError(f'--robustness must be >= 1, got {n}')
        factory = None
        if controller not in ('mpc', 'pi'):
            factory, said = graph_controller_factory(scenario)
        sc = loop_scenario(scenario, args.duration)
        nominal = load_model_file(args.nominal_model)
        channels, notes = load_uncertainty(args.model or None, nominal)
        if factory is not None:
            notes.append(said)
    except (ValueError, OSError) as exc:
        print(f'tse scenario: {exc}', file=sys.stderr)
        return EXIT_BAD_ARGS
    disturbance = None
    if sc.disturbance_at_s is not None:
        disturbance = pp_output_disturbance(sc.disturbance_at_s, sc.duration_s)
        notes.append(f'polypropylene at {sc.disturbance_at_s:g} s: the simulator\'s open-loop '
                     f'response (peak {disturbance.peak[0]:.2f} degC, {disturbance.peak[1]:.1f} '
                     'psi) added to the outputs of every drawn plant')
    noise = (0.0, 0.0) if args.no_noise else None
    if noise is not None:
        notes.append('sensor noise off: P_m_moves_less_than_noise cannot hold (its band is '
                     'the noise)')
    for ch in channels:
        print(f'[tse] uncertain {ch.label} (ts {ch.ts:g} s, {ch.source}): '
              + ', '.join(f'{nm} {m:.4g} +- {s:.2g}' for nm, m, s in
                          zip(ch.names, ch.mean, np.sqrt(np.diag(ch.covariance))))
              + f'; gain {ch.gain():.4g}', file=sys.stderr)
    for note in notes:
        print(f'[tse] note: {note}', file=sys.stderr)
    print(f'[tse] robustness {sc.name} ({controller} on {nominal.name}), {n} draws, seed '
          f'{args.seed}, scale {args.scale:g}, {sc.duration_s:.0f} s sim each', file=sys.stderr)
    started, load_start = time.monotonic(), os.getloadavg()
    kwargs = {} if noise is None else {'noise_std': noise}
    res = run_robustness(nominal, channels, sc, n, seed=args.seed, controller=controller,
                         scale=args.scale, output_disturbance=disturbance,
                         progress=lambda r: print(_line(r, n), file=sys.stderr, flush=True),
                         notes=notes, controller_factory=factory, **kwargs)
    wall = time.monotonic() - started
    out = res.to_dict()
    out.update({'nominal_model': nominal.name, 'models': [str(m) for m in (args.model or [])],
                'seed': args.seed, 'scale': args.scale, 'duration_s': sc.duration_s,
                'noise': not args.no_noise, 'wall_time_s': wall})
    root.mkdir(parents=True, exist_ok=True)
    path = root / 'robustness.json'
    path.write_text(json.dumps(out, indent=1, default=float) + '\n', encoding='utf-8')
    s = res.summary
    lines = [f'{k}: {v["met"]}/{v["of"]}' + (f' = {v["fraction"]:.2f}' if v['of'] else '')
             for k, v in s['targets'].items()]
    a = s['all_targets']
    lines.append(f'all targets: {a["met"]}/{a["of"]}' + (f' = {a["fraction"]:.2f}'
                                                         if a['of'] else ''))
    print(f'[tse] {s["draws"]} draws: {s["ran"]} run, {s["rejected_unstable"]} rejected '
          f'(unstable), {s["failed"]} failed; {wall:.1f} s wall', file=sys.stderr)
    for ln in lines:
        print(f'[tse]   {ln}', file=sys.stderr)
    print(f'[tse] robustness: {path}', file=sys.stderr)
    print(json.dumps(s, indent=2, default=float))
    if args.results_dir:
        _page(args, res, out, sc, nominal.name, controller, load_start)
    if s['failed']:
        return EXIT_DRAW_FAILED
    if args.require_fraction is not None and (a['fraction'] or 0.0) < args.require_fraction:
        print(f'[tse] all-targets fraction {a["fraction"]} below --require-fraction '
              f'{args.require_fraction:g}', file=sys.stderr)
        return EXIT_BELOW_REQUIRED
    return EXIT_OK


def _page(args: Any, res: Any, out: dict[str, Any], sc: Any, nominal: str,
          controller: str, started_load: Any = None) -> None:
    from tse_bringup.results_page import ResultsPage

    s = res.summary
    page = ResultsPage(
        f'robustness_{sc.name}_{controller}',
        f'Robustness of {controller.upper()} on {sc.name}: {s["draws"]} plants drawn from the '
        'identified covariance', command=getattr(args, 'command_line', None),
        started_load=started_load,
        note=f'Pure-Python closed loops (`tse_mpc.robustness`): the {controller} '
             + (f'on its nominal model `{nominal}`' if controller in ('mpc', 'pi') else
                'as its graph configures it (model and weights: see the note below)')
             + f' (the `mpc` node\'s EWMA of P_m, 1 s samples, AUTO at '
             f'{sc.enable_at_s:g} s from the held commands) against linear plants whose '
             'uncertain channels are drawn from the multivariate normal of their parameters '
             f'(standard errors x {args.scale:g}; seed {args.seed}), the other channels '
             f'those of `{nominal}`, 0.1 s step, white sensor noise '
             f'{"off" if args.no_noise else "0.05 °C / 3 psi"}. A draw with a pole on or '
             'outside the unit circle is rejected and counted. Metrics and targets as the '
             'scenario report (`tse_mpc.closed_loop_report`), violations counted on what the '
             'plant received. Fractions are over the draws that ran.')
    page.table(['channel', 'ts s', 'source', 'parameters (mean ± std)', 'gain'],
               [[c['channel'], f'{c["ts"]:g}', c['source'],
                 ', '.join(f'{n} {m:.4g} ± {sd:.2g}' for n, m, sd in
                           zip(c['parameters'], c['mean'], c['std'])), f'{c["gain"]:.4g}']
                for c in res.channels], caption='Uncertain channels.')
    for note in res.notes:
        page.text(f'Note: {note}')
    rows = [[k, v['met'], v['of'], _fmt(v['fraction'], 2)] for k, v in s['targets'].items()]
    a = s['all_targets']
    rows.append(['**all targets**', a['met'], a['of'], _fmt(a['fraction'], 2)])
    page.table(['target', 'met', 'of', 'fraction'], rows,
               caption=f'{s["draws"]} draws: {s["ran"]} run, {s["rejected_unstable"]} rejected '
                       f'as unstable, {s["failed"]} failed.')
    names = list(s['targets'])
    drows = []
    for d in res.draws:
        gains = ', '.join(f'{v:.4g}' for v in d['gain'].values())
        if d.get('rejected') or d.get('error'):
            drows.append([d['draw'], gains, 'rejected: ' + d['rejected'] if d.get('rejected')
                          else 'failed: ' + d['error'], '', '', '', '', *([''] * len(names))])
            continue
        cv = d['cv']
        drows.append([d['draw'], gains, 'run', _fmt(cv['T_m']['iae']), _fmt(cv['P_m']['iae']),
                      _fmt(cv['T_m'].get('settling_time_s', cv['T_m'].get('recovery_time_s')),
                           0),
                      _fmt(cv['P_m'].get('settling_time_s', cv['P_m'].get('recovery_time_s')),
                           0),
                      *(_fmt(d['targets_met'].get(k)) for k in names)])
    page.table(['draw', 'gains (' + ', '.join(c['channel'] for c in res.channels) + ')',
                'outcome', 'IAE T_m', 'IAE P_m', 'T_m settle/recover s',
                'P_m settle/recover s', *names], drows, caption='Per draw.')
    print(f'[tse] results: {page.write(args.results_dir, out)}', file=sys.stderr)
