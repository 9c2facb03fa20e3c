"""A scenario run's bag as time series: relative topic -> (t in s, values)."""
from __future__ import annotations

from typing import Any

import numpy as np

from tse_bringup.bag_reader import read_bag_series

__all__ = ['TOPICS', 'load_run_series']

TOPICS = ('die/melt_temperature', 'die/melt_pressure', 'drive/screw_speed', 'feeder/feed_rate',
          'drive/screw_speed/command', 'feeder/feed_rate/command', 'drive/torque',
          'zone_a/melt_temperature', 'zone_a/melt_pressure', 'zone_b/melt_pressure')


def load_run_series(run: Any, topics=TOPICS) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Relative topic -> (t in s from the first sample of the run, values) from the run's bag."""
    raw = read_bag_series(run.bag_path, [run.topic(t) for t in topics])
    starts = [v[0][0] for v in raw.values() if len(v[0])]
    t0 = min(starts) if starts else 0
    out = {}
    for t in topics:
        key = run.topic(t)
        if key in raw and len(raw[key][0]):
            t_ns, y = raw[key]
            out[t] = ((np.asarray(t_ns) - t0) * 1e-9, np.asarray(y, dtype=float))
    return out

