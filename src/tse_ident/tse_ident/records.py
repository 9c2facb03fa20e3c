"""Records for identification: raw time series, readers (rosbag2, CSV) and a common time base.

Raw channels are :class:`Series` (own time stamps, NaN allowed). :func:`align` checks them
(gaps, NaN runs) and samples them onto one uniform grid, giving an :class:`IdData` whose
signals are finite. Bags are read through ``rosbags`` (MCAP and sqlite3 storage); the
recorder writes one ``std_msgs/msg/Float64`` topic per channel with receive-time stamps in ns.
"""

from __future__ import annotations

import csv
import math
import struct
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import (DataError, GapError, MissingChannelError, NaNRunError,
                     NonMonotonicTimeError, RecordTooShortError)

__all__ = [
    'GapFill',
    'IdData',
    'Series',
    'align',
    'align_with_fills',
    'bag_topics',
    'load_series',
    'read_bag',
    'read_bag_strings',
    'read_csv',
    'resolve_channel',
    'restamp_bursts',
    'write_bag',
]

F64 = 'std_msgs/msg/Float64'
_CDR_HEADERS = {b'\x00\x01': '<d', b'\x00\x00': '>d'}
_TIME_COLUMNS = ('t', 'time', 'time_s', 't_s', 'stamp', 'timestamp')


def _ro(x) -> np.ndarray:
    a = np.array(x, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Series:
    """One raw channel: time stamps (s, strictly increasing) and values (NaN allowed)."""

    name: str
    t: np.ndarray
    values: np.ndarray
    #: Samples of bursts of equal stamps that were re-timed on reading (:func:`restamp_bursts`).
    retimed: int = 0
    #: Samples dropped on reading: a burst that did not fit into the gap after it.
    dropped: int = 0

    def __post_init__(self) -> None:
        t, v = _ro(self.t), _ro(self.values)
        if t.ndim != 1 or v.shape != t.shape:
            raise DataError(f'{self.name}: time and values must be 1-D of equal length, got '
                            f'{t.shape} and {v.shape}')
        if not np.all(np.isfinite(t)):
            bad = int(np.flatnonzero(~np.isfinite(t))[0])
            raise NonMonotonicTimeError(f'{self.name}: time stamp {bad} is not finite')
        d = np.diff(t)
        if np.any(d <= 0.0):
            i = int(np.flatnonzero(d <= 0.0)[0])
            raise NonMonotonicTimeError(
                f'{self.name}: time does not strictly increase at sample {i + 1} '
                f'({t[i]:.9g} s -> {t[i + 1]:.9g} s)')
        object.__setattr__(self, 't', t)
        object.__setattr__(self, 'values', v)

    @property
    def n(self) -> int:
        return self.t.size


@dataclass(frozen=True, eq=False)
class IdData:
    """Signals on one uniform time base.

    Attributes
    ----------
    ts : float
        Sample time (s).
    signals : mapping of str to ndarray, shape (N,)
        Finite samples; every signal has the same length.
    t0 : float
        Time of the first sample (s, e.g. sim time).
    units : mapping of str to str
        Optional units per signal.
    source : str
        Where the data came from (path).
    """

    ts: float
    signals: Mapping[str, np.ndarray]
    t0: float = 0.0
    units: Mapping[str, str] = field(default_factory=dict)
    source: str = ''

    def __post_init__(self) -> None:
        if not (math.isfinite(self.ts) and self.ts > 0.0):
            raise DataError(f'ts must be a positive finite number of seconds, got {self.ts!r}')
        if not math.isfinite(self.t0):
            raise DataError(f't0 must be finite, got {self.t0!r}')
        sig = {str(k): _ro(v) for k, v in self.signals.items()}
        if not sig:
            raise DataError('an IdData needs at least one signal')
        lengths = {k: v.size for k, v in sig.items()}
        if len(set(lengths.values())) != 1:
            raise DataError(f'signals must have equal lengths, got {lengths}')
        for k, v in sig.items():
            if v.ndim != 1:
                raise DataError(f'signal {k!r} must be 1-D, got shape {v.shape}')
            bad = np.flatnonzero(~np.isfinite(v))
            if bad.size:
                raise NaNRunError(f'signal {k!r} has {bad.size} non-finite samples (first at '
                                  f'{self.t0 + bad[0] * self.ts:.6g} s)')
        object.__setattr__(self, 'signals', sig)
        object.__setattr__(self, 'units', dict(self.units))

    @property
    def n(self) -> int:
        """Number of samples."""
        return next(iter(self.signals.values())).size

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.signals)

    @property
    def t(self) -> np.ndarray:
        """Sample times (s)."""
        return self.t0 + np.arange(self.n) * self.ts

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.signals[name]
        except KeyError:
            raise MissingChannelError(f'no signal {name!r}; available: {list(self.signals)}'
                                      ) from None

    def __contains__(self, name: str) -> bool:
        return name in self.signals

    def segment(self, start: int, stop: int | None = None) -> 'IdData':
        """Samples ``start:stop`` (indices) as a new record."""
        stop = self.n if stop is None else stop
        if not 0 <= start < stop <= self.n:
            raise DataError(f'segment [{start}, {stop}) outside [0, {self.n})')
        return IdData(self.ts, {k: v[start:stop] for k, v in self.signals.items()},
                      self.t0 + start * self.ts, self.units, self.source)

    def split(self, fraction: float = 0.5) -> tuple['IdData', 'IdData']:
        """First ``fraction`` of the record and the rest."""
        if not 0.0 < fraction < 1.0:
            raise DataError(f'fraction must be in (0, 1), got {fraction!r}')
        k = int(round(self.n * fraction))
        if k < 1 or k >= self.n:
            raise RecordTooShortError(f'cannot split {self.n} samples at fraction {fraction}')
        return self.segment(0, k), self.segment(k)

    def with_signal(self, name: str, values, unit: str | None = None) -> 'IdData':
        """Copy with ``name`` added or replaced."""
        sig = dict(self.signals)
        sig[name] = values
        units = dict(self.units)
        if unit is not None:
            units[name] = unit
        return IdData(self.ts, sig, self.t0, units, self.source)

    def select(self, names: Iterable[str]) -> 'IdData':
        """Copy with only the given signals."""
        names = list(names)
        return IdData(self.ts, {k: self[k] for k in names}, self.t0,
                      {k: v for k, v in self.units.items() if k in names}, self.source)

    def to_csv(self, path: str | Path) -> None:
        """Write ``t`` and every signal as CSV columns."""
        with open(path, 'w', newline='') as fh:
            w = csv.writer(fh)
            w.writerow(['t', *self.names])
            cols = [self.t] + [self.signals[k] for k in self.names]
            for row in zip(*cols):
                w.writerow([repr(float(x)) for x in row])


# ---------------------------------------------------------------------------------------------
# readers

def _parse_float(text: str) -> float:
    text = text.strip()
    if text == '' or text.lower() in ('nan', 'na', 'null', 'none'):
        return float('nan')
    return float(text)


def read_csv(path: str | Path, *, time_column: str | None = None) -> dict[str, Series]:
    """Read a CSV file with a header row into one :class:`Series` per column.

    Parameters
    ----------
    path : str or Path
    time_column : str, optional
        Column with time in seconds; by default the first of ``t, time, time_s, t_s, stamp,
        timestamp`` present.

    Raises
    ------
    MissingChannelError
        No time column.
    NonMonotonicTimeError
        Time does not strictly increase.
    DataError
        Unparseable cells or ragged rows.
    """
    path = Path(path)
    with open(path, newline='') as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration:
            raise DataError(f'{path}: empty CSV file') from None
        rows = [r for r in reader if any(c.strip() for c in r)]
    if time_column is None:
        time_column = next((c for c in _TIME_COLUMNS if c in header), None)
        if time_column is None:
            raise MissingChannelError(f'{path}: no time column (one of {_TIME_COLUMNS}) in '
                                      f'header {header}')
    elif time_column not in header:
        raise MissingChannelError(f'{path}: time column {time_column!r} not in {header}')
    data = np.empty((len(rows), len(header)))
    for i, r in enumerate(rows):
        if len(r) != len(header):
            raise DataError(f'{path}: row {i + 2} has {len(r)} cells, header has {len(header)}')
        try:
            data[i] = [_parse_float(c) for c in r]
        except ValueError as exc:
            raise DataError(f'{path}: row {i + 2}: {exc}') from None
    ti = header.index(time_column)
    t = data[:, ti]
    out = {}
    for j, name in enumerate(header):
        if j != ti:
            out[name] = Series(name, t, data[:, j])
    return out


def _bag_dir(path: Path) -> Path:
    if path.is_file() and path.suffix in ('.mcap', '.db3'):
        return path.parent
    return path


def bag_topics(path: str | Path) -> dict[str, str]:
    """Topic name -> message type of a rosbag2 bag (directory, or its .mcap/.db3 file)."""
    from rosbags.rosbag2 import Reader

    with Reader(_bag_dir(Path(path))) as reader:
        return {name: info.msgtype for name, info in reader.topics.items()}


def resolve_channel(name: str, available: Iterable[str]) -> str:
    """Match ``name`` to one of ``available``: exactly, or as a unique '/'-suffix.

    ``die/melt_pressure`` matches ``/tse/die/melt_pressure``.

    Raises
    ------
    MissingChannelError
        No match, or several.
    """
    available = list(available)
    if name in available:
        return name
    key = name.strip('/')
    hits = [a for a in available if a.strip('/') == key or a.endswith('/' + key)]
    if len(hits) == 1:
        return hits[0]
    if not hits:
        raise MissingChannelError(f'channel {name!r} not found; available: {sorted(available)}')
    raise MissingChannelError(f'channel {name!r} is ambiguous: {sorted(hits)}')


def read_bag(path: str | Path, topics: Sequence[str] | None = None) -> dict[str, Series]:
    """Read numeric topics (``data`` field, e.g. std_msgs/Float64) of a rosbag2 bag.

    Time stamps are the bag's receive times (ns) converted to seconds.

    Parameters
    ----------
    path : str or Path
        Bag directory (with metadata.yaml) or its .mcap/.db3 file.
    topics : sequence of str, optional
        Topics to read (matched by :func:`resolve_channel`); all numeric topics by default.
        The returned keys are the names as requested.

    Raises
    ------
    MissingChannelError
        A requested topic is not in the bag, or has no numeric ``data`` field.
    """
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(_bag_dir(Path(path))) as reader:
        avail = {name: info.msgtype for name, info in reader.topics.items()}
        if topics is None:
            wanted = {n: n for n, ty in avail.items()
                      if ty.startswith('std_msgs/msg/') and ty.split('/')[-1] != 'String'}
        else:
            wanted = {resolve_channel(n, avail): n for n in topics}
        conns = [c for c in reader.connections if c.topic in wanted]
        stamps: dict[str, list[int]] = {n: [] for n in wanted}
        vals: dict[str, list[float]] = {n: [] for n in wanted}
        for conn, stamp, raw in reader.messages(connections=conns):
            if conn.msgtype == F64 and len(raw) == 12 and raw[:2] in _CDR_HEADERS:
                # fast path: CDR header + one aligned float64 (12 bytes)
                value = struct.unpack_from(_CDR_HEADERS[raw[:2]], raw, 4)[0]
                stamps[conn.topic].append(stamp)
                vals[conn.topic].append(value)
                continue
            msg = store.deserialize_cdr(raw, conn.msgtype)
            value = getattr(msg, 'data', None)
            if not isinstance(value, (int, float, np.integer, np.floating)) or isinstance(
                    value, bool):
                raise MissingChannelError(f'topic {conn.topic!r} ({conn.msgtype}) has no '
                                          'numeric data field')
            stamps[conn.topic].append(stamp)
            vals[conn.topic].append(float(value))
    out = {}
    for topic, name in wanted.items():
        t_ns = np.asarray(stamps[topic], dtype=np.int64)
        if t_ns.size == 0:
            raise RecordTooShortError(f'topic {topic!r} has no messages')
        order = np.argsort(t_ns, kind='stable')
        t_ns = t_ns[order]
        v = np.asarray(vals[topic])[order]
        out[name] = _series_from_stamps(name, t_ns * 1e-9, v)
    return out


def _series_from_stamps(name: str, t: np.ndarray, v: np.ndarray) -> Series:
    """A :class:`Series` from sorted receive stamps, bursts of equal stamps re-timed.

    A recorder on sim time stamps every sample it receives before the first ``/clock`` with
    the first clock value, and after a clock stall a burst of samples with the last one it
    knows; :func:`restamp_bursts` spreads such a burst over the gap after it at the
    channel's median stamp interval, or keeps only its last sample when it does not fit.
    """
    d = np.diff(t)
    if t.size < 2 or np.all(d > 0.0):
        return Series(name, t, v)
    positive = d[d > 0.0]
    if positive.size == 0:
        raise NonMonotonicTimeError(f'{name}: all {t.size} messages share one time stamp')
    t_new, keep = restamp_bursts(t, float(np.median(positive)))
    dropped = int((~keep).sum())
    retimed = int(np.count_nonzero(t_new != t[keep]))
    return Series(name, t_new, v[keep], retimed=retimed, dropped=dropped)


def restamp_bursts(t: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """Spread runs of equal time stamps over the gap after them; drop what does not fit.

    The simulator publishes one sample per topic per ``period``. When the recorder cannot
    map a publication time onto the sim clock in time, it stamps a burst of samples with
    the last sim time it knows: ``k`` equal stamps followed by a gap of about ``k``
    periods. Such a burst is re-timed ``t_b, t_b + period, ...``; a run that does not fit
    into the gap after it (the held first sample, which shares the first real stamp) keeps
    only its last sample.

    Parameters
    ----------
    t : ndarray
        Time stamps (s), non-decreasing.
    period : float
        Sample period of the publisher (s).

    Returns
    -------
    t_new : ndarray
        Strictly increasing stamps.
    keep : ndarray of bool
        Which input samples ``t_new`` belongs to.
    """
    t = np.asarray(t, dtype=float)
    t_new = t.copy()
    keep = np.ones(t.size, dtype=bool)
    i = 0
    while i < t.size:
        j = i
        while j + 1 < t.size and t[j + 1] == t[i]:
            j += 1
        if j > i:
            k = j - i + 1
            t_next = t[j + 1] if j + 1 < t.size else math.inf
            if t[i] + (k - 1) * period < t_next - 0.5 * period:
                t_new[i:j + 1] = t[i] + period * np.arange(k)
            else:
                keep[i:j] = False
        i = j + 1
    return t_new[keep], keep


def read_bag_strings(path: str | Path, topic: str) -> list[tuple[float, str]]:
    """All std_msgs/String messages of ``topic`` as (time s, text), e.g. excitation metadata."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(_bag_dir(Path(path))) as reader:
        name = resolve_channel(topic, reader.topics)
        conns = [c for c in reader.connections if c.topic == name]
        return [(stamp * 1e-9, store.deserialize_cdr(raw, c.msgtype).data)
                for c, stamp, raw in reader.messages(connections=conns)]


def write_bag(path: str | Path, channels: Mapping[str, tuple], *, storage: str = 'mcap',
              strings: Mapping[str, Sequence[tuple[float, str]]] | None = None,
              little_endian: bool = True) -> Path:
    """Write a rosbag2 bag in the recorder's layout (tests, CSV conversion).

    Parameters
    ----------
    path : str or Path
        Bag directory to create (must not exist).
    channels : mapping of topic to (t, values)
        Time stamps in seconds and values, one std_msgs/msg/Float64 topic each.
    storage : {'mcap', 'sqlite3'}
    strings : mapping of topic to [(t, text)], optional
        std_msgs/msg/String topics (e.g. ``excitation/metadata``).
    little_endian : bool
        CDR byte order of the Float64 messages.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    plugins = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
    if storage not in plugins:
        raise ValueError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
    store = get_typestore(Stores.ROS2_JAZZY)
    f64 = store.types[F64]
    string = store.types['std_msgs/msg/String']
    with Writer(path, version=9, storage_plugin=plugins[storage]) as w:
        for topic, (t, v) in channels.items():
            c = w.add_connection(topic, F64, typestore=store)
            for ti, vi in zip(np.asarray(t, float), np.asarray(v, float)):
                w.write(c, int(round(ti * 1e9)),
                        store.serialize_cdr(f64(data=float(vi)), F64,
                                            little_endian=little_endian))
        for topic, items in (strings or {}).items():
            c = w.add_connection(topic, 'std_msgs/msg/String', typestore=store)
            for ti, text in items:
                w.write(c, int(round(ti * 1e9)),
                        store.serialize_cdr(string(data=text), 'std_msgs/msg/String'))
    return Path(path)


def load_series(path: str | Path, channels: Sequence[str] | None = None, *,
                time_column: str | None = None) -> dict[str, Series]:
    """Read a CSV file or a rosbag2 bag, keeping ``channels`` (all by default).

    Raises
    ------
    MissingChannelError
        A channel is not in the record (the message lists what is).
    """
    p = Path(path)
    if not p.exists():
        raise DataError(f'{p}: no such file or directory')
    if p.suffix.lower() == '.csv':
        allser = read_csv(p, time_column=time_column)
        if channels is None:
            return allser
        return {c: allser[resolve_channel(c, allser)] for c in channels}
    return read_bag(p, channels)


# ---------------------------------------------------------------------------------------------
# alignment

def _nan_runs(valid: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [i, j) of consecutive invalid samples."""
    bad = ~valid
    if not bad.any():
        return []
    d = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


@dataclass(frozen=True)
class GapFill:
    """What :func:`align_with_fills` filled in one channel.

    A gap is an interval between consecutive finite samples of the channel that either
    holds NaN/inf samples or is longer than 1.5 times the channel's median stamp interval
    (missing messages). Grid samples inside a gap that have no fresh value are *filled*:
    with ``method='zoh'`` they hold the last finite value, with ``'linear'`` they are
    interpolated. For a NaN/inf run these are the grid samples whose newest raw sample is
    non-finite; for missing messages, those more than one median interval after the last
    message. Gaps that fill no grid sample (e.g. outside the window) are not counted.

    Attributes
    ----------
    gaps : int
        Gaps that filled at least one grid sample.
    nan_gaps : int
        How many of them hold NaN/inf samples (the others are missing messages).
    samples : int
        Filled grid samples (at the ``ts`` passed to :func:`align_with_fills`).
    longest_s : float
        Longest counted gap (s), from the finite sample before it to the one after it: the
        quantity compared with ``limit_s``; 0 without gaps.
    longest_start_s : float or None
        Time of the finite sample that starts the longest gap (s); None without gaps.
    limit_s : float
        Longest interval allowed between stamps (``max_gap_s`` or its default, s).
    nan_limit_s : float
        Longest allowed NaN/inf run, between finite samples (``max_nan_s`` or its default, s).
    method : str
        How filled samples got their values: 'zoh' (hold) or 'linear'.
    """

    gaps: int
    nan_gaps: int
    samples: int
    longest_s: float
    longest_start_s: float | None
    limit_s: float
    nan_limit_s: float
    method: str

    def to_dict(self) -> dict[str, object]:
        """JSON-ready mapping (the attribute names)."""
        return {'gaps': self.gaps, 'nan_gaps': self.nan_gaps, 'samples': self.samples,
                'longest_s': self.longest_s, 'longest_start_s': self.longest_start_s,
                'limit_s': self.limit_s, 'nan_limit_s': self.nan_limit_s,
                'method': self.method}


def _fills(t: np.ndarray, valid: np.ndarray, dt_med: float, grid: np.ndarray, ts: float,
           gap: float, nan_lim: float, method: str) -> GapFill:
    """Count the grid samples of one channel that fall into its gaps (see :class:`GapFill`)."""
    vi = np.flatnonzero(valid)
    t_a, t_b = t[vi[:-1]], t[vi[1:]]
    has_nan = np.diff(vi) > 1
    is_gap = has_nan | (t_b - t_a > 1.5 * dt_med)
    # first time without a fresh value: the first non-finite stamp, or one interval on
    first = np.where(has_nan, t[vi[:-1] + 1], t_a + dt_med)
    # same tolerance as the zero-order hold in align: a stamp 1e-9 ts after a grid time
    # still counts as at or before it
    g = grid + 1e-9 * ts
    n_fill = (np.searchsorted(g, t_b, side='left')
              - np.searchsorted(g, first, side='left')).clip(min=0)
    counted = is_gap & (n_fill > 0)
    if not counted.any():
        return GapFill(0, 0, 0, 0.0, None, float(gap), float(nan_lim), method)
    span = np.where(counted, t_b - t_a, -np.inf)
    k = int(np.argmax(span))
    # rounded to 1 ns (the bag stamps' resolution), so 0.4 s does not print as 0.40000000009
    return GapFill(int(counted.sum()), int((counted & has_nan).sum()),
                   int(n_fill[counted].sum()), round(float(t_b[k] - t_a[k]), 9),
                   round(float(t_a[k]), 9), float(gap), float(nan_lim), method)


def align(series: Mapping[str, Series], ts: float, *, t_start: float | None = None,
          t_end: float | None = None, method: str = 'zoh', max_gap_s: float | None = None,
          max_nan_s: float | None = None, min_samples: int = 10) -> IdData:
    """Sample raw channels onto one uniform time base.

    Parameters
    ----------
    series : mapping of str to Series
    ts : float
        Sample time of the common base (s).
    t_start, t_end : float, optional
        Window (s); by default the span every channel covers.
    method : {'zoh', 'linear'}
        Last value at or before each grid time, or linear interpolation.
    max_gap_s : float, optional
        Largest allowed interval between consecutive stamps of a channel inside the window
        (default ``max(5 ts, 5 * median interval)``).
    max_nan_s : float, optional
        Longest allowed NaN/inf run (s) of a channel, measured between the finite samples
        either side; shorter runs are bridged from the neighbouring valid samples
        (default: the gap limit).
    min_samples : int
        Fewer grid samples raise :class:`RecordTooShortError`.

    Raises
    ------
    GapError, NaNRunError, RecordTooShortError, DataError
    """
    return align_with_fills(series, ts, t_start=t_start, t_end=t_end, method=method,
                            max_gap_s=max_gap_s, max_nan_s=max_nan_s,
                            min_samples=min_samples)[0]


def align_with_fills(series: Mapping[str, Series], ts: float, *, t_start: float | None = None,
                     t_end: float | None = None, method: str = 'zoh',
                     max_gap_s: float | None = None, max_nan_s: float | None = None,
                     min_samples: int = 10) -> tuple[IdData, dict[str, GapFill]]:
    """:func:`align`, also returning per channel what was filled (:class:`GapFill`).

    Same parameters and errors as :func:`align`.
    """
    if not (math.isfinite(ts) and ts > 0.0):
        raise DataError(f'ts must be a positive finite number of seconds, got {ts!r}')
    if method not in ('zoh', 'linear'):
        raise DataError(f"method must be 'zoh' or 'linear', got {method!r}")
    if not series:
        raise DataError('no channels to align')
    clean: dict[str, tuple[np.ndarray, np.ndarray, float]] = {}
    raw: dict[str, tuple[np.ndarray, float, float]] = {}   # valid mask, median dt, NaN limit
    for name, s in series.items():
        if s.n < 2:
            raise RecordTooShortError(f'channel {name!r} has {s.n} samples')
        dt_med = float(np.median(np.diff(s.t)))
        gap = max_gap_s if max_gap_s is not None else max(5 * ts, 5 * dt_med)
        nan_lim = max_nan_s if max_nan_s is not None else gap
        valid = np.isfinite(s.values)
        for i, j in _nan_runs(valid):
            t_a = s.t[i - 1] if i > 0 else s.t[0]
            t_b = s.t[j] if j < s.n else s.t[-1]
            if t_b - t_a > nan_lim or i == 0 and j == s.n:
                raise NaNRunError(f'channel {name!r}: {j - i} non-finite samples from '
                                  f'{s.t[i]:.6g} s to {s.t[j - 1]:.6g} s, {t_b - t_a:.6g} s '
                                  f'between finite samples (limit {nan_lim:g} s)')
        clean[name] = (s.t[valid], s.values[valid], gap)
        raw[name] = (valid, dt_med, nan_lim)
    lo = max(c[0][0] for c in clean.values())
    hi = min(c[0][-1] for c in clean.values())
    t_start = lo if t_start is None else float(t_start)
    t_end = hi if t_end is None else float(t_end)
    if t_start < lo - 1e-9 or t_end > hi + 1e-9:
        raise GapError(f'window [{t_start:.6g}, {t_end:.6g}] s is not covered by every channel '
                       f'(common span [{lo:.6g}, {hi:.6g}] s)')
    n = int(math.floor((t_end - t_start) / ts + 1e-9)) + 1 if t_end >= t_start else 0
    if n < min_samples:
        raise RecordTooShortError(f'{n} samples at ts={ts:g} s in [{t_start:.6g}, '
                                  f'{t_end:.6g}] s; need at least {min_samples}')
    grid = t_start + np.arange(n) * ts
    out = {}
    fills = {}
    for name, (t, v, gap) in clean.items():
        inside = (t >= t_start - gap) & (t <= t_end + gap)
        ti = t[inside]
        if ti.size >= 2:
            d = np.diff(ti)
            k = int(np.argmax(d))
            if d[k] > gap:
                raise GapError(f'channel {name!r}: no sample between {ti[k]:.6g} s and '
                               f'{ti[k + 1]:.6g} s ({d[k]:.3g} s > {gap:g} s)')
        if method == 'zoh':
            idx = np.searchsorted(t, grid + 1e-9 * ts, side='right') - 1
            out[name] = v[np.clip(idx, 0, v.size - 1)]
        else:
            out[name] = np.interp(grid, t, v)
        valid, dt_med, nan_lim = raw[name]
        fills[name] = _fills(series[name].t, valid, dt_med, grid, ts, gap, nan_lim, method)
    return IdData(ts, out, t0=float(t_start)), fills
