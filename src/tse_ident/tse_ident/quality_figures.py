"""Figures of the quality correlation: thesis Fig. 4.3 (melt index) and Fig. 4.4 (viscosity).

A grid of log-log scatter plots, one per process output (2 x 3 for the six outputs of the
thesis): the lab value on x, the output's window mean on y, one open marker shape per blend
group (triangles, circles, squares for 30, 50, 70 % HDPE1 as in the thesis, then diamonds
...), the fitted line :math:`y = e^a x^b` and R^2 in the title. matplotlib with the Agg
backend (no display needed).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.ticker import LogFormatter  # noqa: E402
import numpy as np  # noqa: E402

from .quality_correlation import CorrelationResult  # noqa: E402

__all__ = ['FIGURE_NAMES', 'GROUP_MARKERS', 'plot_correlation', 'write_figures']

#: File names written by :func:`write_figures`, by what is on the x axis.
FIGURE_NAMES = {'melt_index': 'fig_4_3_melt_index.png', 'viscosity': 'fig_4_4_viscosity.png'}
#: Marker per blend group, by increasing blend (the thesis: triangles, circles, squares).
GROUP_MARKERS = ('^', 'o', 's', 'D', 'v', 'P', 'X', '*')
_NO_GROUP_MARKER = 'x'

_AXES = {'melt_index': ('melt_index_g_10min', 'melt index (g/10 min)', 'mi_fit',
                        'Fig. 4.3: melt index vs process outputs'),
         'viscosity': ('viscosity_pa_s', 'viscosity at 48 s$^{-1}$ (Pa s)', 'viscosity_fit',
                       'Fig. 4.4: viscosity vs process outputs')}
# units of the default outputs (the simulator's and the HMI's)
_UNITS = {'melt_pressure': 'psi', 'melt_temperature': 'degC', 'torque': 'N m'}


def _ylabel(channel: str) -> str:
    unit = _UNITS.get(channel.strip('/').split('/')[-1])
    return f'{channel} ({unit})' if unit else channel


def plot_correlation(result: CorrelationResult, path: str | Path, *,
                     against: str = 'melt_index', title: str | None = None) -> Path:
    """Draw the log-log grid of one lab quantity against every output and save a PNG.

    Parameters
    ----------
    result : CorrelationResult
    path : str or Path
        PNG file to write.
    against : {'melt_index', 'viscosity'}
        Fig. 4.3 or Fig. 4.4.
    title : str, optional
        Figure title (default: the thesis figure it reproduces).

    Returns
    -------
    Path
        ``path``.
    """
    if against not in _AXES:
        raise ValueError(f"against must be one of {sorted(_AXES)}, got {against!r}")
    field_name, xlabel, fit_attr, default_title = _AXES[against]
    table = result.table
    groups = table.groups
    markers = {g: (GROUP_MARKERS[i % len(GROUP_MARKERS)] if g is not None
                   else _NO_GROUP_MARKER) for i, g in enumerate(groups)}
    n = len(result.outputs)
    ncols = min(3, n)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.5 * nrows), squeeze=False)
    for ax in axes.flat[n:]:
        ax.set_visible(False)
    for ax, out in zip(axes.flat, result.outputs):
        ch = out.channel
        drawn = 0
        for g in groups:
            pts = [(getattr(s.result, field_name), s.stats[ch].mean) for s in table.samples
                   if s.group == g and ch in s.stats
                   and not math.isnan(getattr(s.result, field_name))]
            pts = [(x, y) for x, y in pts if x > 0.0 and y > 0.0]
            if not pts:
                continue
            x, y = np.array(pts).T
            label = 'no blend' if g is None else f'{g} HDPE1'
            if g is None:                    # 'x' has no face: colour the strokes
                ax.scatter(x, y, marker=markers[g], color=f'C{drawn}', label=label, zorder=3)
            else:                            # open markers, as in the thesis
                ax.scatter(x, y, marker=markers[g], facecolors='none',
                           edgecolors=f'C{drawn}', label=label, zorder=3)
            drawn += 1
        fit = getattr(out, fit_attr)
        if fit is not None:
            lo, hi = fit.x_range
            xs = np.geomspace(lo, hi, 50) if hi > lo else np.array([lo, hi])
            ax.plot(xs, fit.predict(xs), 'k-', lw=1.0, zorder=2)
            ax.set_title(f'{ch}\nR$^2$ = {fit.r2:.3f}, slope {fit.slope:.3g}', fontsize=9)
        else:
            ax.set_title(f'{ch}\nnot fitted', fontsize=9)
        if drawn:
            ax.set_xscale('log')
            ax.set_yscale('log')
            for axis in (ax.xaxis, ax.yaxis):   # plain numbers, not 5.08 x 10^1
                axis.set_major_formatter(LogFormatter(labelOnlyBase=False))
                axis.set_minor_formatter(LogFormatter(labelOnlyBase=False))
            ax.tick_params(which='both', labelsize=7)
            ax.tick_params(axis='x', which='both', labelrotation=45)
            if ax is axes.flat[0]:
                ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, 'no samples', ha='center', va='center', transform=ax.transAxes)
        ax.set_xlabel(xlabel, fontsize=8)
        ax.set_ylabel(_ylabel(ch), fontsize=8)
        ax.grid(True, which='major', alpha=0.3)
    fig.suptitle(title if title is not None else default_title)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(result: CorrelationResult, out_dir: str | Path) -> dict[str, Path]:
    """Write both figures (:data:`FIGURE_NAMES`) into ``out_dir``; return their paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    return {k: plot_correlation(result, out / name, against=k)
            for k, name in FIGURE_NAMES.items()}
