"""Report of the open-loop step scenario: steady-state changes per step and the figure."""
from __future__ import annotations

from typing import Any

import numpy as np

from tse_bringup.run_figures import plot_extruder_run
from tse_bringup.run_series import TOPICS, load_run_series

__all__ = ['open_loop_report']


def _mean_between(series, a_s: float, b_s: float) -> float:
    t, y = series
    sel = (t >= a_s) & (t < b_s) & np.isfinite(y)
    return float(np.mean(y[sel])) if sel.any() else float('nan')


def open_loop_report(run: Any) -> dict[str, Any]:
    """Steady-state response to each step (last 60 s before the next step) and a figure."""
    s = load_run_series(run)
    missing = [t for t in TOPICS[:4] if t not in s]
    if missing:
        raise RuntimeError(f'bag {run.bag_path} lacks {missing}')
    windows = {'nominal': (0.0, 60.0), 'N150': (240.0, 300.0), 'N150_F7': (480.0, 540.0),
               'back': (720.0, 780.0)}
    levels = {name: {t: _mean_between(s[t], *w) for t in TOPICS[:4]}
              for name, w in windows.items()}

    def delta(a: str, b: str, topic: str) -> float:
        return round(levels[b][topic] - levels[a][topic], 3)

    metrics = {
        'samples': {t: int(len(s[t][0])) for t in TOPICS[:4]},
        'rate_hz': {t: round((len(s[t][0]) - 1) / (s[t][0][-1] - s[t][0][0]), 2)
                    for t in TOPICS[:4] if len(s[t][0]) > 1},
        'levels': {k: {t: round(v, 3) for t, v in d.items()} for k, d in levels.items()},
        'speed_step_10rpm': {'dT_m_C': delta('nominal', 'N150', 'die/melt_temperature'),
                             'dP_m_psi': delta('nominal', 'N150', 'die/melt_pressure')},
        'feed_step_1kgh': {'dT_m_C': delta('N150', 'N150_F7', 'die/melt_temperature'),
                           'dP_m_psi': delta('N150', 'N150_F7', 'die/melt_pressure')},
    }
    fig = plot_extruder_run(s, run.run_dir / 'open_loop_steps.png',
                            'Open-loop steps on the simulated ZSK-25 (N +10 rpm, F +1 kg/h)')
    run.figures.append(fig)
    return metrics
