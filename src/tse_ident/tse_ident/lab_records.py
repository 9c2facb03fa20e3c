"""Lab results and the process outputs around them, read from rosbag2 bags.

A lab result (:class:`tse_bringup.lab_result.LabResult`) is a ``std_msgs/Float64MultiArray``
on a topic whose name ends with :data:`~tse_bringup.lab_result.LAB_RESULT_TOPIC`, in any
namespace (``/tse/quality/lab/result``, ``/line2/quality/lab/result``, or the root's
``/quality/lab/result``). The part before it is the *namespace* of the line; the process
outputs of that line are read from the same namespace, so a bag of two lines gives each line
its own outputs.

One namespace is analysed at a time: it is the only one found in the bags, or the one named
(``namespace=``); several without a choice is an error that lists them.

A message that is no valid lab result (wrong length, a reversed or non-finite window, a
non-positive value, a topic of another type, undecodable bytes, the same result twice) is
skipped and counted with the reason; reading never fails on one bad message.

Bags are read with ``rosbags`` (MCAP and sqlite3 storage): the lab messages with its
``Reader`` and the ROS 2 Jazzy typestore, the Float64 outputs with
:func:`tse_bringup.bag_reader.read_bag_series` (raw receive stamps, equal stamps allowed).
No ROS import.
"""

from __future__ import annotations

import math
import struct
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tse_bringup.bag_reader import BagReadError, bag_info, read_bag_series
from tse_bringup.bag_writer import BagWriter, default_typestore
from tse_bringup.lab_result import (LAB_RESULT_FIELDS, LAB_RESULT_LABEL, LAB_RESULT_TOPIC,
                                    LabResult)

from .errors import DataError, MissingChannelError, RecordTooShortError
from .quality_correlation import Trace
from .records import resolve_channel

__all__ = [
    'LAB_RESULT_TYPE',
    'SKIP_REASONS',
    'LabRecord',
    'LabRecords',
    'SkippedLabMessage',
    'find_lab_topics',
    'lab_namespace',
    'lab_result_cdr',
    'namespaced_topic',
    'read_lab_results',
    'read_outputs',
    'write_quality_bag',
]

#: Message type of the lab results.
LAB_RESULT_TYPE = 'std_msgs/msg/Float64MultiArray'

#: Why a lab message was skipped (the keys of :attr:`LabRecords.skip_counts`).
SKIP_REASONS = ('wrong type', 'undecodable', 'wrong length', 'bad values', 'duplicate')


def _bag_dir(path: Path) -> Path:
    if path.is_file() and path.suffix in ('.mcap', '.db3'):
        return path.parent
    return path


def lab_namespace(topic: str) -> str | None:
    """Namespace of a lab-result topic, or None when ``topic`` is none.

    ``/tse/quality/lab/result`` -> ``/tse``; ``/quality/lab/result`` -> ``/``. The suffix
    must start at a name boundary (``/tse/myquality/lab/result`` is no lab topic).
    """
    suffix = '/' + LAB_RESULT_TOPIC
    name = '/' + topic.lstrip('/')
    if name == suffix:
        return '/'
    if name.endswith(suffix):
        return name[:-len(suffix)]
    return None


def _normalise_namespace(namespace: str) -> str:
    ns = '/' + namespace.strip().strip('/')
    return ns


def namespaced_topic(channel: str, namespace: str, available: Iterable[str]) -> str:
    """The topic of ``channel`` in ``namespace`` among the topics ``available``.

    ``die/melt_pressure`` in ``/tse`` is ``/tse/die/melt_pressure`` when the bag has it;
    otherwise the channel is resolved (exactly or as a unique '/'-suffix,
    :func:`tse_ident.records.resolve_channel`) among the topics inside the namespace. An
    absolute name (leading '/') is taken as it is.

    Raises
    ------
    MissingChannelError
        No such topic in the namespace, or several (the message lists what there is).
    """
    available = list(available)
    if channel.startswith('/'):
        if channel in available:
            return channel
        raise MissingChannelError(f'topic {channel!r} not found; available: '
                                  f'{sorted(available)}')
    ns = _normalise_namespace(namespace)
    full = ns.rstrip('/') + '/' + channel.strip('/')
    if full in available:
        return full
    inside = available if ns == '/' else [a for a in available if a.startswith(ns + '/')]
    try:
        return resolve_channel(channel, inside)
    except MissingChannelError as exc:
        raise MissingChannelError(f'namespace {ns}: {exc}') from None


@dataclass(frozen=True)
class LabRecord:
    """One valid lab result and where it came from.

    Attributes
    ----------
    result : LabResult
        The decoded result (its window is in the line's ROS time, s).
    stamp_s : float
        Receive time stamp of the message in the bag (s): its arrival, not its sample.
    bag : str
        Bag path it was read from.
    topic : str
        Its topic in the bag.
    """

    result: LabResult
    stamp_s: float
    bag: str
    topic: str


@dataclass(frozen=True)
class SkippedLabMessage:
    """A message on a lab-result topic that is no usable lab result.

    Attributes
    ----------
    bag, topic : str
        Where it is.
    stamp_s : float
        Receive time stamp (s).
    reason : str
        One of :data:`SKIP_REASONS`.
    detail : str
        What exactly is wrong (e.g. the :class:`LabResult` error message).
    """

    bag: str
    topic: str
    stamp_s: float
    reason: str
    detail: str

    def __post_init__(self) -> None:
        if self.reason not in SKIP_REASONS:
            raise ValueError(f'reason={self.reason!r} is not one of {SKIP_REASONS}')

    def to_dict(self) -> dict[str, object]:
        """JSON-ready mapping (the attribute names)."""
        return {'bag': self.bag, 'topic': self.topic, 'stamp_s': self.stamp_s,
                'reason': self.reason, 'detail': self.detail}


@dataclass(frozen=True)
class LabRecords:
    """The lab results of one namespace read from one or more bags.

    Attributes
    ----------
    namespace : str
        The line's namespace (``/tse``; ``/`` for the root).
    records : tuple of LabRecord
        Valid results, ordered by sample start (then bag order).
    skipped : tuple of SkippedLabMessage
        Messages that were no usable result, in reading order.
    topics : mapping of str to str
        Bag path -> lab topic read from it (bags without one are absent).
    """

    namespace: str
    records: tuple[LabRecord, ...]
    skipped: tuple[SkippedLabMessage, ...]
    topics: Mapping[str, str]

    @property
    def results(self) -> tuple[LabResult, ...]:
        """The lab results alone, in :attr:`records` order."""
        return tuple(r.result for r in self.records)

    @property
    def skip_counts(self) -> dict[str, int]:
        """Skipped messages per reason (only reasons that occurred)."""
        return dict(Counter(s.reason for s in self.skipped))

    def describe(self) -> str:
        """One line: how many results were read and what was skipped."""
        text = (f'{len(self.records)} lab result{"s" if len(self.records) != 1 else ""} in '
                f'namespace {self.namespace} from {len(self.topics)} bag'
                f'{"s" if len(self.topics) != 1 else ""}')
        if self.skipped:
            parts = ', '.join(f'{n} {reason}' for reason, n in sorted(self.skip_counts.items()))
            text += f'; skipped {len(self.skipped)} message(s): {parts}'
        return text


def lab_result_cdr(result: LabResult | Sequence[float], *, little_endian: bool = True) -> bytes:
    """CDR bytes of the ``std_msgs/Float64MultiArray`` of a lab result (bags, tests, tools).

    ``result`` may also be a raw sequence of floats (any length), to write bad messages.
    The one ``layout.dim`` carries :data:`~tse_bringup.lab_result.LAB_RESULT_LABEL`.
    """
    store = default_typestore()
    data = result.to_array() if isinstance(result, LabResult) else [float(v) for v in result]
    layout = store.types['std_msgs/msg/MultiArrayLayout']
    dim = store.types['std_msgs/msg/MultiArrayDimension']
    msg = store.types[LAB_RESULT_TYPE](
        layout=layout(dim=[dim(label=LAB_RESULT_LABEL, size=len(data), stride=len(data))],
                      data_offset=0),
        data=np.asarray(data, dtype=np.float64))
    return bytes(store.serialize_cdr(msg, LAB_RESULT_TYPE, little_endian=little_endian))


def _topics(bag: Path) -> dict[str, str]:
    """Topic -> type of a bag; a clear :class:`DataError` for an unreadable bag."""
    if not bag.exists():
        raise DataError(f'{bag}: no such file or directory')
    try:
        info = bag_info(_bag_dir(bag))
    except BagReadError as exc:
        raise DataError(str(exc)) from None
    return {t.name: t.msgtype for t in info.topics}


def find_lab_topics(bag: str | Path) -> dict[str, tuple[str, str]]:
    """Lab-result topics of a bag: namespace -> (topic, message type).

    Every topic whose name ends with the lab-result topic counts, whatever its type (a topic
    of another type is reported and its messages skipped by :func:`read_lab_results`).
    """
    out: dict[str, tuple[str, str]] = {}
    for name, msgtype in _topics(Path(bag)).items():
        ns = lab_namespace(name)
        if ns is not None:
            out[ns] = (name, msgtype)
    return out


def _choose_namespace(found: Mapping[str, Mapping[str, tuple[str, str]]],
                      namespace: str | None) -> str:
    every = sorted({ns for per_bag in found.values() for ns in per_bag})
    listing = '; '.join(f'{bag}: {", ".join(sorted(per_bag)) or "none"}'
                        for bag, per_bag in found.items())
    if not every:
        raise MissingChannelError(f'no lab-result topic (a name ending in '
                                  f'{LAB_RESULT_TOPIC!r}) in {", ".join(found)}')
    if namespace is not None:
        ns = _normalise_namespace(namespace)
        if ns not in every:
            raise MissingChannelError(f'namespace {ns} has no {LAB_RESULT_TOPIC} topic; '
                                      f'namespaces with lab results: {", ".join(every)} '
                                      f'({listing})')
        return ns
    if len(every) > 1:
        raise DataError(f'lab results in {len(every)} namespaces: {", ".join(every)} '
                        f'({listing}); choose one with --namespace')
    return every[0]


def _decode(store, raw: bytes | memoryview, msgtype: str) -> tuple[str, str] | LabResult:
    """A lab result, or (reason, detail) why the message is none."""
    if msgtype != LAB_RESULT_TYPE:
        return 'wrong type', f'message type {msgtype}, expected {LAB_RESULT_TYPE}'
    try:
        data = np.asarray(store.deserialize_cdr(raw, msgtype).data, dtype=float)
    except Exception as exc:  # noqa: BLE001 - rosbags raises assorted errors on bad bytes
        return 'undecodable', f'CDR of {len(raw)} bytes: {type(exc).__name__}: {exc}'
    if data.ndim != 1 or data.size != len(LAB_RESULT_FIELDS):
        return 'wrong length', (f'{data.size} values, expected {len(LAB_RESULT_FIELDS)} '
                                f'({LAB_RESULT_LABEL})')
    try:
        return LabResult.from_array(data)
    except ValueError as exc:
        return 'bad values', str(exc)


def _same(a: LabResult, b: LabResult) -> bool:
    return all(x == y or (math.isnan(x) and math.isnan(y))
               for x, y in zip(a.to_array(), b.to_array()))


def read_lab_results(bags: str | Path | Sequence[str | Path], *,
                     namespace: str | None = None) -> LabRecords:
    """Every lab result of one namespace in one or more bags.

    Parameters
    ----------
    bags : path or sequence of paths
        rosbag2 bags (directory with ``metadata.yaml``, or its .mcap/.db3 file). A bag
        without a lab topic is allowed when another has one.
    namespace : str, optional
        The line's namespace (``/tse`` or ``tse``; ``/`` for the root). Needed when the bags
        hold lab results in more than one namespace.

    Returns
    -------
    LabRecords
        Valid results ordered by sample start; skipped messages with their reasons. A
        result equal in every field to one read before (e.g. two overlapping bags) is
        skipped as ``duplicate``, so it is not counted twice.

    Raises
    ------
    DataError
        A bag is missing or unreadable (an interrupted recording names ``tse recover``),
        no bag has a lab topic, or several namespaces have one and none was chosen.
    MissingChannelError
        ``namespace`` has no lab topic.
    """
    from rosbags.rosbag2 import Reader, ReaderError

    paths = [Path(bags)] if isinstance(bags, (str, Path)) else [Path(b) for b in bags]
    if not paths:
        raise DataError('no bag given')
    found = {str(p): find_lab_topics(p) for p in paths}
    ns = _choose_namespace(found, namespace)
    store = default_typestore()
    records: list[LabRecord] = []
    skipped: list[SkippedLabMessage] = []
    topics: dict[str, str] = {}
    for path in paths:
        key = str(path)
        if ns not in found[key]:
            continue
        topic = found[key][ns][0]
        topics[key] = topic
        try:
            with Reader(_bag_dir(path)) as reader:
                conns = [c for c in reader.connections if c.topic == topic]
                for conn, stamp, raw in reader.messages(connections=conns):
                    t = stamp * 1e-9
                    got = _decode(store, raw, conn.msgtype)
                    if not isinstance(got, LabResult):
                        skipped.append(SkippedLabMessage(key, topic, t, *got))
                    elif any(_same(got, r.result) for r in records):
                        skipped.append(SkippedLabMessage(
                            key, topic, t, 'duplicate',
                            f'same as an earlier result with window '
                            f'[{got.sample_start_s:g}, {got.sample_end_s:g}] s'))
                    else:
                        records.append(LabRecord(got, t, key, topic))
        except ReaderError as exc:
            raise DataError(f'cannot read bag {path}: {exc}') from None
    order = sorted(range(len(records)),
                   key=lambda i: (records[i].result.sample_start_s, i))
    return LabRecords(ns, tuple(records[i] for i in order), tuple(skipped), topics)


def read_outputs(bag: str | Path, channels: Sequence[str], namespace: str, *,
                 optional: Sequence[str] = ()) -> dict[str, Trace]:
    """Float64 process outputs of one namespace of a bag, keyed by the channel names given.

    Parameters
    ----------
    bag : path
    channels : sequence of str
        Channels (``die/melt_pressure``) resolved by :func:`namespaced_topic`; each must be
        in the bag.
    namespace : str
        The line's namespace (from :class:`LabRecords`).
    optional : sequence of str
        Further channels read when present (e.g. ``feeder/blend``), left out otherwise.

    Returns
    -------
    dict of str to Trace
        Receive stamps (s, time order; equal stamps are kept: under sim time the recorder
        gives a burst one stamp) and values (NaN kept).

    Raises
    ------
    MissingChannelError
        A channel is not in the namespace of the bag (the message lists what is), or is
        not ``std_msgs/Float64``.
    RecordTooShortError
        A channel has no messages.
    """
    path = Path(bag)
    avail = _topics(path)
    wanted: dict[str, str] = {}
    for ch in channels:
        try:
            wanted[ch] = namespaced_topic(ch, namespace, avail)
        except MissingChannelError as exc:
            raise MissingChannelError(f'{path}: {exc}') from None
    for ch in optional:
        if ch in wanted:
            continue
        try:
            wanted[ch] = namespaced_topic(ch, namespace, avail)
        except MissingChannelError:
            pass
    if not wanted:
        return {}
    try:
        raw = read_bag_series(_bag_dir(path), list(wanted.values()), strict=True)
    except BagReadError as exc:
        raise MissingChannelError(f'{path}: {exc}') from None
    out = {}
    for ch, topic in wanted.items():
        t_ns, v = raw[topic]
        if t_ns.size == 0:
            if ch not in channels:
                continue
            raise RecordTooShortError(f'{path}: topic {topic} has no messages')
        out[ch] = Trace(ch, t_ns * 1e-9, v)
    return out


_F64 = 'std_msgs/msg/Float64'
_CDR_LE = b'\x00\x01\x00\x00'


def write_quality_bag(path: str | Path, *, channels: Mapping[str, tuple] | None = None,
                      lab: Sequence[tuple[float, LabResult | Sequence[float]]] = (),
                      lab_topic: str = '/tse/' + LAB_RESULT_TOPIC,
                      storage: str = 'mcap') -> Path:
    """Write a bag as the recorder does (:class:`tse_bringup.bag_writer.BagWriter`).

    For tests, examples and converting lab sheets: Float64 outputs and lab results in one
    bag, every message in time order.

    Parameters
    ----------
    path : str or Path
        Bag directory to create (must not exist).
    channels : mapping of topic to (t, values), optional
        ``std_msgs/Float64`` topics: receive stamps (s) and values.
    lab : sequence of (stamp_s, result)
        Lab messages: receive stamp (s) and a :class:`LabResult` or a raw list of floats
        (to write bad messages).
    lab_topic : str
        Topic of the lab results.
    storage : {'mcap', 'sqlite3'}

    Returns
    -------
    Path
        ``path``.
    """
    items: list[tuple[int, int, bytes]] = []
    with BagWriter(path, storage=storage, fsync=False) as w:
        for topic, (t, v) in (channels or {}).items():
            h = w.add_topic(topic, _F64)
            for ti, vi in zip(np.asarray(t, float), np.asarray(v, float)):
                items.append((int(round(ti * 1e9)), h, _CDR_LE + struct.pack('<d', vi)))
        if lab:
            h = w.add_topic(lab_topic, LAB_RESULT_TYPE)
            for stamp, result in lab:
                items.append((int(round(stamp * 1e9)), h, lab_result_cdr(result)))
        items.sort(key=lambda it: (it[0], it[1]))
        for stamp_ns, h, data in items:
            w.write(h, stamp_ns, data)
    return Path(path)
