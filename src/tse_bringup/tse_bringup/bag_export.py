"""Bag -> CSV on a common time base: one row per tick, one column per Float64 topic.

The thesis logged every channel to a spreadsheet with one common time stamp at 10 Hz
(ch. 3). :func:`export_csv` rebuilds that table from a bag: ticks every ``1/rate_hz`` s from
the first sample of the exported topics, each column holding the topic's latest value at or
before the tick (zero-order hold) and NaN before its first sample. No ROS import.
"""
from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from tse_bringup.bag_reader import (FLOAT64, BagReadError, bag_info, describe_reversals,
                                    read_bag_series, stamp_reversals)

__all__ = ['ExportError', 'time_base', 'zoh_align', 'align_series', 'ExportReport',
           'export_csv', 'MAX_ROWS']

MAX_ROWS = 10_000_000


class ExportError(ValueError):
    """The export cannot be made as asked (bad rate, empty selection, too many rows)."""


def time_base(start_ns: int, end_ns: int, rate_hz: float, max_rows: int = MAX_ROWS
              ) -> np.ndarray:
    """Ticks ``start_ns + k * round(1e9 / rate_hz)`` for every k with tick <= ``end_ns``.

    Returns
    -------
    ndarray of int64
        Tick times (ns); at least one tick (``start_ns``).

    Raises
    ------
    ExportError
        ``rate_hz`` not finite and positive, ``end_ns < start_ns``, or more than ``max_rows``
        ticks (a time base spanning e.g. sim time 0 to an epoch stamp).
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise ExportError(f'rate_hz={rate_hz} must be finite and > 0')
    step = round(1e9 / rate_hz)
    if step < 1:
        raise ExportError(f'rate_hz={rate_hz} is above 1 GHz')
    if end_ns < start_ns:
        raise ExportError(f'end {end_ns} ns is before start {start_ns} ns')
    n = (end_ns - start_ns) // step + 1
    if n > max_rows:
        raise ExportError(f'{n} rows at {rate_hz} Hz over {(end_ns - start_ns) * 1e-9:.1f} s '
                          f'exceed {max_rows}; lower --rate or limit --start/--end')
    return start_ns + step * np.arange(n, dtype=np.int64)


def zoh_align(t_ns: np.ndarray, values: np.ndarray, ticks: np.ndarray) -> np.ndarray:
    """Zero-order hold of samples ``(t_ns, values)`` onto ``ticks``.

    The value at a tick is the last sample with time <= tick (of equal times, the last one);
    NaN before the first sample.

    Parameters
    ----------
    t_ns : ndarray of int, shape (n,)
        Sample times (ns), non-decreasing.
    values : ndarray of float, shape (n,)
    ticks : ndarray of int, shape (m,)

    Returns
    -------
    ndarray of float64, shape (m,)
    """
    t_ns = np.asarray(t_ns)
    values = np.asarray(values, dtype=np.float64)
    if t_ns.shape != values.shape or t_ns.ndim != 1:
        raise ExportError(f'times {t_ns.shape} and values {values.shape} must be equal 1-D')
    if t_ns.size > 1 and np.any(np.diff(t_ns) < 0):
        raise ExportError('sample times must be non-decreasing')
    idx = np.searchsorted(t_ns, np.asarray(ticks), side='right') - 1
    out = np.full(idx.shape, np.nan)
    ok = idx >= 0
    out[ok] = values[idx[ok]]
    return out


def align_series(series: Mapping[str, tuple[np.ndarray, np.ndarray]], rate_hz: float, *,
                 start_ns: int | None = None, end_ns: int | None = None,
                 max_rows: int = MAX_ROWS) -> tuple[np.ndarray, np.ndarray]:
    """Put several series on one time base.

    The base runs from ``start_ns`` (default: the earliest sample) to ``end_ns`` (default: the
    latest sample). Returns ``(ticks_ns, table)`` with ``table[:, j]`` the zero-order hold of
    the j-th series (in mapping order).
    """
    firsts = [int(t[0]) for t, _ in series.values() if len(t)]
    lasts = [int(t[-1]) for t, _ in series.values() if len(t)]
    if not firsts:
        raise ExportError('no samples to export')
    t0 = min(firsts) if start_ns is None else int(start_ns)
    t1 = max(lasts) if end_ns is None else int(end_ns)
    ticks = time_base(t0, t1, rate_hz, max_rows)
    table = np.empty((ticks.size, len(series)))
    for j, (t, v) in enumerate(series.values()):
        table[:, j] = zoh_align(t, v, ticks)
    return ticks, table


@dataclass
class ExportReport:
    """What :func:`export_csv` wrote."""

    path: Path | None
    rows: int
    columns: list[str]
    rate_hz: float
    start_ns: int
    skipped: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def describe(self) -> str:
        """Human summary."""
        where = self.path if self.path is not None else 'stdout'
        lines = [f'wrote {self.rows} rows x {len(self.columns)} topics at {self.rate_hz:g} Hz '
                 f'to {where}']
        lines += [f'  skipped {t}: {why}' for t, why in sorted(self.skipped.items())]
        lines += self.warnings
        return '\n'.join(lines)


def export_csv(bag_path: str | Path, out: str | Path | TextIO, *, rate_hz: float = 10.0,
               topics: Sequence[str] | None = None, start_s: float | None = None,
               end_s: float | None = None, na_rep: str = 'NaN',
               max_rows: int = MAX_ROWS) -> ExportReport:
    """Write a bag's Float64 topics as CSV on a common time base.

    Parameters
    ----------
    bag_path : str or Path
        Bag directory.
    out : path or text stream
        CSV destination.
    rate_hz : float
        Time-base rate (Hz), 10 Hz like the thesis logging.
    topics : sequence of str, optional
        Topics to export (each must be Float64); default every Float64 topic, the others are
        listed in :attr:`ExportReport.skipped`.
    start_s, end_s : float, optional
        Window in s from the first sample of the exported topics.
    na_rep : str
        Text for NaN (before a topic's first sample).

    Notes
    -----
    Columns: ``time_s`` (s from the first tick), ``stamp_ns`` (absolute ROS time of the tick,
    ns), then one column per topic named as in the bag.

    An exported topic whose stamps go backwards in the bag (two episodes interleaved, e.g. a
    restarted simulator clock; :func:`~tse_bringup.bag_reader.stamp_reversals`) is still
    exported in time order, and :attr:`ExportReport.warnings` says so.
    """
    skipped: dict[str, str] = {}
    if topics is None:
        for t in bag_info(bag_path).topics:
            if t.msgtype != FLOAT64:
                skipped[t.name] = f'type {t.msgtype} is not {FLOAT64}'
    series = read_bag_series(bag_path, topics, strict=topics is not None)
    empty = [name for name, (t, _) in series.items() if len(t) == 0]
    for name in empty:
        skipped[name] = 'no messages'
        del series[name]
    if not series:
        raise ExportError(f'{bag_path}: no Float64 topic with messages to export')
    first = min(int(t[0]) for t, _ in series.values())
    start_ns = None if start_s is None else first + round(start_s * 1e9)
    end_ns = None if end_s is None else first + round(end_s * 1e9)
    ticks, table = align_series(series, rate_hz, start_ns=start_ns, end_ns=end_ns,
                                max_rows=max_rows)
    columns = list(series)
    warnings = describe_reversals(stamp_reversals(bag_path, columns))
    report = ExportReport(None if not isinstance(out, (str, Path)) else Path(out),
                          int(ticks.size), columns, float(rate_hz), int(ticks[0]), skipped,
                          warnings)
    if isinstance(out, (str, Path)):
        with open(out, 'w', encoding='utf-8', newline='') as fh:
            _write(fh, ticks, table, columns, na_rep)
    else:
        _write(out, ticks, table, columns, na_rep)
    return report


def _write(fh: TextIO, ticks: np.ndarray, table: np.ndarray, columns: list[str],
           na_rep: str) -> None:
    for name in columns:
        if any(ch in name for ch in ',"\n'):
            raise BagReadError(f'topic name {name!r} cannot be a CSV header')
    fh.write(','.join(['time_s', 'stamp_ns', *columns]) + '\n')
    rel = (ticks - ticks[0]) * 1e-9
    buf = io.StringIO()
    for i in range(ticks.size):
        cells = [na_rep if math.isnan(x) else repr(float(x)) for x in table[i]]
        buf.write(f'{rel[i]:.6f},{int(ticks[i])},' + ','.join(cells) + '\n')
        if buf.tell() > 1 << 20:
            fh.write(buf.getvalue())
            buf = io.StringIO()
    fh.write(buf.getvalue())
