"""Signal catalogue of the line, sample quality and the trend frame buffer (no ROS).

Every measurement, filtered copy, command and read-back set-point the station shows is a
:class:`Signal` row (topic relative to the line's namespace, unit, plausible range). The node
keeps the latest sample of each in a :class:`LatestTable` and, at the update rate, appends one
aligned row of every signal to a :class:`FrameBuffer`, which serves trend windows (decimated to
the acquisition rate the page chose) and CSV exports.
"""
from __future__ import annotations

import csv
import io
import math
import threading
from dataclasses import dataclass

import numpy as np

__all__ = ['Signal', 'CATALOGUE', 'catalogue_topics', 'quality', 'Quality', 'LatestTable',
           'FrameBuffer']


@dataclass(frozen=True)
class Signal:
    """One signal of the line.

    Parameters
    ----------
    topic : str
        Topic relative to the line's namespace.
    label : str
        Text for the operator.
    unit : str
        Engineering unit.
    lo, hi : float
        Plausible range (inclusive); outside it the sample's quality is ``range``.
    group : str
        measurement, filtered, quality (soft sensor, lab, simulator truth), command or
        setpoint.
    """

    topic: str
    label: str
    unit: str
    lo: float
    hi: float
    group: str = 'measurement'

    def __post_init__(self) -> None:
        if not self.lo < self.hi:
            raise ValueError(f'Signal {self.topic}: lo must be below hi')


_BASE = [
    Signal('die/melt_temperature', 'T_m die melt temperature', 'degC', 100.0, 350.0),
    Signal('die/melt_pressure', 'P_m die melt pressure', 'psi', 0.0, 5000.0),
    Signal('zone_a/melt_temperature', 'zone A melt temperature', 'degC', 100.0, 350.0),
    Signal('zone_a/melt_pressure', 'zone A melt pressure', 'psi', 0.0, 5000.0),
    Signal('zone_b/melt_pressure', 'zone B melt pressure', 'psi', 0.0, 5000.0),
    Signal('drive/screw_speed', 'N screw speed', 'rpm', 0.0, 250.0),
    Signal('drive/torque', 'drive torque', 'N·m', 0.0, 1000.0),
    Signal('feeder/feed_rate', 'F feed rate', 'kg/h', 0.0, 30.0),
] + [Signal(f'barrel/zone{i}/temperature', f'barrel zone {i}', 'degC', 20.0, 400.0)
     for i in range(1, 6)]

# product quality (docs/quality.md; names of tse_bringup.lab_result and the quality nodes):
# blend, soft sensor, the simulator's truth and lab, the melt-index controller
_MI = (0.1, 20.0)           # g/10 min
_ETA = (100.0, 10000.0)     # Pa·s
_QUALITY = [
    Signal('feeder/blend', 'blend (HDPE1 mass fraction)', '', 0.0, 1.0),
    Signal('quality/melt_index', 'MI soft sensor', 'g/10 min', *_MI, 'quality'),
    Signal('quality/melt_index/std', 'MI soft sensor 1σ', 'g/10 min', 0.0, 20.0, 'quality'),
    Signal('quality/melt_index/bias', 'MI soft-sensor lab bias', 'ln', -3.0, 3.0, 'quality'),
    Signal('quality/viscosity', 'viscosity soft sensor', 'Pa·s', *_ETA, 'quality'),
    Signal('quality/lab/melt_index', 'MI lab result', 'g/10 min', *_MI, 'quality'),
    Signal('quality/true_melt_index', 'MI true (simulator)', 'g/10 min', *_MI, 'quality'),
    Signal('quality/true_viscosity', 'viscosity true (simulator)', 'Pa·s', *_ETA, 'quality'),
    Signal('feeder/blend/command', 'blend command', '', 0.0, 1.0, 'command'),
    Signal('quality/melt_index/setpoint', 'MI set-point (controller)', 'g/10 min', *_MI,
           'setpoint'),
    Signal('quality/melt_index/reference', 'MI reference (grade-change plan)', 'g/10 min',
           *_MI, 'setpoint'),
    Signal('quality/grade_change/progress', 'grade-change progress', '', 0.0, 1.0,
           'setpoint'),
]

CATALOGUE: tuple[Signal, ...] = tuple(
    _BASE
    + [Signal(s.topic + '/filtered', s.label + ' (filtered)', s.unit, s.lo, s.hi, 'filtered')
       for s in _BASE]
    + [Signal('drive/screw_speed/command', 'N command', 'rpm', 0.0, 250.0, 'command'),
       Signal('feeder/feed_rate/command', 'F command', 'kg/h', 0.0, 30.0, 'command'),
       Signal('drive/screw_speed/setpoint', 'N set-point (drive read-back)', 'rpm', 0.0,
              250.0, 'setpoint'),
       Signal('feeder/feed_rate/setpoint', 'F set-point (feeder read-back)', 'kg/h', 0.0,
              30.0, 'setpoint')]
    + _QUALITY)


def catalogue_topics() -> list[str]:
    """Topics of :data:`CATALOGUE`, in order."""
    return [s.topic for s in CATALOGUE]


class Quality:
    """Quality of the latest sample of a signal."""

    FRESH = 'fresh'
    STALE = 'stale'
    NAN = 'nan'
    RANGE = 'range'
    MISSING = 'missing'


def quality(value: float | None, age_s: float | None, stale_after_s: float, lo: float,
            hi: float) -> str:
    """Quality of a sample: missing, stale, nan, range (outside [lo, hi]) or fresh.

    Staleness wins over the value's checks: an old value is not shown as valid.
    """
    if value is None or age_s is None:
        return Quality.MISSING
    if age_s > stale_after_s:
        return Quality.STALE
    if not math.isfinite(value):
        return Quality.NAN
    if not lo <= value <= hi:
        return Quality.RANGE
    return Quality.FRESH


class LatestTable:
    """Latest value and arrival time (monotonic wall s) of each topic; thread-safe."""

    def __init__(self, topics: list[str]) -> None:
        self._lock = threading.Lock()
        self._topics = list(topics)
        self._value: dict[str, float] = {}
        self._stamp: dict[str, float] = {}
        self._count: dict[str, int] = {t: 0 for t in topics}

    @property
    def topics(self) -> list[str]:
        return list(self._topics)

    def put(self, topic: str, value: float, now_s: float) -> None:
        """Store a sample of a known topic (KeyError for an unknown one)."""
        if topic not in self._count:
            raise KeyError(f'unknown topic {topic!r}')
        with self._lock:
            self._value[topic] = float(value)
            self._stamp[topic] = float(now_s)
            self._count[topic] += 1

    def get(self, topic: str) -> tuple[float | None, float | None, int]:
        """(value, stamp, count) of ``topic``; None for a never-seen one."""
        with self._lock:
            return self._value.get(topic), self._stamp.get(topic), self._count.get(topic, 0)

    def fresh_value(self, topic: str, now_s: float, stale_after_s: float) -> float:
        """The latest value when fresh and finite, else NaN."""
        value, stamp, _ = self.get(topic)
        if value is None or stamp is None or now_s - stamp > stale_after_s:
            return math.nan
        return value

    def newest_age(self, now_s: float) -> float:
        """Age of the newest sample of any topic (inf when none arrived)."""
        with self._lock:
            if not self._stamp:
                return math.inf
            return now_s - max(self._stamp.values())


class FrameBuffer:
    """Ring buffer of aligned rows ``(t, x_1 .. x_n)``, one per update tick; thread-safe.

    Parameters
    ----------
    columns : list of str
        Column names (topics and derived series such as set-points).
    capacity : int
        Rows kept (e.g. 1 h at 10 Hz = 36,000).
    """

    def __init__(self, columns: list[str], capacity: int) -> None:
        if capacity < 2:
            raise ValueError('capacity must be at least 2')
        if len(set(columns)) != len(columns):
            raise ValueError('columns must be unique')
        self.columns = list(columns)
        self._index = {c: i for i, c in enumerate(columns)}
        self._t = np.full(capacity, np.nan)
        self._x = np.full((capacity, len(columns)), np.nan)
        self._n = 0          # rows ever appended
        self._lock = threading.Lock()

    @property
    def capacity(self) -> int:
        return self._t.size

    def __len__(self) -> int:
        return min(self._n, self.capacity)

    def append(self, t: float, values: dict[str, float]) -> None:
        """Append one row at time ``t`` (s); columns not given are NaN."""
        row = np.full(len(self.columns), np.nan)
        for key, value in values.items():
            i = self._index.get(key)
            if i is not None and value is not None:
                row[i] = value
        with self._lock:
            k = self._n % self.capacity
            self._t[k] = t
            self._x[k] = row
            self._n += 1

    def window(self, span_s: float, period_s: float = 0.0, max_points: int = 4000,
               columns: list[str] | None = None,
               between: tuple[float, float] | None = None
               ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Rows of the last ``span_s`` seconds, at most one per ``period_s``.

        ``between``: only the rows with ``t0 <= t <= t1`` of those (a zoomed trend's x
        range, in the frames' time s). Returns ``(t, {column: values})`` in time order. When
        more than ``max_points`` rows remain they are decimated by a stride (a trend shows no
        more than it can draw).
        """
        if not span_s > 0:
            raise ValueError('span_s must be positive')
        if between is not None and not (math.isfinite(between[0]) and
                                        math.isfinite(between[1]) and between[0] < between[1]):
            raise ValueError(f'between must be two finite times t0 < t1, not {between}')
        with self._lock:
            n = len(self)
            if n == 0:
                return np.empty(0), {c: np.empty(0) for c in (columns or self.columns)}
            start = self._n - n
            idx = (np.arange(start, self._n) % self.capacity)
            t = self._t[idx].copy()
            x = self._x[idx].copy()
        keep = t >= t[-1] - span_s
        if between is not None:
            keep &= (t >= between[0]) & (t <= between[1])
        t, x = t[keep], x[keep]
        if period_s > 0 and t.size > 1:
            # greedy, as the page does: a row is kept when it is period_s after the last kept
            keep_idx, last = [], -math.inf
            for i, ti in enumerate(t.tolist()):
                if ti >= last + period_s - 1e-9:
                    keep_idx.append(i)
                    last = ti
            t, x = t[keep_idx], x[keep_idx]
        if t.size > max_points:
            stride = int(math.ceil(t.size / max_points))
            sel = np.arange(t.size - 1, -1, -stride)[::-1]
            t, x = t[sel], x[sel]
        cols = columns or self.columns
        for c in cols:
            if c not in self._index:
                raise KeyError(f'unknown column {c!r}')
        return t, {c: x[:, self._index[c]] for c in cols}

    def to_csv(self, span_s: float, period_s: float = 0.0,
               columns: list[str] | None = None,
               between: tuple[float, float] | None = None) -> str:
        """The window (see :meth:`window`) as CSV: header ``time_s,<columns>``, empty cells
        for NaN."""
        t, data = self.window(span_s, period_s, max_points=10 ** 9, columns=columns,
                              between=between)
        out = io.StringIO()
        w = csv.writer(out, lineterminator='\n')
        cols = list(data)
        w.writerow(['time_s', *cols])
        for i in range(t.size):
            w.writerow([f'{t[i]:.3f}', *('' if not math.isfinite(data[c][i]) else
                                         f'{data[c][i]:.6g}' for c in cols)])
        return out.getvalue()
