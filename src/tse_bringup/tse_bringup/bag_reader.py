"""Read recorded bags back: Float64 time series, String topics and a bag summary.

Works on any rosbag2 bag ``rosbags`` reads (MCAP or sqlite3 storage, ours or ``ros2 bag``'s).
A bag the recorder did not close (``kill -9``) has no ``metadata.yaml``: reading it raises
:class:`BagIncompleteError` naming ``tse recover``. No ROS import.

The series come back in time-stamp order (``rosbags`` merges by stamp), which hides a bag in
which two episodes interleave (a restarted simulator starts sim time at 0 again):
:func:`stamp_reversals` reads the stamps in the order they were written and reports every
topic whose stamps go backwards; ``tse export`` and ``tse bag-info`` print it as a warning.
"""
from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from rosbags.highlevel import AnyReader, AnyReaderError

from tse_bringup.bag_writer import RECORDING_MARKER, default_typestore

__all__ = ['FLOAT64', 'STRING', 'BagReadError', 'BagIncompleteError', 'TopicInfo', 'BagInfo',
           'bag_info', 'read_bag_series', 'read_bag_strings', 'resolve_topic',
           'decode_float64', 'StampReversal', 'stamp_reversals', 'describe_reversals',
           'read_bag_diagnostics', 'REVERSAL_TOLERANCE_S']

FLOAT64 = 'std_msgs/msg/Float64'
STRING = 'std_msgs/msg/String'

_LE_DOUBLE = struct.Struct('<d')
_BE_DOUBLE = struct.Struct('>d')


class BagReadError(ValueError):
    """The bag cannot be read as asked (no such topic, wrong type, unreadable file)."""


class BagIncompleteError(BagReadError):
    """The bag has no ``metadata.yaml`` (interrupted recording): run ``tse recover``."""


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    name: str
    msgtype: str
    count: int


@dataclass(frozen=True)
class BagInfo:
    """Summary of a bag: storage, time span (ns) and topics."""

    path: Path
    storage: str
    start_ns: int
    end_ns: int
    message_count: int
    topics: tuple[TopicInfo, ...]

    @property
    def duration_s(self) -> float:
        """Time from the first to the last message (s)."""
        return max(0, self.end_ns - self.start_ns) * 1e-9 if self.message_count else 0.0

    def describe(self) -> str:
        """Human summary, one line per topic."""
        width = max((len(t.name) for t in self.topics), default=5)
        lines = [f'bag:       {self.path}', f'storage:   {self.storage}',
                 f'duration:  {self.duration_s:.3f} s',
                 f'start:     {self.start_ns * 1e-9:.3f} s ({self.start_ns} ns)',
                 f'messages:  {self.message_count}', f'topics:    {len(self.topics)}']
        lines += [f'  {t.name:<{width}}  {t.count:>9}  {t.msgtype}' for t in self.topics]
        return '\n'.join(lines)


def _open(bag_path: str | Path) -> AnyReader:
    path = Path(bag_path)
    if path.is_dir() and not (path / 'metadata.yaml').exists():
        hint = ' (left by an interrupted recording)' if (path / RECORDING_MARKER).exists() \
            else ''
        raise BagIncompleteError(f'{path} has no metadata.yaml{hint}; rebuild it with '
                                 f'`tse recover {path}`')
    if not path.exists():
        raise BagReadError(f'bag {path} does not exist')
    reader = AnyReader([path], default_typestore=default_typestore())
    try:
        reader.open()
    except AnyReaderError as exc:
        raise BagReadError(f'cannot read bag {path}: {exc}') from exc
    return reader


def bag_info(bag_path: str | Path) -> BagInfo:
    """Topics with message counts and types, time span and storage of a bag."""
    reader = _open(bag_path)
    try:
        counts: dict[str, TopicInfo] = {}
        for c in reader.connections:
            old = counts.get(c.topic)
            counts[c.topic] = TopicInfo(c.topic, c.msgtype, c.msgcount + (old.count if old
                                                                          else 0))
        n = sum(t.count for t in counts.values())
        return BagInfo(Path(bag_path), _storage_of(Path(bag_path)),
                       int(reader.start_time) if n else 0,
                       int(reader.end_time) - 1 if n else 0, n,
                       tuple(sorted(counts.values(), key=lambda t: t.name)))
    finally:
        reader.close()


def _storage_of(path: Path) -> str:
    meta = path / 'metadata.yaml'
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text(encoding='utf-8'))
            return str(info['rosbag2_bagfile_information']['storage_identifier'])
        except (OSError, yaml.YAMLError, KeyError, TypeError):
            return '?'
    return {'.mcap': 'mcap', '.db3': 'sqlite3'}.get(path.suffix, '?')


def resolve_topic(name: str, available: Iterable[str]) -> str | None:
    """The bag topic that ``name`` means: exact, with a leading '/', or a unique suffix.

    ``'die/melt_temperature'`` finds ``'/tse/die/melt_temperature'`` when no other namespace
    has that topic. Returns None when nothing (or more than one topic) matches.
    """
    names = set(available)
    if name in names:
        return name
    if not name.startswith('/') and '/' + name in names:
        return '/' + name
    tail = '/' + name.lstrip('/')
    hits = [n for n in names if n.endswith(tail)]
    return hits[0] if len(hits) == 1 else None


def decode_float64(data: bytes | memoryview) -> float:
    """Value of a CDR-serialized ``std_msgs/msg/Float64`` without a full deserialisation.

    CDR: a 4-byte encapsulation header (byte 1 is 1 for little endian), then the double at
    payload offset 0 (already 8-aligned). Own code because it is 0.4 us per message against
    2.8 us for the rosbags deserialiser (measured), which matters on hour-long bags.
    """
    if len(data) < 12:
        raise BagReadError(f'Float64 message of {len(data)} bytes (need 12)')
    codec = _LE_DOUBLE if data[1] & 1 else _BE_DOUBLE
    return codec.unpack_from(data, 4)[0]


def _select(reader: AnyReader, topics: Sequence[str] | None, msgtype: str,
            strict: bool) -> dict[str, list]:
    by_topic: dict[str, list] = {}
    for c in reader.connections:
        by_topic.setdefault(c.topic, []).append(c)
    if topics is None:
        return {t: cs for t, cs in by_topic.items() if all(c.msgtype == msgtype for c in cs)}
    if isinstance(topics, str):
        topics = [topics]
    out: dict[str, list] = {}
    for name in topics:
        found = resolve_topic(name, by_topic)
        if found is None:
            if strict:
                raise BagReadError(f'topic {name} is not in the bag; it has '
                                   f'{sorted(by_topic)}')
            continue
        wrong = [c.msgtype for c in by_topic[found] if c.msgtype != msgtype]
        if wrong:
            raise BagReadError(f'topic {found} has type {wrong[0]}, not {msgtype}')
        out[name] = by_topic[found]
    return out


def read_bag_series(bag_path: str | Path, topics: Sequence[str] | None = None, *,
                    strict: bool = False) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Float64 topics of a bag as time series.

    Parameters
    ----------
    bag_path : str or Path
        Bag directory (MCAP or sqlite3).
    topics : sequence of str, optional
        Topics to read (names as in the bag, or resolved by :func:`resolve_topic`); the keys of
        the result are these names. Default: every ``std_msgs/msg/Float64`` topic.
    strict : bool
        Raise when a requested topic is absent (default: leave it out of the result).

    Returns
    -------
    dict[str, (ndarray of int64, ndarray of float64)]
        Topic -> (receive time stamps in ns, values), in time order.

    Raises
    ------
    BagIncompleteError
        The bag lacks ``metadata.yaml`` (run ``tse recover``).
    BagReadError
        A requested topic is not Float64, or absent with ``strict``.
    """
    reader = _open(bag_path)
    try:
        selected = _select(reader, topics, FLOAT64, strict)
        conn_key = {id(c): name for name, cs in selected.items() for c in cs}
        stamps: dict[str, list[int]] = {name: [] for name in selected}
        values: dict[str, list[float]] = {name: [] for name in selected}
        conns = [c for cs in selected.values() for c in cs]
        if conns:
            for conn, t_ns, raw in reader.messages(connections=conns):
                name = conn_key[id(conn)]
                stamps[name].append(t_ns)
                values[name].append(decode_float64(raw))
        return {name: _sorted(np.asarray(stamps[name], dtype=np.int64),
                              np.asarray(values[name], dtype=np.float64))
                for name in selected}
    finally:
        reader.close()


def _sorted(t: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if t.size > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind='stable')
        return t[order], v[order]
    return t, v


def read_bag_strings(bag_path: str | Path, topics: Sequence[str] | None = None, *,
                     strict: bool = False) -> dict[str, tuple[np.ndarray, list[str]]]:
    """``std_msgs/msg/String`` topics of a bag: topic -> (stamps in ns, texts).

    Same selection rules as :func:`read_bag_series` (default: every String topic).
    """
    reader = _open(bag_path)
    try:
        selected = _select(reader, topics, STRING, strict)
        conn_key = {id(c): name for name, cs in selected.items() for c in cs}
        out: dict[str, tuple[list[int], list[str]]] = {name: ([], []) for name in selected}
        conns = [c for cs in selected.values() for c in cs]
        if conns:
            for conn, t_ns, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                t_list, texts = out[conn_key[id(conn)]]
                t_list.append(t_ns)
                texts.append(str(msg.data))
        return {name: (np.asarray(t, dtype=np.int64), texts)
                for name, (t, texts) in out.items()}
    finally:
        reader.close()


REVERSAL_TOLERANCE_S = 1.0
"""Default backward step (s) :func:`stamp_reversals` ignores. Under sim time the recorder
stamps each message with its publication time mapped onto ``/clock``; the messages of two
publishers of one topic (``/diagnostics``, ``/rosout``) can arrive some ms of wall time out of
order, which at 50-100x real time is up to about a second of sim time. A restarted episode
goes back by its whole length."""


@dataclass(frozen=True)
class StampReversal:
    """Where one topic's stamps go backwards in write order.

    Attributes
    ----------
    topic : str
    count : int
        Backward steps (from one message to the next) larger than the tolerance.
    largest_back_s : float
        The largest one (s).
    first_index : int
        Index (in write order, from 0) of the first message that went back.
    first_from_ns, first_to_ns : int
        Stamps before and after that first step (ns).
    """

    topic: str
    count: int
    largest_back_s: float
    first_index: int
    first_from_ns: int
    first_to_ns: int

    def describe(self) -> str:
        """One line of warning."""
        return (f'{self.topic}: stamps go back {self.count} time(s), the first at message '
                f'{self.first_index} from {self.first_from_ns * 1e-9:.3f} s to '
                f'{self.first_to_ns * 1e-9:.3f} s, the largest by {self.largest_back_s:.3f} s '
                '(two recordings interleave, e.g. a restarted simulator clock)')


def _stamps_in_write_order(bag_path: Path):
    """Yield ``(topic, stamp_ns)`` of every message of the bag's storage files, as written."""
    import sqlite3

    from tse_bringup.bag_recover import PartialMcap
    files = sorted(p for p in bag_path.iterdir() if p.suffix in ('.mcap', '.db3'))
    for f in files:
        if f.suffix == '.mcap':
            topics: dict[int, str] = {}
            for kind, item in PartialMcap(f).records():
                if kind == 'channel':
                    topics[item.id] = item.topic
                elif kind == 'message' and item[0] in topics:
                    yield topics[item[0]], int(item[1])
        else:
            conn = sqlite3.connect(f'file:{f}?mode=ro', uri=True)
            try:
                names = dict(conn.execute('SELECT id, name FROM topics'))
                for tid, stamp in conn.execute(
                        'SELECT topic_id, timestamp FROM messages ORDER BY id'):
                    yield names.get(tid, str(tid)), int(stamp)
            finally:
                conn.close()


def stamp_reversals(bag_path: str | Path, topics: Sequence[str] | None = None, *,
                    tolerance_s: float = REVERSAL_TOLERANCE_S) -> dict[str, StampReversal]:
    """Topics whose stamps go backwards (by more than ``tolerance_s``) in write order.

    Parameters
    ----------
    bag_path : str or Path
        Bag directory (MCAP or sqlite3 storage).
    topics : sequence of str, optional
        Topics to look at (names resolved as in :func:`read_bag_series`); default every one.
    tolerance_s : float
        Backward steps up to this many seconds are ignored (see :data:`REVERSAL_TOLERANCE_S`).

    Returns
    -------
    dict[str, StampReversal]
        Only the topics that go back; keyed like ``topics`` (or by bag topic name).
    """
    path = Path(bag_path)
    if not path.is_dir():
        raise BagReadError(f'bag {path} is not a bag directory')
    if tolerance_s < 0 or not np.isfinite(tolerance_s):
        raise ValueError(f'tolerance_s={tolerance_s} must be finite and >= 0')
    tol = int(round(tolerance_s * 1e9))
    last: dict[str, int] = {}
    index: dict[str, int] = {}
    found: dict[str, list] = {}
    for topic, stamp in _stamps_in_write_order(path):
        i = index.get(topic, 0)
        index[topic] = i + 1
        prev = last.get(topic)
        if prev is not None and stamp < prev - tol:
            back = (prev - stamp) * 1e-9
            r = found.get(topic)
            if r is None:
                found[topic] = [1, back, i, prev, stamp]
            else:
                r[0] += 1
                r[1] = max(r[1], back)
        last[topic] = stamp
    keys: dict[str, str] = {t: t for t in found}
    if topics is not None:
        keys = {}
        for name in ([topics] if isinstance(topics, str) else topics):
            hit = resolve_topic(name, index)
            if hit is not None and hit in found:
                keys[hit] = name
    return {keys[t]: StampReversal(t, *found[t]) for t in found if t in keys}


def describe_reversals(reversals: dict[str, StampReversal]) -> list[str]:
    """Warning lines for :func:`stamp_reversals` (empty when nothing goes back)."""
    return [f'warning: {r.describe()}' for _, r in sorted(reversals.items())]


def read_bag_diagnostics(bag_path: str | Path, name: str, topic: str = '/diagnostics'
                         ) -> list[tuple[int, str, dict[str, str]]]:
    """Statuses named ``name`` (exactly, e.g. ``'/tse/extruder_sim'``) from the diagnostics.

    Returns
    -------
    list of (stamp_ns, message, values)
        In time order; ``values`` maps each key to its text.
    """
    reader = _open(bag_path)
    try:
        conns = [c for c in reader.connections
                 if c.topic == topic and c.msgtype == 'diagnostic_msgs/msg/DiagnosticArray']
        out = []
        if conns:
            for conn, t_ns, raw in reader.messages(connections=conns):
                msg = reader.deserialize(raw, conn.msgtype)
                for st in msg.status:
                    if st.name == name:
                        out.append((int(t_ns), str(st.message),
                                    {kv.key: kv.value for kv in st.values}))
        return out
    finally:
        reader.close()
