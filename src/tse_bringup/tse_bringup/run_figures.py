"""Figures of a run like the thesis's Fig. 6.4-6.7: T_m, P_m, N and F over time."""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ['Series', 'plot_extruder_run']

Series = tuple[np.ndarray, np.ndarray]  # (time in s, values)

_PANELS = (
    ('die/melt_temperature', 'T_m (°C)', ('mpc/setpoint/melt_temperature',)),
    ('die/melt_pressure', 'P_m (psi)', ('mpc/setpoint/melt_pressure',)),
    ('drive/screw_speed', 'N (rpm)', ('drive/screw_speed/command',)),
    ('feeder/feed_rate', 'F (kg/h)', ('feeder/feed_rate/command',)),
)


def plot_extruder_run(series: Mapping[str, Series], out_path: Path, title: str,
                      extra: Mapping[str, Series] | None = None,
                      filtered: Mapping[str, Series] | None = None) -> Path:
    """Four stacked panels: measured (solid), filtered (thin), set-point/command (dashed).

    Parameters
    ----------
    series : mapping topic -> (t_s, values)
        Relative topic names as in the interface table (``die/melt_temperature``, ...).
    out_path : Path
        PNG to write.
    title : str
        Figure title.
    extra : mapping, optional
        Dashed reference lines per panel topic (e.g. set-points), overriding the defaults.
    filtered : mapping, optional
        Filtered signals per panel topic, drawn thin.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True)
    for ax, (topic, label, refs) in zip(axes, _PANELS):
        if topic in series:
            t, y = series[topic]
            ax.plot(t / 60.0, y, lw=0.6, color='0.35', label='measured')
        if filtered and topic in filtered:
            t, y = filtered[topic]
            ax.plot(t / 60.0, y, lw=1.2, color='tab:blue', label='filtered')
        ref_series = {}
        for ref in refs:
            if ref in series:
                ref_series[ref] = series[ref]
        if extra and topic in extra:
            ref_series = {'reference': extra[topic]}
        for name, (t, y) in ref_series.items():
            ax.step(t / 60.0, y, where='post', lw=1.2, ls='--', color='tab:red',
                    label='command' if 'command' in name else 'set-point')
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        ax.legend(loc='upper right', fontsize=8)
    axes[-1].set_xlabel('time (min)')
    fig.suptitle(title)
    fig.tight_layout()
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_path, dpi=110)
    plt.close(fig)
    return out_path
