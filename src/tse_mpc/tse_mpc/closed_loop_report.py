"""Report of the thesis's closed-loop scenarios (ch. 6) from a run's bag: metrics and figure.

Targets checked (issue: EWMA filter and 2×2 MIMO MPC):

- ``tm_step``: T_m within ±0.2 °C of 212 °C in under 5 min and staying; P_m moving less than
  its noise band.
- ``pm_step``: P_m within ±5 psi of 370 psi in under 3 min.
- ``pp_disturbance``: T_m and P_m back within those bands in under 5 min.
- every run: zero bound and rate violations of both inputs, counted on what the actuators
  received and did (:func:`tse_mpc.loop_metrics.actuator_checks`): the recorded command
  stream at its true sim-time spacing, the held set-points ``drive/screw_speed/setpoint`` and
  ``feeder/feed_rate/setpoint`` and the measured N and F (a stream the bag lacks is listed in
  ``inputs.<name>.missing``).
"""
from __future__ import annotations

import re
from typing import Any

import numpy as np

from tse_bringup.run_figures import plot_extruder_run
from tse_bringup.run_series import load_run_series
from tse_mpc.loop_metrics import (
    MEASURED_TOL, STAMP_QUANTUM_S, CommandLimits, actuator_checks, integral_errors,
    moving_average, overshoot_percent, percentiles_ms, piecewise_reference, resample,
    settling_time, steady_state_error)

__all__ = ['closed_loop_report', 'targets_met', 'TARGETS', 'NOMINAL', 'LIMITS']

NOMINAL = {'T_m': 211.0, 'P_m': 350.0}
BANDS = {'T_m': 0.2, 'P_m': 5.0}
LIMITS = {'N': CommandLimits(110.0, 170.0, 5.0, 1.0), 'F': CommandLimits(2.0, 10.0, 0.1, 1.0)}
TARGETS = {  # scenario -> CV -> (target value, band, max settling/recovery seconds)
    'tm_step': {'T_m': (212.0, 0.2, 300.0)},
    'pm_step': {'P_m': (370.0, 5.0, 180.0)},
    'pp_disturbance': {'T_m': (211.0, 0.2, 300.0), 'P_m': (350.0, 5.0, 300.0)},
}
_CV_TOPIC = {'T_m': 'die/melt_temperature', 'P_m': 'die/melt_pressure'}
_SP_PARAM = {'T_m': 'setpoint.melt_temperature', 'P_m': 'setpoint.melt_pressure'}
_CMD_TOPIC = {'N': 'drive/screw_speed/command', 'F': 'feeder/feed_rate/command'}
_HELD_TOPIC = {'N': 'drive/screw_speed/setpoint', 'F': 'feeder/feed_rate/setpoint'}
_MEAS_TOPIC = {'N': 'drive/screw_speed', 'F': 'feeder/feed_rate'}
SMOOTH_S = 10.0
FINAL_WINDOW_S = 60.0


def _setpoint_changes(actions: list[dict[str, Any]]) -> dict[str, list[tuple[float, float]]]:
    out: dict[str, list[tuple[float, float]]] = {'T_m': [], 'P_m': []}
    for a in actions:
        m = re.match(r'set \S+\.(setpoint\.\w+)=(\S+)', a['action'])
        if m:
            for cv, param in _SP_PARAM.items():
                if m.group(1) == param:
                    out[cv].append((float(a['t_s']), float(m.group(2))))
    return out


def _first_time(actions: list[dict[str, Any]], needle: str) -> float | None:
    for a in actions:
        if needle in a['action']:
            return float(a['t_s'])
    return None


def targets_met(scenario: str, cv_metrics: dict[str, dict[str, Any]],
                violations: int) -> dict[str, bool]:
    """The scenario's target checks (:data:`TARGETS`) on its per-CV metrics.

    A CV's settling time after a set-point change, else its recovery time after the
    disturbance, must be within the target (neither: not met); for ``tm_step`` P_m must also
    move less than its noise band; every scenario needs zero violations. Shared by the graph
    report, the robustness runs and the mismatch bench.
    """
    checks = {}
    for cv, (_value, band, max_s) in TARGETS.get(scenario, {}).items():
        m = cv_metrics[cv]
        took = m.get('settling_time_s', m.get('recovery_time_s', float('inf')))
        checks[f'{cv}_within_{band:g}_in_{max_s:.0f}s'] = bool(took <= max_s)
    if scenario == 'tm_step':
        pm = cv_metrics['P_m']
        checks['P_m_moves_less_than_noise'] = bool(
            pm['max_deviation_smoothed_from_setpoint'] <= max(pm['noise_2sigma_raw'], 0.0))
    checks['zero_violations'] = violations == 0
    return checks


def closed_loop_report(run: Any) -> dict[str, Any]:
    """Metrics per CV and input, compute-time statistics, target checks; writes the figure."""
    ctrl = run.scenario.controller
    topics = (*_CV_TOPIC.values(), *_CMD_TOPIC.values(), *_MEAS_TOPIC.values(),
              *_HELD_TOPIC.values(),
              'die/melt_pressure/filtered', 'die/melt_temperature/filtered',
              f'{ctrl}/solve_time', 'mpc/solve_time')
    s = load_run_series(run, topics)
    missing = [t for t in (*_CV_TOPIC.values(), *_CMD_TOPIC.values()) if t not in s]
    if missing:
        raise RuntimeError(f'bag {run.bag_path} lacks {missing}')
    t_enable = _first_time(run.actions_done, '/enable') or 0.0
    t_dist = _first_time(run.actions_done, 'event/')
    changes = _setpoint_changes(run.actions_done)
    t_end = min(s[t][0][-1] for t in _CV_TOPIC.values())
    grid = np.arange(np.ceil(t_enable), np.floor(t_end) + 1.0, 1.0)
    metrics: dict[str, Any] = {'controller': ctrl, 'evaluated_from_s': float(t_enable),
                               'evaluated_to_s': float(t_end), 'cv': {}, 'inputs': {}}
    refs = {}
    for cv, topic in _CV_TOPIC.items():
        t, y = s[topic]
        y1 = resample(t, y, grid)
        r = piecewise_reference(grid, NOMINAL[cv], changes[cv])
        refs[cv] = (grid, r)
        ys = moving_average(y1, int(SMOOTH_S))
        iae, ise = integral_errors(grid, r, y1)
        m: dict[str, Any] = {'iae': iae, 'ise': ise,
                             'steady_state_error': steady_state_error(grid, r, y1,
                                                                      FINAL_WINDOW_S)}
        pre = (grid >= t_enable) & (grid < (changes[cv][0][0] if changes[cv] else
                                            (t_dist or grid[-1])))
        m['noise_2sigma_raw'] = float(2 * np.nanstd(y1[pre] - ys[pre])) if pre.sum() > 20 \
            else float('nan')
        if changes[cv]:
            t_step, new = changes[cv][-1]
            old = changes[cv][-2][1] if len(changes[cv]) > 1 else NOMINAL[cv]
            m['settling_time_s'] = settling_time(grid, ys, new, BANDS[cv], t_step)
            m['overshoot_percent'] = overshoot_percent(grid, ys, old, new, t_step)
        elif t_dist is not None:
            m['recovery_time_s'] = settling_time(grid, ys, NOMINAL[cv], BANDS[cv], t_dist)
            m['max_deviation_smoothed'] = float(np.nanmax(np.abs(ys[grid >= t_dist] -
                                                                 NOMINAL[cv])))
        else:
            m['max_deviation_smoothed'] = float(np.nanmax(np.abs(ys - r)))
        m['max_deviation_smoothed_from_setpoint'] = float(np.nanmax(np.abs(ys - r)))
        metrics['cv'][cv] = m
    for name, topic in _CMD_TOPIC.items():
        held, meas = s.get(_HELD_TOPIC[name]), s.get(_MEAS_TOPIC[name])
        metrics['inputs'][name] = actuator_checks(
            s[topic], LIMITS[name], setpoint=held, measured=meas,
            measured_tol=MEASURED_TOL[name], quantum_s=STAMP_QUANTUM_S, t_from_s=t_enable,
            command_from_s=t_enable - 1.0)
        metrics['inputs'][name]['missing'] = [
            t for t, v in ((_HELD_TOPIC[name], held), (_MEAS_TOPIC[name], meas)) if v is None]
    for key in (f'{ctrl}/solve_time', 'mpc/solve_time'):
        if key in s:
            metrics['compute'] = percentiles_ms(s[key][1], deadline_ms=1000.0)
            break
    metrics['violations_total'] = int(sum(v['bound_violations'] + v['rate_violations']
                                          for v in metrics['inputs'].values()))
    metrics['targets_met'] = targets_met(run.scenario.name.removesuffix('_virtual_devices'),
                                         metrics['cv'], metrics['violations_total'])
    extra = {_CV_TOPIC[cv]: refs[cv] for cv in refs}
    filtered = {k.replace('/filtered', ''): s[k] for k in s if k.endswith('/filtered')}
    fig = plot_extruder_run(
        s, run.run_dir / f'{run.scenario.name}_{ctrl}.png',
        f'{run.scenario.name} with {ctrl.upper()} on the simulated ZSK-25 (seed {run.seed})',
        extra=extra, filtered=filtered)
    run.figures.append(fig)
    return metrics
