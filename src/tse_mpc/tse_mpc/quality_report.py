"""Report of a quality scenario on the graph (``grade_change``): from the run's bag.

Scored like the pure benchmark (:mod:`tse_mpc.quality_metrics`), but on what the graph
recorded: the simulator's true die MI (``quality/true_melt_index``, 1 Hz), the soft sensor's
estimate, the held lab value, the measured feed rate, and the command streams the actuators
received (``feeder/blend/command``, ``drive/screw_speed/command``,
``feeder/feed_rate/command``) at their recorded sim stamps. The grade changes are the
run's ``setpoint.melt_index`` actions.
"""
from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from tse_bringup.lab_result import (BLEND_COMMAND_TOPIC, LAB_MELT_INDEX_TOPIC, MELT_INDEX_TOPIC,
                                    TRUE_MELT_INDEX_TOPIC)
from tse_bringup.run_series import load_run_series
from tse_mpc.loop_metrics import resample
from tse_mpc.loop_metrics import STAMP_QUANTUM_S
from tse_mpc.quality_metrics import estimate_rmse, measured_off_spec, wire_checks

__all__ = ['quality_report', 'WIRE_LIMITS']

#: (low, high, rate per s) of every command as received: the MPC's and the MI controller's
#: node defaults.
WIRE_LIMITS = {'drive/screw_speed/command': (110.0, 170.0, 5.0),
               'feeder/feed_rate/command': (2.0, 10.0, 0.1),
               BLEND_COMMAND_TOPIC: (0.0, 1.0, 0.02)}


def _mi_changes(actions: list[dict[str, Any]]) -> list[tuple[float, float]]:
    out = []
    for a in actions:
        m = re.match(r'set \S+\.setpoint\.melt_index=(\S+)', a['action'])
        if m:
            out.append((float(a['t_s']), float(m.group(1))))
    return out


def quality_report(run: Any) -> dict[str, Any]:
    """Off-spec per grade change, soft-sensor and held-lab RMSE, wire checks."""
    topics = (TRUE_MELT_INDEX_TOPIC, MELT_INDEX_TOPIC, LAB_MELT_INDEX_TOPIC, 'feeder/feed_rate',
              *WIRE_LIMITS)
    s = load_run_series(run, topics)
    if TRUE_MELT_INDEX_TOPIC not in s:
        raise RuntimeError(f'bag {run.bag_path} lacks {TRUE_MELT_INDEX_TOPIC}: a simulated line '
                           'with a material section is needed')
    t_true, mi_true = s[TRUE_MELT_INDEX_TOPIC]
    grid = np.arange(math.ceil(t_true[0]), math.floor(t_true[-1]) + 1.0, 1.0)
    truth = resample(t_true, mi_true, grid)
    metrics: dict[str, Any] = {'evaluated_to_s': float(grid[-1]), 'changes': [], 'wire': {}}
    feed = (resample(*s['feeder/feed_rate'], grid) if 'feeder/feed_rate' in s
            else np.full(grid.size, math.nan))
    changes = _mi_changes(run.actions_done)
    start_mi = None
    ends = [c[0] for c in changes[1:]] + [float(grid[-1])]
    for (tc, mi_to), te in zip(changes, ends):
        mi_from = start_mi if start_mi is not None else float(np.nanmedian(
            truth[(grid > tc - 300.0) & (grid <= tc)]))
        r = measured_off_spec(grid, truth, feed, tc, te, mi_from, mi_to).to_dict()
        metrics['changes'].append({'t_s': tc, 'from': mi_from, 'to': mi_to, **r})
        # the same per change as numbers, so the results page tables them
        name = f'{mi_from:.2f}->{mi_to:.2f}'
        for key in ('transition_s', 'off_spec_s', 'off_spec_kg', 'after_s'):
            metrics.setdefault(key, {})[name] = r[key]
        start_mi = mi_to
    for key, label in ((MELT_INDEX_TOPIC, 'soft_sensor'), (LAB_MELT_INDEX_TOPIC, 'last_lab')):
        if key in s:
            t, y = s[key]
            est = resample(t, y, grid)
            sel = grid >= t[0]
            metrics[f'rmse_{label}'] = estimate_rmse(grid[sel], truth[sel], est[sel])[0]
    t_enable = min((float(a['t_s']) for a in run.actions_done if '/enable' in a['action']),
                   default=0.0)
    for topic, (lo, hi, rate) in WIRE_LIMITS.items():
        if topic in s:
            t, u = s[topic]
            metrics['wire'][topic] = wire_checks(t, u, lo, hi, rate, t_enable,
                                                 quantum_s=STAMP_QUANTUM_S).to_dict()
    metrics['violations_total'] = int(sum(w['bound_violations'] + w['rate_violations']
                                          for w in metrics['wire'].values()))
    metrics['targets_met'] = {
        'zero_violations': metrics['violations_total'] == 0,
        'every_change_settled': all(c['settled'] for c in metrics['changes'])
        and bool(metrics['changes'])}
    return metrics
