"""Rebuild a complete rosbag2 bag from what an interrupted recording left on disk.

After ``kill -9`` (or a power cut) of the recorder the bag directory holds the storage file
without its end (MCAP: no summary and footer; sqlite3: a rolled-back last transaction), no
``metadata.yaml``, and the marker :data:`tse_bringup.bag_writer.RECORDING_MARKER`.
:func:`recover_bag` reads every complete record (MCAP: every complete chunk, so up to the last
flush of the recorder), writes a new bag with correct counts beside it, checks that ``rosbags``
reads it back, and only then swaps it in; the damaged file is kept as ``<file>.damaged``
unless asked otherwise. No ROS import.

The MCAP scanner is our own because a reader that needs the footer (``rosbags``) cannot open a
file that lacks one: it walks the records from the start and stops at the first one that is
truncated or malformed.
"""
from __future__ import annotations

import json
import mmap
import os
import shutil
import sqlite3
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rosbags.rosbag2.metadata import parse_qos
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore

from tse_bringup.bag_writer import RECORDING_MARKER, STORAGE_SUFFIX, BagWriter, default_typestore

__all__ = [
    'BagRecoveryError', 'McapSchema', 'McapChannel', 'PartialMcap', 'BagStatus', 'bag_status',
    'RecoveryReport', 'recover_bag', 'count_mcap_messages', 'DAMAGED_SUFFIX',
]

MCAP_MAGIC = b'\x89MCAP0\r\n'
DAMAGED_SUFFIX = '.damaged'

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL = 0x01, 0x02, 0x03, 0x04
OP_MESSAGE, OP_CHUNK, OP_DATA_END = 0x05, 0x06, 0x0F

_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_REC = struct.Struct('<BQ')            # opcode, body length
_MSG = struct.Struct('<HIQQ')          # channel id, sequence, log time, publish time
_CHUNK = struct.Struct('<QQQI')        # start, end, uncompressed size, uncompressed crc


class BagRecoveryError(RuntimeError):
    """The bag cannot be recovered (no storage file, recorder still running, unreadable)."""


class _Malformed(ValueError):
    pass


@dataclass(frozen=True)
class McapSchema:
    """An MCAP schema record: message type and its definition."""

    id: int
    name: str
    encoding: str
    data: str


@dataclass(frozen=True)
class McapChannel:
    """An MCAP channel record: topic of one schema, with metadata (QoS)."""

    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


def _string(buf: memoryview, pos: int, end: int) -> tuple[str, int]:
    if pos + 4 > end:
        raise _Malformed('string length beyond record')
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > end:
        raise _Malformed('string beyond record')
    return bytes(buf[pos:pos + n]).decode('utf-8'), pos + n


def _parse_schema(buf: memoryview, pos: int, end: int) -> McapSchema:
    if pos + 2 > end:
        raise _Malformed('schema record too short')
    (sid,) = _U16.unpack_from(buf, pos)
    name, pos = _string(buf, pos + 2, end)
    encoding, pos = _string(buf, pos, end)
    data, pos = _string(buf, pos, end)
    return McapSchema(sid, name, encoding, data)


def _parse_channel(buf: memoryview, pos: int, end: int) -> McapChannel:
    if pos + 4 > end:
        raise _Malformed('channel record too short')
    cid, sid = _U16.unpack_from(buf, pos)[0], _U16.unpack_from(buf, pos + 2)[0]
    topic, pos = _string(buf, pos + 4, end)
    encoding, pos = _string(buf, pos, end)
    if pos + 4 > end:
        raise _Malformed('channel metadata beyond record')
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    stop = pos + n
    if stop > end:
        raise _Malformed('channel metadata beyond record')
    meta = {}
    while pos < stop:
        key, pos = _string(buf, pos, stop)
        value, pos = _string(buf, pos, stop)
        meta[key] = value
    return McapChannel(cid, sid, topic, encoding, meta)


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == '':
        return data
    if compression == 'zstd':
        try:
            from compression import zstd  # Python >= 3.14
        except ImportError:
            from backports import zstd
        return zstd.decompress(data)
    if compression == 'lz4':
        from lz4.frame import decompress
        return decompress(data)
    raise _Malformed(f'unsupported chunk compression {compression!r}')


class PartialMcap:
    """Sequential reader of an MCAP file that may lack its end.

    Iterate :meth:`records` for ``('schema', McapSchema)``, ``('channel', McapChannel)`` and
    ``('message', (channel_id, log_time_ns, data))`` in file order; a chunk's messages are
    yielded only when the whole chunk is intact. Afterwards :attr:`valid_end` is the offset
    after the last intact record, :attr:`complete` tells whether the data section ended
    properly, and :attr:`problem` says why reading stopped early.
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.size = self.path.stat().st_size
        self.valid_end = 0
        self.complete = False
        self.problem: str | None = None

    def records(self) -> Iterator[tuple[str, Any]]:
        """Yield the records (see class docstring)."""
        if self.size < len(MCAP_MAGIC):
            self.problem = 'file shorter than the MCAP magic'
            return
        with open(self.path, 'rb') as fh, mmap.mmap(fh.fileno(), 0,
                                                    access=mmap.ACCESS_READ) as mm:
            buf = memoryview(mm)
            try:
                yield from self._walk(buf)
            finally:
                buf.release()

    def _walk(self, buf: memoryview) -> Iterator[tuple[str, Any]]:
        if bytes(buf[:8]) != MCAP_MAGIC:
            self.problem = 'not an MCAP file (bad magic)'
            return
        pos = 8
        self.valid_end = pos
        size = len(buf)
        while True:
            if pos + 9 > size:
                if pos < size:
                    self.problem = f'truncated record header at offset {pos}'
                else:
                    self.problem = 'file ends without data-end record and footer'
                return
            op, length = _REC.unpack_from(buf, pos)
            body, end = pos + 9, pos + 9 + length
            if end > size:
                self.problem = (f'truncated record (opcode 0x{op:02x}) at offset {pos}: '
                                f'{length} bytes announced, {size - body} on disk')
                return
            try:
                items = self._record(op, buf, body, end)
            except (_Malformed, struct.error, UnicodeDecodeError, ValueError) as exc:
                self.problem = f'malformed record (opcode 0x{op:02x}) at offset {pos}: {exc}'
                return
            yield from items
            pos = end
            self.valid_end = pos
            if op in (OP_DATA_END, OP_FOOTER):
                self.complete = True
                return

    def _record(self, op: int, buf: memoryview, pos: int, end: int) -> list[tuple[str, Any]]:
        if op == OP_HEADER:
            profile, _ = _string(buf, pos, end)
            if profile != 'ros2':
                raise _Malformed(f'MCAP profile {profile!r} is not ros2')
            return []
        if op == OP_SCHEMA:
            return [('schema', _parse_schema(buf, pos, end))]
        if op == OP_CHANNEL:
            return [('channel', _parse_channel(buf, pos, end))]
        if op == OP_MESSAGE:
            if pos + _MSG.size > end:
                raise _Malformed('message record too short')
            cid, _seq, log_time, _pub = _MSG.unpack_from(buf, pos)
            return [('message', (cid, log_time, bytes(buf[pos + _MSG.size:end])))]
        if op == OP_CHUNK:
            return self._chunk(buf, pos, end)
        return []                    # message indexes, attachments, metadata: not needed

    def _chunk(self, buf: memoryview, pos: int, end: int) -> list[tuple[str, Any]]:
        if pos + _CHUNK.size > end:
            raise _Malformed('chunk header too short')
        _start, _stop, usize, _crc = _CHUNK.unpack_from(buf, pos)
        compression, pos = _string(buf, pos + _CHUNK.size, end)
        if pos + 8 > end:
            raise _Malformed('chunk records length beyond record')
        (n,) = _U64.unpack_from(buf, pos)
        pos += 8
        if pos + n != end:
            raise _Malformed(f'chunk records length {n} does not fill the record')
        raw = _decompress(bytes(buf[pos:end]), compression, usize)
        if len(raw) != usize:
            raise _Malformed(f'chunk holds {len(raw)} bytes, header says {usize}')
        inner = memoryview(raw)
        out: list[tuple[str, Any]] = []
        p = 0
        while p < usize:
            if p + 9 > usize:
                raise _Malformed('truncated record inside chunk')
            op, length = _REC.unpack_from(inner, p)
            body, stop = p + 9, p + 9 + length
            if stop > usize:
                raise _Malformed('record overruns its chunk')
            if op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                out.extend(self._record(op, inner, body, stop))
            p = stop
        return out


def count_mcap_messages(path: str | Path) -> dict[str, int]:
    """Messages per topic in the intact part of an MCAP file (also while it is recorded)."""
    reader = PartialMcap(path)
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    for kind, item in reader.records():
        if kind == 'channel':
            topics[item.id] = item.topic
            counts.setdefault(item.topic, 0)
        elif kind == 'message' and item[0] in topics:
            counts[topics[item[0]]] += 1
    return counts


# -- bag state --------------------------------------------------------------------------------

@dataclass(frozen=True)
class BagStatus:
    """What a bag directory holds.

    ``state`` is ``'complete'`` (``metadata.yaml``, no marker) or ``'interrupted'`` (marker
    left by a recorder that did not close, or storage files without ``metadata.yaml``).
    """

    path: Path
    state: str
    storage: str
    storage_files: tuple[Path, ...]
    reason: str
    recorder_pid: int | None = None
    custom_data: dict[str, str] = field(default_factory=dict)


def _pid_alive(pid: int) -> bool:
    if pid <= 0 or pid == os.getpid():
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:  # a zombie (killed, not yet reaped) is not recording
        return Path(f'/proc/{pid}/stat').read_text().split(')')[-1].split()[0] != 'Z'
    except OSError:
        return True


def bag_status(bag: str | Path) -> BagStatus:
    """Inspect ``bag`` (a directory); raise :class:`BagRecoveryError` when it is no bag."""
    bag = Path(bag)
    if not bag.is_dir():
        raise BagRecoveryError(f'{bag} is not a bag directory')
    marker_path = bag / RECORDING_MARKER
    marker: dict[str, Any] = {}
    if marker_path.exists():
        try:
            marker = json.loads(marker_path.read_text(encoding='utf-8'))
        except (OSError, ValueError):
            marker = {'corrupt': True}
    files: list[Path] = []
    storage = str(marker.get('storage', ''))
    if marker.get('file') and (bag / str(marker['file'])).exists():
        files = [bag / str(marker['file'])]
    else:
        for name, suffix in STORAGE_SUFFIX.items():
            found = sorted(p for p in bag.glob(f'*{suffix}') if p.is_file())
            if found:
                files, storage = found, name
                break
    if files and not storage:
        storage = 'mcap' if files[0].suffix == '.mcap' else 'sqlite3'
    custom = {str(k): str(v) for k, v in dict(marker.get('custom_data') or {}).items()}
    pid = marker.get('pid')
    pid = int(pid) if isinstance(pid, int) else None
    has_meta = (bag / 'metadata.yaml').exists()
    if has_meta and not marker_path.exists():
        return BagStatus(bag, 'complete', storage, tuple(files), 'metadata.yaml present',
                         None, custom)
    if not files:
        raise BagRecoveryError(f'{bag} holds no .mcap or .db3 storage file')
    reason = ('recording marker present: the recorder did not close the bag'
              if marker_path.exists() else 'no metadata.yaml')
    return BagStatus(bag, 'interrupted', storage, tuple(files), reason, pid, custom)


# -- recovery ---------------------------------------------------------------------------------

@dataclass
class RecoveryReport:
    """Outcome of :func:`recover_bag`.

    Attributes
    ----------
    counts : dict[str, int]
        Messages per topic in the rebuilt bag.
    discarded_bytes : int
        Bytes at the end of the damaged file(s) that held no intact record.
    problems : list[str]
        Why reading stopped early, per file.
    skipped_topics : dict[str, str]
        Topics left out, with the reason (e.g. no usable type definition).
    damaged_files : list[Path]
        Where the original storage files are now (empty when discarded).
    """

    path: Path
    storage: str
    counts: dict[str, int] = field(default_factory=dict)
    start_ns: int = 0
    end_ns: int = 0
    discarded_bytes: int = 0
    problems: list[str] = field(default_factory=list)
    skipped_topics: dict[str, str] = field(default_factory=dict)
    damaged_files: list[Path] = field(default_factory=list)

    @property
    def message_count(self) -> int:
        """Total messages recovered."""
        return sum(self.counts.values())

    def describe(self) -> str:
        """Human summary."""
        dur = (self.end_ns - self.start_ns) * 1e-9 if self.message_count else 0.0
        lines = [f'recovered {self.path} ({self.storage}): {self.message_count} messages on '
                 f'{len(self.counts)} topics, {dur:.1f} s; {self.discarded_bytes} bytes of '
                 'incomplete tail discarded']
        lines += [f'  {t}: {n}' for t, n in sorted(self.counts.items())]
        lines += [f'  note: {p}' for p in self.problems]
        lines += [f'  skipped {t}: {r}' for t, r in sorted(self.skipped_topics.items())]
        lines += [f'  damaged original kept as {p}' for p in self.damaged_files]
        return '\n'.join(lines)


@dataclass(frozen=True)
class _TopicDef:
    topic: str
    msgtype: str
    encoding: str        # 'ros2msg' | 'ros2idl' | ''
    msgdef: str
    qos: str


def _type_hash(msgtype: str, encoding: str, msgdef: str) -> tuple[str, str]:
    """(msgdef, rihs01) for a recovered connection; raise ValueError when impossible."""
    if msgdef:
        store = get_typestore(Stores.EMPTY)
        if encoding == 'ros2idl':
            sep = '=' * 80 + '\n'
            parts = msgdef.split(sep)[1:] if msgdef.startswith(f'{sep}IDL: ') else [msgdef]
            for part in parts:
                store.register(get_types_from_idl(part.split('\n', 1)[1]
                                                  if part.startswith('IDL: ') else part))
        else:
            store.register(get_types_from_msg(msgdef, msgtype))
        return msgdef, store.hash_rihs01(msgtype)
    store = default_typestore()
    if msgtype not in store.fielddefs:
        raise ValueError(f'no definition of {msgtype} in the file nor in the typestore')
    return store.generate_msgdef(msgtype, ros_version=2)[0], store.hash_rihs01(msgtype)


def _iter_mcap(path: Path, report: RecoveryReport) -> Iterator[tuple[str, Any]]:
    reader = PartialMcap(path)
    schemas: dict[int, McapSchema] = {}
    for kind, item in reader.records():
        if kind == 'schema':
            schemas[item.id] = item
        elif kind == 'channel':
            schema = schemas.get(item.schema_id)
            if schema is None:
                report.skipped_topics[item.topic] = f'channel {item.id} names no known schema'
                continue
            yield 'topic', (item.id, _TopicDef(
                item.topic, schema.name, schema.encoding, schema.data,
                item.metadata.get('offered_qos_profiles', '')))
        else:
            yield kind, item
    report.discarded_bytes += reader.size - reader.valid_end
    if reader.problem and not reader.complete:
        report.problems.append(f'{path.name}: {reader.problem}')


def _iter_sqlite(path: Path, report: RecoveryReport) -> Iterator[tuple[str, Any]]:
    try:
        # read-write on purpose: opening rolls a hot journal (the unfinished transaction) back
        conn = sqlite3.connect(str(path))
        try:
            tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE "
                                                 "type='table'")}
            if not {'topics', 'messages'} <= tables:
                raise BagRecoveryError(f'{path} is not a rosbag2 sqlite3 database')
            defs: dict[str, tuple[str, str]] = {}
            if 'message_definitions' in tables:
                for typ, enc, text in conn.execute(
                        'SELECT topic_type, encoding, encoded_message_definition '
                        'FROM message_definitions'):
                    defs[typ] = (enc, text)
            cols = {r[1] for r in conn.execute('PRAGMA table_info(topics)')}
            qos_col = 'offered_qos_profiles' if 'offered_qos_profiles' in cols else "''"
            for tid, name, typ, qos in conn.execute(
                    f'SELECT id, name, type, {qos_col} FROM topics'):
                enc, text = defs.get(typ, ('', ''))
                yield 'topic', (tid, _TopicDef(name, typ, enc, text, qos))
            for tid, stamp, data in conn.execute(
                    'SELECT topic_id, timestamp, data FROM messages ORDER BY id'):
                yield 'message', (tid, stamp, data)
        finally:
            conn.close()
    except sqlite3.DatabaseError as exc:
        report.problems.append(f'{path.name}: {exc}')


def recover_bag(bag: str | Path, *, keep_damaged: bool = True, force: bool = False
                ) -> RecoveryReport:
    """Rebuild ``bag`` in place from its storage files.

    Parameters
    ----------
    bag : str or Path
        Bag directory.
    keep_damaged : bool
        Keep the original storage file(s) as ``<file>.damaged`` (default) instead of
        deleting them after the rebuilt bag was verified.
    force : bool
        Rebuild even a complete bag, or one whose recorder process still seems alive.

    Raises
    ------
    BagRecoveryError
        Nothing to recover, the recorder still runs, or the rebuilt bag does not verify.
    """
    status = bag_status(bag)
    bag = status.path
    if status.state == 'complete' and not force:
        raise BagRecoveryError(f'{bag} is complete ({status.reason}); nothing to recover '
                               '(use force to rebuild anyway)')
    if status.recorder_pid is not None and _pid_alive(status.recorder_pid) and not force:
        raise BagRecoveryError(f'{bag} is still being recorded by pid {status.recorder_pid}; '
                               'stop the recorder first')
    report = RecoveryReport(bag, status.storage)
    work = bag.parent / f'.{bag.name}.recovering'
    if work.exists():
        shutil.rmtree(work)            # left over by an interrupted recovery
    work.mkdir()
    try:
        custom = dict(status.custom_data)
        custom['tse.recovered_from'] = ','.join(p.name for p in status.storage_files)
        writer = BagWriter(work / bag.name, storage=status.storage, fsync=True,
                           custom_data=custom)
        writer.open()
        try:
            _copy(status, writer, report)
            summary = writer.close()
        except BaseException:
            writer.abort()
            raise
        report.counts = summary.counts
        report.start_ns, report.end_ns = summary.start_ns, summary.end_ns
        _verify(work / bag.name, summary.counts)
        _swap(status, work / bag.name, report, keep_damaged)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report


def _copy(status: BagStatus, writer: BagWriter, report: RecoveryReport) -> None:
    handles: dict[tuple[str, str], int] = {}
    for path in status.storage_files:
        local: dict[int, int | None] = {}
        it = _iter_mcap(path, report) if status.storage == 'mcap' else _iter_sqlite(path,
                                                                                 report)
        for kind, item in it:
            if kind == 'topic':
                key, tdef = item
                ident = (tdef.topic, tdef.msgtype)
                if ident not in handles:
                    try:
                        msgdef, digest = _type_hash(tdef.msgtype, tdef.encoding, tdef.msgdef)
                        qos = parse_qos(tdef.qos) if tdef.qos else []
                    except Exception as exc:  # rosbags raises several types for bad defs
                        report.skipped_topics[tdef.topic] = f'{tdef.msgtype}: {exc}'
                        local[key] = None
                        continue
                    handles[ident] = writer.add_topic(
                        tdef.topic, tdef.msgtype, offered_qos=qos, msgdef=msgdef,
                        rihs01=digest)
                local[key] = handles[ident]
            elif kind == 'message':
                key, stamp, data = item
                handle = local.get(key)
                if handle is not None:
                    writer.write(handle, stamp, data)


def _verify(new_bag: Path, counts: dict[str, int]) -> None:
    from rosbags.highlevel import AnyReader, AnyReaderError
    try:
        with AnyReader([new_bag]) as reader:
            got: dict[str, int] = {}
            for conn in reader.connections:
                got[conn.topic] = got.get(conn.topic, 0) + conn.msgcount
            n = sum(1 for _ in reader.messages())
    except AnyReaderError as exc:
        raise BagRecoveryError(f'the rebuilt bag does not read back: {exc}') from exc
    if got != counts or n != sum(counts.values()):
        raise BagRecoveryError(f'the rebuilt bag reads back {got}, expected {counts}')


def _swap(status: BagStatus, new_bag: Path, report: RecoveryReport,
          keep_damaged: bool) -> None:
    bag = status.path
    for path in status.storage_files:
        damaged = path.with_name(path.name + DAMAGED_SUFFIX)
        os.replace(path, damaged)
        report.damaged_files.append(damaged)
        for extra in ('-journal', '-wal', '-shm'):
            side = path.with_name(path.name + extra)
            if side.exists():
                os.replace(side, damaged.with_name(damaged.name + extra))
    (bag / 'metadata.yaml').unlink(missing_ok=True)
    for item in sorted(new_bag.iterdir(), key=lambda p: p.name == 'metadata.yaml'):
        if item.name == RECORDING_MARKER:
            continue
        os.replace(item, bag / item.name)       # metadata.yaml last: the bag is complete
    (bag / RECORDING_MARKER).unlink(missing_ok=True)
    if not keep_damaged:
        for damaged in report.damaged_files:
            for side in damaged.parent.glob(damaged.name + '*'):
                side.unlink()
        report.damaged_files = []
