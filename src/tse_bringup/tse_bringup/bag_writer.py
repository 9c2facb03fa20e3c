"""rosbag2 bag writing that survives ``kill -9``: periodic flush, time stamping, statistics.

No ROS import: the recorder node (:mod:`tse_bringup.recorder_node`) is a thin adapter that
hands received CDR bytes to a :class:`BagRecorder`; this module also holds its policies
(:class:`TopicSelection`, :func:`subscription_qos`, :class:`PublishTimeStamper`).

Crash safety
------------
``rosbags`` writes ``metadata.yaml`` on close only, and an MCAP file is complete only with its
summary and footer. :class:`BagWriter` therefore

* writes a marker file :data:`RECORDING_MARKER` into the bag directory on open (removed once
  ``metadata.yaml`` is written), so an interrupted bag is recognisable;
* on :meth:`BagWriter.flush` closes the pending MCAP chunk (MCAP: every message of a chunk is
  on disk once the chunk record is) or commits the sqlite3 transaction, flushes the file to the
  kernel and optionally calls ``fsync`` (then even a power cut keeps the flushed data).

:class:`BagRecorder` flushes every ``flush_period_s``, so after ``kill -9`` only the messages
of the last flush period are missing, and :func:`tse_bringup.bag_recover.recover_bag` rebuilds
a complete bag from what is on disk.
"""
from __future__ import annotations

import bisect
import fnmatch
import json
import os
import re
import sqlite3
import struct
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

from rosbags.interfaces import Connection, Qos, QosDurability, QosReliability
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.rosbag2.storage_mcap import McapWriter
from rosbags.rosbag2.storage_sqlite3 import Sqlite3Writer
from rosbags.typesys import Stores, get_typestore
from rosbags.typesys.store import Typestore

__all__ = [
    'STORAGES', 'STORAGE_SUFFIX', 'RECORDING_MARKER', 'BAG_VERSION', 'BagWriteError',
    'BagExistsError', 'UnknownMessageType', 'default_bag_name', 'validate_bag_name',
    'BagWriter', 'BagSummary', 'TopicCounters', 'BagRecorder', 'RecorderStats',
    'default_typestore', 'TopicSelection', 'subscription_qos', 'CLOCK_TYPE', 'DEFAULT_TOPICS',
    'decode_clock', 'SimClockMap', 'PublishTimeStamper', 'SequenceTracker', 'encode_string',
]

STORAGES = ('mcap', 'sqlite3')
STORAGE_SUFFIX = {'mcap': '.mcap', 'sqlite3': '.db3'}
RECORDING_MARKER = '.tse_recording.json'
BAG_VERSION = 9  # rosbag2 metadata version written by ROS 2 Jazzy

CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
DEFAULT_TOPICS = ('*', '/diagnostics', '/parameter_events', '/rosout')

_PLUGIN = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}
_BAG_NAME_RE = re.compile(r'^[A-Za-z0-9_][A-Za-z0-9_.\-]*$')


class BagWriteError(RuntimeError):
    """The bag cannot be created or written (exists already, disk full, closed)."""


class BagExistsError(BagWriteError):
    """The bag directory exists already (it is never overwritten)."""


class UnknownMessageType(ValueError):
    """A message type is neither in the typestore nor given with its definition."""


_TYPESTORE: Typestore | None = None


def default_typestore() -> Typestore:
    """The ROS 2 Jazzy typestore of ``rosbags`` (built once per process)."""
    global _TYPESTORE
    if _TYPESTORE is None:
        _TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
    return _TYPESTORE


def default_bag_name(now: datetime | None = None) -> str:
    """Timestamped bag directory name ``tse_YYYYmmdd_HHMMSS`` (local time)."""
    return (now or datetime.now()).strftime('tse_%Y%m%d_%H%M%S')


def validate_bag_name(name: str) -> str | None:
    """Reason why ``name`` is not a plain directory name, or None ('' = timestamped)."""
    if name == '':
        return None
    if not _BAG_NAME_RE.match(name) or name in ('.', '..'):
        return (f'bag_name={name!r} must be a plain directory name (letters, digits, '
                "'_', '-', '.'; no '/')")
    return None


# -- storage plugins that can flush -------------------------------------------------------
# rosbags 0.11.9 keeps the pending MCAP chunk in ``self.chunk`` and writes it with
# ``close_chunk()``; the sqlite3 plugin keeps one transaction open until close. These two
# subclasses add the flush the library lacks (pinned version, checked by the unit tests).

class _FlushingMcapWriter(McapWriter):
    def flush(self, fsync: bool) -> None:
        if self.chunk.msgs:           # only a chunk with messages (schemas ride along)
            self.close_chunk()
        self.bio.flush()
        if fsync:
            os.fsync(self.bio.fileno())


class _FlushingSqlite3Writer(Sqlite3Writer):
    def flush(self, fsync: bool) -> None:
        self.conn.commit()            # sqlite syncs the journal itself on commit


class _FlushingWriter(Writer):
    STORAGE_PLUGINS = {StoragePlugin.MCAP: _FlushingMcapWriter,
                       StoragePlugin.SQLITE3: _FlushingSqlite3Writer}


@dataclass(frozen=True)
class BagSummary:
    """What a closed bag holds.

    Attributes
    ----------
    path : Path
        Bag directory.
    storage : str
        ``'mcap'`` or ``'sqlite3'``.
    counts : dict[str, int]
        Messages per topic.
    start_ns, end_ns : int
        First and last message time stamp (ns; 0 when empty).
    """

    path: Path
    storage: str
    counts: dict[str, int]
    start_ns: int
    end_ns: int

    @property
    def message_count(self) -> int:
        """Total number of messages."""
        return sum(self.counts.values())

    def describe(self) -> str:
        """Multi-line human summary (one line per topic)."""
        dur = (self.end_ns - self.start_ns) * 1e-9 if self.message_count else 0.0
        lines = [f'bag {self.path} ({self.storage}): {self.message_count} messages, '
                 f'{len(self.counts)} topics, {dur:.1f} s']
        lines += [f'  {topic}: {n}' for topic, n in sorted(self.counts.items())]
        return '\n'.join(lines)


class BagWriter:
    """A rosbag2 bag (metadata v9) whose data on disk is complete up to the last flush.

    Parameters
    ----------
    path : str or Path
        Bag directory to create (must not exist).
    storage : {'mcap', 'sqlite3'}
        Storage plugin.
    fsync : bool
        ``fsync`` the file on every flush (survives power loss, not only ``kill -9``).
    typestore : rosbags Typestore, optional
        Source of message definitions and type hashes (default: ROS 2 Jazzy).
    custom_data : dict[str, str], optional
        Written to ``metadata.yaml`` ``custom_data`` (and the recording marker).
    """

    def __init__(self, path: str | Path, *, storage: str = 'mcap', fsync: bool = True,
                 typestore: Typestore | None = None,
                 custom_data: dict[str, str] | None = None) -> None:
        if storage not in STORAGES:
            raise ValueError(f'storage={storage!r} is not one of {list(STORAGES)}')
        self.path = Path(path)
        self.storage = storage
        self.fsync = bool(fsync)
        self.typestore = typestore or default_typestore()
        self.custom_data = dict(custom_data or {})
        for key, value in self.custom_data.items():
            if not isinstance(value, str):
                raise ValueError(f'custom_data[{key!r}] must be a string, got {value!r}')
        self._writer: _FlushingWriter | None = None
        self._connections: list[Connection] = []
        self._topics: list[str] = []
        self.counts: list[int] = []
        self.start_ns = 2**63 - 1
        self.end_ns = 0
        self.closed = False

    @property
    def storage_file(self) -> Path:
        """The storage file inside the bag directory."""
        return self.path / f'{self.path.name}{STORAGE_SUFFIX[self.storage]}'

    @property
    def marker_file(self) -> Path:
        """The recording marker (present while the bag is open or after a crash)."""
        return self.path / RECORDING_MARKER

    @property
    def is_open(self) -> bool:
        """True between :meth:`open` and :meth:`close`/:meth:`abort`."""
        return self._writer is not None

    def open(self) -> BagWriter:
        """Create the bag directory, the storage file and the recording marker.

        Raises :class:`BagExistsError` when the directory exists (also when another process
        creates it meanwhile), :class:`BagWriteError` when it cannot be created.
        """
        if self._writer is not None or self.closed:
            raise BagWriteError(f'bag {self.path} was opened already')
        if self.path.exists():
            raise BagExistsError(f'bag {self.path} exists already; choose another bag_name')
        writer = _FlushingWriter(self.path, version=BAG_VERSION,
                                 storage_plugin=_PLUGIN[self.storage])
        for key, value in self.custom_data.items():
            writer.set_custom_data(key, value)
        try:
            writer.open()
        except (WriterError, OSError) as exc:
            # rosbags 0.11.9 turns the FileExistsError of its mkdir into this WriterError:
            # another process created the directory since the check above
            cls = (BagExistsError if isinstance(exc, WriterError)
                   and 'exists already' in str(exc) else BagWriteError)
            raise cls(f'cannot create bag {self.path}: {exc}') from exc
        self._writer = writer
        marker = {'pid': os.getpid(), 'storage': self.storage,
                  'file': self.storage_file.name, 'opened': datetime.now().isoformat(),
                  'custom_data': self.custom_data}
        try:
            self.marker_file.write_text(json.dumps(marker, indent=1), encoding='utf-8')
        except OSError as exc:
            raise BagWriteError(f'cannot write {self.marker_file}: {exc}') from exc
        return self

    def add_topic(self, topic: str, msgtype: str, *, offered_qos: Sequence[Qos] = (),
                  msgdef: str | None = None, rihs01: str | None = None) -> int:
        """Register a topic; return its handle for :meth:`write`.

        Parameters
        ----------
        topic : str
            Absolute topic name.
        msgtype : str
            ``pkg/msg/Name``.
        offered_qos : sequence of rosbags ``Qos``
            QoS profiles of the publishers (``ros2 bag play`` offers them again).
        msgdef, rihs01 : str, optional
            Message definition (ros2msg) and type hash for a type the typestore lacks.

        Raises
        ------
        UnknownMessageType
            ``msgtype`` is not in the typestore and no ``msgdef`` was given.
        BagWriteError
            The bag is not open or the topic was added already.
        """
        writer = self._require_open()
        if topic in self._topics:
            raise BagWriteError(f'topic {topic} was added to {self.path} already')
        if msgdef is None:
            if msgtype not in self.typestore.fielddefs:
                raise UnknownMessageType(
                    f'message type {msgtype} of topic {topic} is not in the typestore')
            conn = writer.add_connection(topic, msgtype, typestore=self.typestore,
                                         offered_qos_profiles=list(offered_qos))
        else:
            if rihs01 is None:
                raise UnknownMessageType(f'topic {topic}: a msgdef needs its rihs01 hash')
            conn = writer.add_connection(topic, msgtype, msgdef=msgdef, rihs01=rihs01,
                                         offered_qos_profiles=list(offered_qos))
        self._connections.append(conn)
        self._topics.append(topic)
        self.counts.append(0)
        return len(self._connections) - 1

    def write(self, handle: int, stamp_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized (CDR) message with time stamp ``stamp_ns`` (ns)."""
        writer = self._writer
        if writer is None:
            raise BagWriteError(f'bag {self.path} is not open')
        try:
            writer.write(self._connections[handle], stamp_ns, data)
        except OSError as exc:
            raise BagWriteError(f'writing {self.path} failed: {exc}') from exc
        self.counts[handle] += 1
        if stamp_ns < self.start_ns:
            self.start_ns = stamp_ns
        if stamp_ns > self.end_ns:
            self.end_ns = stamp_ns

    def flush(self) -> None:
        """Put every message written so far on disk (see module docstring)."""
        writer = self._require_open()
        try:
            writer.storage.flush(self.fsync)
        except (OSError, sqlite3.Error) as exc:
            raise BagWriteError(f'flushing {self.path} failed: {exc}') from exc

    def topics(self) -> list[str]:
        """Registered topics in handle order."""
        return list(self._topics)

    def topic_counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return dict(zip(self._topics, self.counts))

    def close(self) -> BagSummary:
        """Write index, summary and ``metadata.yaml``; remove the marker."""
        writer = self._require_open()
        self._writer = None
        try:
            writer.close()
        except (OSError, WriterError) as exc:
            raise BagWriteError(f'closing {self.path} failed: {exc}') from exc
        self.closed = True
        self.marker_file.unlink(missing_ok=True)
        return self.summary()

    def abort(self) -> None:
        """Close the file without summary (what a crash leaves; for tests and errors)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.abort()
        self.closed = True

    def summary(self) -> BagSummary:
        """Counts and time span of what was written."""
        empty = not any(self.counts)
        return BagSummary(self.path, self.storage, self.topic_counts(),
                          0 if empty else self.start_ns, 0 if empty else self.end_ns)

    def _require_open(self) -> _FlushingWriter:
        if self._writer is None:
            raise BagWriteError(f'bag {self.path} is not open')
        return self._writer

    def __enter__(self) -> BagWriter:
        if not self.is_open:
            self.open()
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if self.is_open:
            if exc_type is None:
                self.close()
            else:
                self.abort()


# -- recording: stamping policy, gap detection, periodic flush ------------------------------

@dataclass
class TopicCounters:
    """Live counters of one recorded topic.

    Attributes
    ----------
    messages, bytes : int
        Written so far (bytes of CDR payload).
    lost : int
        Messages missing between consecutive publication sequence numbers of one publisher
        (a DDS-level loss before the recorder saw them); see :class:`SequenceTracker` for how
        the messages of several publishers on one topic are told apart.
    superseded : int
        Messages received before the clock started that a later one replaced.
    """

    topic: str
    msgtype: str
    messages: int = 0
    bytes: int = 0
    lost: int = 0
    superseded: int = 0
    last_seq: int | None = None
    check_gaps: bool = True


class SequenceTracker:
    """Messages lost per publisher from publication sequence numbers, without publisher ids.

    Each DDS writer numbers its samples 1, 2, 3, ... and a reader receives one writer's
    samples in that order, so a topic's arrivals are an interleaving of one increasing run per
    publisher. rclpy Jazzy's message info (``take_message(..., raw=True)`` and the
    ``(msg, info)`` callback) carries ``source_timestamp``, ``received_timestamp``,
    ``publication_sequence_number`` and ``reception_sequence_number`` but not the publisher
    GID, so the runs are told apart here: a sequence number continues the run whose last
    number is the largest one below it; none below it opens a new run (a publisher that
    joined or restarted: no loss). A jump ``a -> b`` is counted as lost at once but kept
    tentative until the run's next number confirms it: a number between ``a`` and ``b``
    arriving first shows that ``b`` was a second publisher's, and the count is taken back.

    With one publisher this is exactly "a jump of k counts k - 1 lost". A second publisher on
    the topic (an operator's, a test's) no longer looks like loss (the recorder once reported
    71,303 lost messages on a bag that held every simulator sample). Two publishers whose
    numbers overlap can make a real loss look smaller, never larger than the gaps seen.

    Parameters
    ----------
    max_runs : int
        Runs kept (the least recently continued one is dropped beyond).
    """

    def __init__(self, max_runs: int = 8) -> None:
        if max_runs < 1:
            raise ValueError(f'max_runs={max_runs} must be >= 1')
        self.max_runs = max_runs
        # per run: [last seq, seq before a tentative jump or None, tentative loss, last use]
        self._runs: list[list[Any]] = []
        self._uses = 0
        self.lost = 0

    @property
    def runs(self) -> int:
        """Publishers (runs of sequence numbers) seen and kept."""
        return len(self._runs)

    def reset(self) -> None:
        """Forget the runs (the publishers changed); the count of lost messages stays."""
        self._runs = []

    def observe(self, seq: int) -> int:
        """Take sequence number ``seq``; return the change of :attr:`lost` (may be < 0)."""
        self._uses += 1
        best, best_key, shadow = None, -1, False
        for run in self._runs:
            if run[0] < seq and run[0] > best_key:
                best, best_key, shadow = run, run[0], False
            if run[1] is not None and run[1] < seq < run[0] and run[1] > best_key:
                best, best_key, shadow = run, run[1], True
        before = self.lost
        if best is None:
            self._add_run([seq, None, 0, self._uses])
        elif shadow:
            # ``best[0]`` was another publisher's first number: split the run, undo the loss
            self.lost -= best[2]
            foreign = [best[0], None, 0, best[3]]
            best[:] = [seq, None, 0, self._uses]
            self._add_run(foreign)
            self.lost += seq - best_key - 1
            if seq - best_key - 1 > 0:
                best[1], best[2] = best_key, seq - best_key - 1
        else:
            gap = seq - best[0] - 1
            best[1], best[2] = (best[0], gap) if gap > 0 else (None, 0)
            best[0], best[3] = seq, self._uses
            self.lost += gap
        return self.lost - before

    def _add_run(self, run: list[Any]) -> None:
        self._runs.append(run)
        if len(self._runs) > self.max_runs:
            self._runs.remove(min(self._runs, key=lambda r: r[3]))


@dataclass(frozen=True)
class RecorderStats:
    """Snapshot of a :class:`BagRecorder` for diagnostics."""

    messages: int
    bytes: int
    lost: int
    held: int
    superseded: int
    flushes: int
    seconds_since_flush: float
    per_topic: dict[str, TopicCounters] = field(default_factory=dict)


class BagRecorder:
    """Time-stamped recording into a :class:`BagWriter` with a periodic flush.

    Parameters
    ----------
    writer : BagWriter
        An open writer.
    flush_period_s : float
        Seconds between flushes, the bound on what ``kill -9`` loses (0 < value <= 1).
    monotonic : callable, optional
        Clock for the flush schedule (default ``time.monotonic``; tests inject their own).

    Notes
    -----
    Time stamps are the receive times in ROS time (sim time under ``use_sim_time``). A stamp
    <= 0 means the simulated clock has not started: such a message is held (only the latest
    per topic, the state at sim start) and written with the first positive stamp seen, so the
    bag has no duplicate stamps at its start and no stamp 0 before a clock that starts high.
    When the caller reports the clock (:meth:`clock_seen`), the held messages are written at
    the clock's first positive time instead if that is earlier: a message stamped later can
    be recorded before one stamped earlier of another topic (at x50 the first 0.2 s message
    came before the 0.1 s ones, and every topic's stamps then went back by 0.1 s).
    """

    def __init__(self, writer: BagWriter, *, flush_period_s: float = 0.5,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        if not writer.is_open:
            raise BagWriteError('BagRecorder needs an open BagWriter')
        self.writer = writer
        self._monotonic = monotonic
        self.flush_period_s = flush_period_s
        self.counters: list[TopicCounters] = []
        self._sequences: list[SequenceTracker] = []
        self._held: dict[int, bytes | memoryview] = {}
        self._clock_start_ns: int | None = None
        self.flushes = 0
        self._last_flush = monotonic()

    @property
    def flush_period_s(self) -> float:
        """Seconds between flushes."""
        return self._flush_period_s

    @flush_period_s.setter
    def flush_period_s(self, value: float) -> None:
        if not (0.0 < value <= 1.0):
            raise ValueError(f'flush_period_s={value} must be in (0, 1] s')
        self._flush_period_s = float(value)

    def add_topic(self, topic: str, msgtype: str, *, offered_qos: Sequence[Qos] = (),
                  msgdef: str | None = None, rihs01: str | None = None,
                  publishers: int = 1) -> int:
        """Register a topic (see :meth:`BagWriter.add_topic`); return its handle."""
        handle = self.writer.add_topic(topic, msgtype, offered_qos=offered_qos, msgdef=msgdef,
                                       rihs01=rihs01)
        self.counters.append(TopicCounters(topic, msgtype, check_gaps=publishers == 1))
        self._sequences.append(SequenceTracker())
        return handle

    def set_publisher_count(self, handle: int, publishers: int) -> None:
        """The topic's publishers changed between one and several: start the runs afresh.

        Loss is counted per publisher (:class:`SequenceTracker`) whatever their number; a
        change of the count forgets the runs so that a publisher that left does not pair up
        with one that came.
        """
        c = self.counters[handle]
        check = publishers == 1
        if check != c.check_gaps:
            c.check_gaps = check
            c.last_seq = None
            self._sequences[handle].reset()

    def record(self, handle: int, data: bytes | memoryview, stamp_ns: int,
               seq: int | None = None) -> None:
        """Record one message received at ``stamp_ns`` (ns, ROS time).

        ``seq`` is the publisher's sequence number, when the middleware provides it: a jump
        within one publisher's numbers counts the skipped messages as lost
        (:class:`SequenceTracker`).
        """
        c = self.counters[handle]
        if seq is not None:
            c.lost += self._sequences[handle].observe(seq)
            c.last_seq = seq
        if stamp_ns <= 0:
            if handle in self._held:
                c.superseded += 1
            self._held[handle] = data
            return
        if self._held:
            self._release(stamp_ns)
        self.writer.write(handle, stamp_ns, data)
        c.messages += 1
        c.bytes += len(data)

    def clock_seen(self, sim_ns: int) -> None:
        """The simulated clock showed ``sim_ns`` (ns); its first positive value is kept."""
        if self._clock_start_ns is None and sim_ns > 0:
            self._clock_start_ns = int(sim_ns)

    def _release(self, stamp_ns: int) -> None:
        start = self._clock_start_ns
        if start is not None and 0 < start < stamp_ns:
            stamp_ns = start
        held, self._held = self._held, {}
        for handle, data in sorted(held.items()):
            self.writer.write(handle, stamp_ns, data)
            c = self.counters[handle]
            c.messages += 1
            c.bytes += len(data)

    @property
    def held(self) -> int:
        """Messages waiting for the clock to start."""
        return len(self._held)

    def flush_due(self, now: float | None = None) -> float:
        """Seconds until the next flush is due (<= 0: due now)."""
        now = self._monotonic() if now is None else now
        return self._last_flush + self._flush_period_s - now

    def maybe_flush(self, now: float | None = None) -> bool:
        """Flush when the period has elapsed; True when it flushed."""
        now = self._monotonic() if now is None else now
        if self.flush_due(now) > 0.0:
            return False
        self.flush(now)
        return True

    def flush(self, now: float | None = None) -> None:
        """Flush the writer now."""
        self.writer.flush()
        self.flushes += 1
        self._last_flush = self._monotonic() if now is None else now

    def stats(self) -> RecorderStats:
        """Totals and per-topic counters (copies)."""
        per = {c.topic: TopicCounters(**vars(c)) for c in list(self.counters)}
        return RecorderStats(
            messages=sum(c.messages for c in per.values()),
            bytes=sum(c.bytes for c in per.values()),
            lost=sum(c.lost for c in per.values()),
            held=self.held,
            superseded=sum(c.superseded for c in per.values()),
            flushes=self.flushes,
            seconds_since_flush=self._monotonic() - self._last_flush,
            per_topic=per)

    def close(self) -> BagSummary:
        """Write held messages (stamp 0: the clock never started) and close the bag."""
        if self._held:
            self._release(0)
        return self.writer.close()


# -- what to record and how to subscribe -------------------------------------------------------

def _is_hidden(name: str) -> bool:
    return any(part.startswith('_') for part in name.split('/') if part)


@dataclass(frozen=True)
class TopicSelection:
    """Which graph topics a recorder records.

    Parameters
    ----------
    patterns : tuple of str
        Glob patterns (``fnmatch``; ``*`` also crosses ``/``), evaluated in order, the last
        matching one deciding; a leading ``!`` excludes. A relative pattern is taken inside
        ``namespace``. Default :data:`DEFAULT_TOPICS`: everything in the namespace (measurements,
        commands, filtered channels, ``events``) plus diagnostics, parameter changes and logs.
    namespace : str
        The recorder's namespace (e.g. ``/tse``).
    record_clock : bool
        Record clock topics (type ``rosgraph_msgs/msg/Clock``, e.g. ``/clock``); they are left
        out otherwise whatever the patterns say (the stamps already are sim time).

    Notes
    -----
    Hidden topics (a name part starting with ``_``) are recorded only when a pattern names
    them exactly.
    """

    patterns: tuple[str, ...] = DEFAULT_TOPICS
    namespace: str = '/'
    record_clock: bool = False

    def __post_init__(self) -> None:
        reason = self.check_patterns(self.patterns)
        if reason:
            raise ValueError(reason)
        if not self.namespace.startswith('/'):
            raise ValueError(f'namespace={self.namespace!r} must be absolute')

    @staticmethod
    def check_patterns(patterns: Sequence[str]) -> str | None:
        """Reason why ``patterns`` cannot select topics, or None."""
        if not patterns:
            return 'topics must hold at least one pattern'
        for p in patterns:
            if not isinstance(p, str) or p.lstrip('!') == '' or any(c.isspace() for c in p):
                return f'topics pattern {p!r} must be a non-empty name or glob without spaces'
        if all(p.startswith('!') for p in patterns):
            return 'topics holds only exclusions (!...): nothing would be recorded'
        return None

    def absolute(self, pattern: str) -> str:
        """``pattern`` (without ``!``) resolved in the namespace."""
        if pattern.startswith('/'):
            return pattern
        return self.namespace.rstrip('/') + '/' + pattern

    def selects(self, topic: str, msgtype: str = '') -> bool:
        """Whether ``topic`` (absolute) of type ``msgtype`` is recorded."""
        if msgtype == CLOCK_TYPE or topic == '/clock':
            return self.record_clock
        chosen = False
        hidden = _is_hidden(topic)
        for raw in self.patterns:
            include = not raw.startswith('!')
            pattern = self.absolute(raw.lstrip('!'))
            if hidden and include and pattern != topic:
                continue
            if fnmatch.fnmatchcase(topic, pattern):
                chosen = include
        return chosen


def subscription_qos(offered: Sequence[Qos]) -> tuple[QosReliability, QosDurability]:
    """Reliability and durability that match every publisher (what ``ros2 bag`` does).

    Reliable only when all publishers are reliable (a reliable reader does not match a
    best-effort writer); transient-local only when all are (latched data is then received).
    """
    if offered and all(q.reliability == QosReliability.RELIABLE for q in offered):
        rel = QosReliability.RELIABLE
    else:
        rel = QosReliability.BEST_EFFORT
    if offered and all(q.durability == QosDurability.TRANSIENT_LOCAL for q in offered):
        dur = QosDurability.TRANSIENT_LOCAL
    else:
        dur = QosDurability.VOLATILE
    return rel, dur


# -- publication-time stamping under sim time ---------------------------------------------------

_CLOCK_LE = struct.Struct('<iI')
_CLOCK_BE = struct.Struct('>iI')


def encode_string(text: str) -> bytes:
    """CDR (little endian) of a ``std_msgs/msg/String`` holding ``text``."""
    raw = text.encode('utf-8') + b'\x00'
    return b'\x00\x01\x00\x00' + struct.pack('<I', len(raw)) + raw


def decode_clock(data: bytes | memoryview) -> int:
    """Sim time (ns) of a CDR-serialized ``rosgraph_msgs/msg/Clock`` (int32 sec, uint32 ns)."""
    if len(data) < 12:
        raise ValueError(f'Clock message of {len(data)} bytes (need 12)')
    sec, nsec = (_CLOCK_LE if data[1] & 1 else _CLOCK_BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


class SimClockMap:
    """Publisher wall time -> sim time, from the ``/clock`` messages seen so far.

    Each clock message contributes (its DDS source time stamp, its sim time). The sim time of
    another message is that of the latest clock published at or before it: a simulator that
    publishes ``/clock`` and then the step's measurements gives them exactly the step's time,
    even when a burst of steps is published within microseconds at 50x real time.

    Parameters
    ----------
    history : int
        Clock samples kept (the oldest half is dropped beyond twice this).
    """

    def __init__(self, history: int = 20_000) -> None:
        if history < 1:
            raise ValueError(f'history={history} must be >= 1')
        self._history = history
        self._src: list[int] = []
        self._sim: list[int] = []

    def add(self, source_ns: int, sim_ns: int) -> None:
        """Record that the clock read ``sim_ns`` when published at wall time ``source_ns``."""
        if self._src and source_ns < self._src[-1]:
            i = bisect.bisect_right(self._src, source_ns)
            self._src.insert(i, source_ns)
            self._sim.insert(i, sim_ns)
        else:
            self._src.append(source_ns)
            self._sim.append(sim_ns)
        if len(self._src) > 2 * self._history:
            del self._src[:self._history]
            del self._sim[:self._history]

    @property
    def paused(self) -> bool:
        """True when the last two clock messages carry the same sim time (sim paused)."""
        return len(self._sim) >= 2 and self._sim[-1] == self._sim[-2]

    @property
    def last_source_ns(self) -> int:
        """Source time of the latest clock message (-1 before the first)."""
        return self._src[-1] if self._src else -1

    def sim_at(self, source_ns: int) -> int:
        """Sim time (ns) at wall time ``source_ns``; 0 before the first clock message."""
        i = bisect.bisect_right(self._src, source_ns)
        return self._sim[i - 1] if i else 0


class PublishTimeStamper:
    """Stamps messages with their publication time in sim time, then hands them on.

    A message published at wall time ``w`` can arrive before the clock message published just
    before it (different DDS readers; a clock sample being repaired by reliable DDS). It waits
    until the clock history covers ``w`` (a clock published at or after ``w`` was seen), then
    goes to the :class:`BagRecorder` with ``clock_map.sim_at(w)``; arrival order is kept.
    While the simulator is paused (its last two clocks equal) nothing waits: the sim time is
    the paused one. A message still uncovered after ``max_wait_s`` is released when the clock
    queue was found empty after that (:meth:`clock_idle`) with the latest sim time known,
    and counted in :attr:`uncovered`. Normally a message waits a few ms; a clock sample lost
    on the wire under load and repaired by reliable DDS stalled the clock for 0.6 s in a
    measured run, hence the default of 2 s.

    Parameters
    ----------
    recorder : BagRecorder
    max_wait_s : float
        Longest wait for the clock (s of wall time); what waits is lost by a ``kill -9``.
    """

    def __init__(self, recorder: BagRecorder, *, max_wait_s: float = 2.0,
                 clock_map: SimClockMap | None = None) -> None:
        if not (0.0 <= max_wait_s <= 5.0):
            raise ValueError(f'max_wait_s={max_wait_s} must be in [0, 5] s')
        self.recorder = recorder
        self.clock_map = clock_map or SimClockMap()
        self.max_wait_s = max_wait_s
        self.uncovered = 0
        self._idle_at = float('-inf')
        self._pending: deque[tuple[float, int, bytes | memoryview, int, int | None]] = deque()

    @property
    def pending(self) -> int:
        """Messages waiting for the clock."""
        return len(self._pending)

    def next_deadline(self) -> float | None:
        """Monotonic time after which the oldest waiting message may be released uncovered."""
        return self._pending[0][0] if self._pending else None

    def submit(self, handle: int, data: bytes | memoryview, source_ns: int,
               seq: int | None, now: float) -> None:
        """A message published at wall time ``source_ns`` (ns) arrived at monotonic ``now``."""
        cmap = self.clock_map
        if not self._pending and (source_ns <= cmap.last_source_ns or cmap.paused):
            self.recorder.record(handle, data, cmap.sim_at(source_ns), seq)
        else:
            self._pending.append((now + self.max_wait_s, handle, data, source_ns, seq))

    def clock(self, source_ns: int, sim_ns: int) -> None:
        """A clock message: extend the map and release what it covers."""
        self.clock_map.add(source_ns, sim_ns)
        if self._pending:
            self.release()

    def clock_idle(self, now: float) -> None:
        """The clock queue was found empty at monotonic ``now``: release overdue messages."""
        self._idle_at = now
        if self._pending:
            self.release()

    def release(self, everything: bool = False) -> int:
        """Hand on, in order, every covered or overdue message; return how many."""
        pending, cmap, record = self._pending, self.clock_map, self.recorder.record
        last, paused, idle_at = cmap.last_source_ns, cmap.paused, self._idle_at
        n = 0
        while pending:
            deadline, handle, data, source_ns, seq = pending[0]
            if not (source_ns <= last or paused):
                if not (everything or deadline <= idle_at):
                    break
                if last >= 0:              # before the first clock it is sim time 0 anyway
                    self.uncovered += 1
            pending.popleft()
            record(handle, data, cmap.sim_at(source_ns), seq)
            n += 1
        return n
