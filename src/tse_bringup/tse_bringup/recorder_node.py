"""Node ``recorder``: records the graph's topics into a rosbag2 bag (MCAP or sqlite3).

Thin ROS adapter around :class:`tse_bringup.bag_writer.BagRecorder`. It discovers topics every
``discovery_period_s`` (new ones are subscribed while running), picks them with
:class:`~tse_bringup.bag_writer.TopicSelection` (default: every topic of the namespace, i.e.
measurements, commands, filtered channels and ``events``, plus ``/diagnostics``,
``/parameter_events`` and ``/rosout``; ``/clock`` only with ``record_clock``), subscribes with
``raw=True`` (the CDR bytes go to the bag as they came: no deserialise/serialise) with a QoS
that matches every publisher, and flushes every ``flush_period_s`` so that ``kill -9`` loses
at most that much (``tse recover`` rebuilds the bag). SIGINT/SIGTERM close the bag properly
and log messages per topic.

Start and stop (``std_srvs/Trigger``, what the operator station calls): ``~/stop`` closes the
bag exactly like a shutdown (takes what DDS delivered, releases the messages waiting for their
clock, closes, logs the summary) and drops the recording subscriptions; ``~/start`` opens a new
bag in ``output_dir`` and records again with fresh discovery and subscriptions. A new bag never
reuses a directory: ``bag_name`` (or the time-stamped default name) gets ``_2``, ``_3``, ...
while taken (only the first bag of an ``autostart`` with an explicit ``bag_name`` insists on
that name: a configuration error, as before). ``autostart`` false starts the node idle, waiting
for ``~/start``. The diagnostics carry ``recording`` (true/false) and ``bag`` (current or last).

Time stamps (parameter ``stamp``) are in ROS time. ``publish`` (default): the message's DDS
source time stamp, i.e. when it was published; under ``use_sim_time`` mapped onto sim time
through the ``/clock`` messages (:class:`~tse_bringup.bag_writer.PublishTimeStamper`), so every
sample of a simulator step carries exactly that step's time even when the recorder takes it
late or a burst of steps arrives at once (at 50x real time 2 ms of recorder lag would be a
whole 0.1 s sample). ``receive``: the node clock when the recorder took the message (what
``ros2 bag record`` does). Before the sim clock starts (stamp 0), the latest message per topic
is held and written with the first positive stamp.

Throughput: the recording subscriptions are not served by the executor (about 50 us per
message in rclpy's Python executors) but by a recording thread that waits on them with its own
wait set and drains each ready subscription with ``take_message`` (about 15 us per message).
The executor thread keeps timers, parameters, diagnostics and the node clock. rclpy's
``EventsExecutor`` was measured as unusable here: on rclpy 7.1.6 it holds the GIL while
spinning and fired no timer.

Lost messages are counted per publisher from the publication sequence numbers
(:class:`~tse_bringup.bag_writer.SequenceTracker`): rclpy Jazzy's message info has no
publisher GID, so a second publisher on a topic is told apart by its own numbering.

A clock that goes back (a restarted simulator starts sim time at 0 again; more than
:data:`CLOCK_BACK_TOLERANCE_S`) is a discontinuity: the recorder keeps the bag and writes an
event record, ``std_msgs/String`` on ``~/clock_discontinuity`` (in the bag only, stamped with
the new sim time, text ``clock went back from <old> s to <new> s``), counts it in the
diagnostics (``clock_jumps_back``, a WARN) and logs it. Why not a new bag: a scenario run, the
operator station and ``tse recover`` all name one bag per recording, and a second bag opened
by a restart in the middle of a run would silently split it; a record inside the bag keeps the
run whole, tells every reader where the second episode starts, and ``tse export`` /
``tse bag-info`` warn about the stamps going backwards (:func:`tse_bringup.bag_reader.
stamp_reversals`). The check needs the clock followed: under ``use_sim_time`` with
``stamp: publish`` (the default) or with ``record_clock``.
"""
from __future__ import annotations

import importlib
import os
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rclpy.callback_groups import CallbackGroup
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy)
from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness, QosReliability,
                                QosTime)
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from std_srvs.srv import Trigger

from tse_bringup.bag_writer import (CLOCK_TYPE, DEFAULT_TOPICS, STORAGES, BagExistsError,
                                    BagRecorder, BagWriteError, BagWriter, PublishTimeStamper,
                                    RecorderStats, TopicSelection, decode_clock,
                                    default_bag_name, encode_string, subscription_qos,
                                    validate_bag_name)
from tse_bringup.base_node import DiagLevel, ParamSpec, TseNode, nice_spec
from tse_bringup.node_main import run_node

__all__ = ['RecorderNode', 'main', 'PARAM_SPECS', 'CLOCK_WAIT_S', 'CLOCK_BACK_TOLERANCE_S',
           'DISCONTINUITY_TOPIC']

_SEQ_UNSUPPORTED = 2**64 - 1
_MAX_BATCH = 500            # messages taken from one subscription before looking at others
_MAX_WAIT_S = 0.1           # the recording thread looks at its stop flag this often
_COALESCE_S = 0.01          # shortest time between two rounds of takes (CPU per message)
CLOCK_WAIT_S = 2.0          # longest wait of a message for the clock to cover it (sim time)
# A clock going back by more than this is a discontinuity. The simulator's clock never goes
# back (a plant reset keeps the published time going, a pause repeats it); half a simulator
# step (0.1 s) tolerates nothing real and ignores rounding of the stamps.
CLOCK_BACK_TOLERANCE_S = 0.05
DISCONTINUITY_TOPIC = '~/clock_discontinuity'
_STOP_TIMEOUT_S = 30.0      # longest wait for the recording thread to close its bag
_MAX_SUFFIX = 1000          # bag_name, bag_name_2, ... bag_name_1000: then give up
_NO_STATS = RecorderStats(messages=0, bytes=0, lost=0, held=0, superseded=0, flushes=0,
                          seconds_since_flush=0.0)
_STAMP_TEXT = {'sim_publish': 'publication time in sim time (mapped onto /clock)',
               'publish': 'publication time in system time',
               'receive': 'reception time in ROS time'}


def _check_output_dir(value: str) -> str | None:
    return None if value.strip() else 'output_dir must not be empty'


PARAM_SPECS = (
    ParamSpec('output_dir', '.', 'directory in which the bag directory is created',
              read_only=True, validator=_check_output_dir),
    ParamSpec('bag_name', '', "bag directory name ('' = tse_YYYYmmdd_HHMMSS)",
              read_only=True, validator=validate_bag_name),
    ParamSpec('storage', 'mcap', 'rosbag2 storage plugin', read_only=True, choices=STORAGES),
    ParamSpec('topics', list(DEFAULT_TOPICS),
              "topic globs to record, relative ones inside the node's namespace, '!' "
              "excludes, the last match decides ('*' = every topic of the namespace)",
              validator=TopicSelection.check_patterns),
    ParamSpec('record_clock', False, 'also record clock topics (/clock)'),
    ParamSpec('discovery_period_s', 1.0, 'period of the search for new topics', 's', 0.1,
              60.0),
    ParamSpec('flush_period_s', 0.25, 'period of the flush to disk: what a kill -9 loses '
              '(plus, under sim time, messages still waiting for their clock: normally a few '
              'ms)', 's', 0.05, 0.5),
    ParamSpec('stamp', 'publish', 'message time stamp: publication time (DDS source time, '
              'mapped onto /clock under use_sim_time) or reception time, in ROS time',
              read_only=True, choices=('publish', 'receive')),
    ParamSpec('fsync', True, 'fsync the bag on every flush (survives a power cut)',
              read_only=True),
    ParamSpec('qos_depth', 5000, 'subscription queue depth (bursts at 50-100x real time)',
              '', 10, 100_000, read_only=True),
    ParamSpec('autostart', True, 'start recording into a new bag when the node starts; false: '
              'the node starts idle and records only after ~/start (~/start and ~/stop open '
              'and close bags at any time)', read_only=True),
    nice_spec('the recording thread'),
)


class _Dormant(CallbackGroup):
    """A callback group the executor never runs: the recording thread serves these."""

    def can_execute(self, entity: Any) -> bool:
        return False

    def beginning_execution(self, entity: Any) -> bool:
        return False

    def ending_execution(self, entity: Any) -> None:
        pass


@dataclass
class _Entry:
    topic: str
    msgtype: str
    subscription: Any
    msg_class: Any
    handle: int | None     # BagRecorder handle; None: followed for time stamps only
    is_clock: bool = False


def _import_msg_class(msgtype: str) -> Any:
    pkg, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def _to_bag_qos(p: Any) -> Qos:
    def t(d: Any) -> QosTime:
        ns = int(d.nanoseconds)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    def enum(cls: Any, value: Any, unknown: Any) -> Any:
        try:
            return cls(int(value))
        except ValueError:
            return unknown

    return Qos(enum(QosHistory, p.history, QosHistory.UNKNOWN), int(p.depth),
               enum(QosReliability, p.reliability, QosReliability.UNKNOWN),
               enum(QosDurability, p.durability, QosDurability.UNKNOWN),
               t(p.deadline), t(p.lifespan),
               enum(QosLiveliness, p.liveliness, QosLiveliness.UNKNOWN),
               t(p.liveliness_lease_duration), bool(p.avoid_ros_namespace_conventions))


def _msg_file(msgtype: str) -> Path | None:
    pkg, kind, name = msgtype.split('/')
    prefixes = [sys.prefix] + [p for p in os.environ.get('AMENT_PREFIX_PATH', '').split(':')
                               if p]
    for prefix in prefixes:
        path = Path(prefix) / 'share' / pkg / kind / f'{name}.msg'
        if path.is_file():
            return path
    return None


class RecorderNode(TseNode):
    """Records topics into a rosbag2 bag; see the module docstring."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('recorder', param_specs=PARAM_SPECS, **kwargs)
        self.apply_nice()        # before the recording thread starts: it inherits the value
        p = self.params
        self._selection = self._make_selection(p)
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._clock_topic = self.resolve_topic_name('/clock')
        self._mode = ('receive' if p['stamp'] == 'receive' else
                      'sim_publish' if self._sim_time else 'publish')
        self._dormant = _Dormant()
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        self._entries: dict[str, _Entry] = {}
        self._entry_list: list[_Entry] = []
        self._wait_set: Any = None
        self._bag_handles: dict[str, int] = {}
        self._skipped: dict[str, str] = {}
        self._error: str | None = None
        self._last_clock_ns: int | None = None
        self.clock_jumps_back = 0
        self._jump_handle: int | None = None
        self._summary_text = ''
        self._summary_logged = False
        self._stop = threading.Event()
        self._rate_ref = (time.monotonic(), 0, 0)
        self._rates = (0.0, 0.0)
        self.stamper: PublishTimeStamper | None = None
        self.recorder: BagRecorder | None = None     # of the current or last bag
        self.bag_path: Path | None = None            # current or last bag
        # start, stop and shutdown one at a time (services on the executor thread, shutdown
        # on the main thread); the recording thread never takes it
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._opened = threading.Event()
        self._open_error: str | None = None
        if p['autostart']:
            with self._lock:
                reason = self._start_locked(exact=bool(p['bag_name']))
            if reason is not None:
                raise ValueError(reason)    # a configuration error: exit code 2
        else:
            self.get_logger().info(f'idle: waiting for ~/start (bags go to '
                                   f'{Path(p["output_dir"]).expanduser()})')
        self._start_srv = self.create_service(Trigger, '~/start', self._on_start)
        self._stop_srv = self.create_service(Trigger, '~/stop', self._on_stop)

    # -- parameters ---------------------------------------------------------------------------
    def _make_selection(self, p: dict[str, Any]) -> TopicSelection:
        return TopicSelection(tuple(p['topics']), self.get_namespace(), p['record_clock'])

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if 'flush_period_s' in changed and self.recorder is not None:
            self.recorder.flush_period_s = changed['flush_period_s']
        if 'topics' in changed or 'record_clock' in changed:
            self._selection = self._make_selection(self.params)

    # -- start and stop -----------------------------------------------------------------------
    def is_recording(self) -> bool:
        """True while a recording thread runs and was not asked to stop."""
        thread = self._thread
        return thread is not None and thread.is_alive() and not self._stop.is_set()

    def _start_locked(self, exact: bool = False) -> str | None:
        """Open a new bag and start its recording thread; return why not, or None.

        Called with ``self._lock`` held and no recording thread (nor its subscriptions) left.
        """
        self._entries, self._entry_list, self._wait_set = {}, [], None
        self._bag_handles, self._skipped = {}, {}
        self._error = None
        self._last_clock_ns, self.clock_jumps_back, self._jump_handle = None, 0, None
        self._summary_text, self._summary_logged = '', False
        self._rate_ref, self._rates = (time.monotonic(), 0, 0), (0.0, 0.0)
        self._stop = threading.Event()
        self._opened = threading.Event()
        self._open_error = None
        # the writer lives in the recording thread (sqlite3 objects are bound to their thread)
        thread = threading.Thread(target=self._run, args=(exact,), name='recorder',
                                  daemon=True)
        thread.start()
        self._opened.wait()
        if self._open_error is not None:
            thread.join()
            return self._open_error
        self._thread = thread
        p = self.params
        self.get_logger().info(
            f'recording to {self.bag_path} ({p["storage"]}), topics {list(p["topics"])}, '
            f'flush every {p["flush_period_s"]} s, stamps: {_STAMP_TEXT[self._mode]}')
        return None

    def _stop_locked(self, timeout_s: float = _STOP_TIMEOUT_S) -> bool:
        """Stop the recording thread (it closes the bag) and destroy its subscriptions.

        Called with ``self._lock`` held; False when the thread did not end within
        ``timeout_s`` (it keeps its subscriptions then: no new recording may start).
        """
        thread = self._thread
        if thread is None:
            return True
        self._stop.set()
        thread.join(timeout_s)
        if thread.is_alive():
            return False
        self._thread = None
        entries = list(self._entries.values())
        self._entries, self._entry_list, self._wait_set = {}, [], None
        for e in entries:
            try:
                self.destroy_subscription(e.subscription)
            except Exception:  # the context may be shut down already: destroy_node cleans up
                pass
        return True

    def _on_start(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        with self._lock:
            if self.is_recording():
                response.success = False
                response.message = f'already recording to {self.bag_path}'
                return response
            if not self._stop_locked():        # a thread that ended by itself: joined at once
                response.success = False
                response.message = (f'the recording thread of {self.bag_path} did not stop '
                                    f'within {_STOP_TIMEOUT_S:g} s')
                return response
            reason = self._start_locked()
            if reason is not None:
                self._error = f'start failed: {reason}'
                self.get_logger().error(f'~/start: cannot start recording: {reason}')
                response.success, response.message = False, f'cannot start recording: {reason}'
            else:
                response.success, response.message = True, f'recording to {self.bag_path}'
        return response

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Any:
        with self._lock:
            thread = self._thread
            if thread is None:
                response.success, response.message = False, 'not recording'
                return response
            ended = None if thread.is_alive() or self._stop.is_set() else (
                self._error or 'the recording thread had ended')
            if not self._stop_locked():
                response.success = False
                response.message = (f'the recording thread of {self.bag_path} did not stop '
                                    f'within {_STOP_TIMEOUT_S:g} s')
            elif ended is not None:
                response.success = False
                response.message = f'not recording: {ended} (last bag {self.bag_path})'
            elif self._error:
                response.success = False
                response.message = f'{self._error}; run `tse recover {self.bag_path}`'
            else:
                response.success = True
                response.message = (self._summary_text or f'closed {self.bag_path}'
                                    ).splitlines()[0]
        return response

    # -- recording thread ---------------------------------------------------------------------
    def _open_bag(self, exact: bool) -> BagWriter:
        """Open a new bag in ``output_dir``: ``bag_name`` or the time-stamped default name,
        with ``_2``, ``_3``, ... appended while taken (``exact``: that name or an error)."""
        p = self.params
        out = Path(p['output_dir']).expanduser()
        base = p['bag_name'] or default_bag_name()
        custom = {'tse.recorder': self.get_fully_qualified_name(),
                  'tse.stamps': _STAMP_TEXT[self._mode]}
        for k in range(1, _MAX_SUFFIX + 1):
            path = out / (base if k == 1 else f'{base}_{k}')
            writer = BagWriter(path, storage=p['storage'], fsync=p['fsync'],
                               typestore=self._typestore, custom_data=custom)
            try:
                return writer.open()
            except BagExistsError:
                if exact:
                    raise
            except OSError as exc:       # e.g. exists() on a directory one may not search
                raise BagWriteError(f'cannot create bag {path}: {exc}') from exc
        raise BagWriteError(f'no free bag directory in {out}: {base} to '
                            f'{base}_{_MAX_SUFFIX} exist')

    def _run(self, exact: bool) -> None:
        try:
            writer = self._open_bag(exact)
            recorder = BagRecorder(writer, flush_period_s=self.params['flush_period_s'])
            self.stamper = (PublishTimeStamper(recorder, max_wait_s=CLOCK_WAIT_S)
                            if self._mode == 'sim_publish' else None)
            self.recorder, self.bag_path = recorder, writer.path
        except Exception as exc:  # whatever keeps the bag from being created
            self._open_error = str(exc)
            return
        finally:
            self._opened.set()
        next_discovery = 0.0
        last_take = 0.0
        try:
            while not self._stop.is_set() and self.context.ok():
                now = time.monotonic()
                if now - last_take < _COALESCE_S:     # let messages gather: fewer, bigger
                    self._stop.wait(_COALESCE_S - (now - last_take))     # takes per topic
                    now = time.monotonic()
                last_take = now
                if now >= next_discovery:
                    self._discover()
                    next_discovery = now + self.params['discovery_period_s']
                timeout = min(_MAX_WAIT_S, next_discovery - now, self.recorder.flush_due(now))
                if self.stamper is not None and self.stamper.pending:
                    timeout = min(timeout, self.stamper.next_deadline() - now)
                self._wait_and_take(max(0.0, timeout))
                self.recorder.maybe_flush()
        except Exception as exc:  # a broken recording must be visible, not silent
            if self.context.ok() and not self._stop.is_set():
                self._error = f'{type(exc).__name__}: {exc}'
                self.get_logger().error(f'recording stopped: {self._error}')
        finally:
            self._finish()

    def _wait_and_take(self, timeout_s: float) -> None:
        entries = self._entry_list
        stamper = self.stamper
        if not entries:
            self._stop.wait(timeout_s)
            if stamper is not None:
                stamper.clock_idle(time.monotonic())
            return
        ws = self._wait_set
        if ws is None:
            ctx = self.context
            with ctx.handle:
                ws = self._wait_set = _rclpy.WaitSet(len(entries), 0, 0, 0, 0, 0, ctx.handle)
        ws.clear_entities()
        for e in entries:
            ws.add_subscription(e.subscription.handle)
        ws.wait(int(timeout_s * 1e9))
        ready = set(ws.get_ready_entities('subscription'))
        if entries[0].is_clock:                 # the clock first, to its last message
            self._drain_clock(entries[0])
        if stamper is not None:
            stamper.clock_idle(time.monotonic())
        for e in entries:
            if not e.is_clock and e.subscription.handle.pointer in ready:
                self._drain(e)

    def _entries_changed(self) -> None:
        self._entry_list = sorted(self._entries.values(), key=lambda e: not e.is_clock)
        self._wait_set = None

    def _drain(self, e: _Entry) -> int:
        """Take the messages waiting on ``e`` (at most a batch) and record them."""
        take = e.subscription.handle.take_message
        record = self.recorder.record
        cls, handle = e.msg_class, e.handle
        stamper, mode = self.stamper, self._mode
        clock = self.get_clock().handle
        now = time.monotonic()
        n = 0
        while n < _MAX_BATCH:
            got = take(cls, True)
            if got is None:
                break
            data, info = got
            n += 1
            seq = info.get('publication_sequence_number')
            if seq in (0, _SEQ_UNSUPPORTED):
                seq = None
            if stamper is not None:
                stamper.submit(handle, data, info.get('source_timestamp') or time.time_ns(),
                               seq, now)
            elif mode == 'publish' and info.get('source_timestamp'):
                record(handle, data, info['source_timestamp'], seq)
            else:
                with clock:
                    stamp = clock.get_now().nanoseconds
                record(handle, data, stamp, seq)
        return n

    def _drain_clock(self, e: _Entry) -> int:
        """Take every waiting clock message: feed the stamper, record it if selected."""
        take = e.subscription.handle.take_message
        stamper, handle = self.stamper, e.handle
        n = 0
        while True:
            got = take(e.msg_class, True)
            if got is None:
                return n
            data, info = got
            n += 1
            sim_ns = decode_clock(data)
            last = self._last_clock_ns
            if last is not None and sim_ns < last - int(CLOCK_BACK_TOLERANCE_S * 1e9):
                self._clock_went_back(last, sim_ns)
            self._last_clock_ns = sim_ns
            self.recorder.clock_seen(sim_ns)
            if stamper is not None:
                stamper.clock(info.get('source_timestamp') or time.time_ns(), sim_ns)
            if handle is not None:
                seq = info.get('publication_sequence_number')
                self.recorder.record(handle, data, sim_ns,
                                     None if seq in (0, _SEQ_UNSUPPORTED) else seq)

    def _clock_went_back(self, old_ns: int, new_ns: int) -> None:
        """Mark a clock discontinuity in the bag and the diagnostics (module docstring)."""
        self.clock_jumps_back += 1
        text = f'clock went back from {old_ns * 1e-9:.3f} s to {new_ns * 1e-9:.3f} s'
        self.get_logger().warn(f'{text}: another episode starts in {self.bag_path} '
                               f'(discontinuity {self.clock_jumps_back})')
        if self._jump_handle is None:
            topic = self.resolve_topic_name(DISCONTINUITY_TOPIC)
            self._jump_handle = self.recorder.add_topic(topic, 'std_msgs/msg/String')
        self.recorder.record(self._jump_handle, encode_string(text), max(new_ns, 1))

    def _finish(self) -> None:
        try:
            for e in self._entry_list:              # what DDS delivered before the stop
                if e.is_clock:
                    self._drain_clock(e)
                else:
                    while self._drain(e) == _MAX_BATCH:
                        pass
        except Exception:  # the context may be shut down already: keep what we have
            pass
        try:
            if self.stamper is not None:
                self.stamper.release(everything=True)
            summary = self.recorder.close()
            self._summary_text = 'closed ' + summary.describe()
            if self.context.ok():       # else rosout is gone: on_shutdown prints it
                self.get_logger().info(self._summary_text)
                self._summary_logged = True
        except Exception as exc:
            self._error = f'closing the bag failed: {exc}'
            self.get_logger().error(f'{self._error}; run `tse recover {self.bag_path}`')

    # -- discovery ----------------------------------------------------------------------------
    def _discover(self) -> None:
        selection = self._selection
        for topic, e in list(self._entries.items()):
            if selection.selects(topic, e.msgtype):
                continue
            if e.is_clock and self.stamper is not None:
                e.handle = None                  # still needed for the time stamps
                continue
            del self._entries[topic]
            self._entries_changed()
            self.destroy_subscription(e.subscription)
            self.get_logger().info(f'stopped recording {topic} (no longer selected)')
        graph = sorted(self.get_topic_names_and_types(),      # the clock first
                       key=lambda tt: tt[0] != self._clock_topic)
        for topic, types in graph:
            entry = self._entries.get(topic)
            if entry is not None:
                if entry.handle is not None:
                    self.recorder.set_publisher_count(entry.handle, self.count_publishers(topic))
                elif selection.selects(topic, entry.msgtype):
                    entry.handle = self._bag_handle(topic, entry.msgtype, [])
                continue
            if topic in self._skipped or not types:
                continue
            record = selection.selects(topic, types[0])
            is_clock = topic == self._clock_topic and types[0] == CLOCK_TYPE
            if not record and not (is_clock and self.stamper is not None):
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue                     # QoS unknown until somebody publishes
            if len(types) > 1:
                self.log_once(f'types {topic}', f'{topic} has several types {types}; '
                              f'recording {types[0]}')
            self._subscribe(topic, types[0], infos, record, is_clock)

    def _bag_handle(self, topic: str, msgtype: str, offered: list[Qos],
                    publishers: int = 1) -> int | None:
        handle = self._bag_handles.get(topic)
        if handle is None:
            reason = self._ensure_type(msgtype)
            if reason:
                self._skip(topic, reason)
                return None
            handle = self.recorder.add_topic(topic, msgtype, offered_qos=offered,
                                             publishers=publishers)
            self._bag_handles[topic] = handle
        return handle

    def _subscribe(self, topic: str, msgtype: str, infos: list[Any], record: bool,
                   is_clock: bool) -> None:
        try:
            cls = _import_msg_class(msgtype)
        except (ImportError, AttributeError, ValueError) as exc:
            self._skip(topic, f'cannot import {msgtype}: {exc}')
            return
        offered = [_to_bag_qos(i.qos_profile) for i in infos]
        handle = None
        if record:
            handle = self._bag_handle(topic, msgtype, offered, len(infos))
            if handle is None and not is_clock:
                return
        rel, dur = subscription_qos(offered)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=self.params['qos_depth'],
            reliability=(ReliabilityPolicy.RELIABLE if rel == QosReliability.RELIABLE
                         else ReliabilityPolicy.BEST_EFFORT),
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if dur == QosDurability.TRANSIENT_LOCAL
                        else DurabilityPolicy.VOLATILE))
        sub = self.create_subscription(cls, topic, _never_called, qos, raw=True,
                                       callback_group=self._dormant)
        self._entries[topic] = _Entry(topic, msgtype, sub, cls, handle, is_clock)
        self._entries_changed()
        what = 'recording' if handle is not None else 'following (time stamps)'
        self.get_logger().info(f'{what} {topic} [{msgtype}] ({rel.name.lower()}, '
                               f'{dur.name.lower()})')

    def _ensure_type(self, msgtype: str) -> str | None:
        if msgtype in self._typestore.fielddefs:
            return None
        path = _msg_file(msgtype)
        if path is None:
            return f'{msgtype} is not in the rosbags typestore and no .msg file was found'
        try:
            self._typestore.register(get_types_from_msg(path.read_text(), msgtype))
            self._typestore.generate_msgdef(msgtype, ros_version=2)
        except Exception as exc:  # rosbags raises several types for unusable definitions
            return f'{msgtype}: definition {path} not usable: {exc}'
        return None

    def _skip(self, topic: str, reason: str) -> None:
        self._skipped[topic] = reason
        self.get_logger().warn(f'not recording {topic}: {reason}')

    # -- diagnostics and shutdown -------------------------------------------------------------
    def diagnostics(self) -> list:
        rec = self.recorder                  # of the current or the last bag
        recording = self.is_recording()
        st = rec.stats() if rec is not None else _NO_STATS
        now = time.monotonic()
        t_ref, n_ref, b_ref = self._rate_ref
        if not recording:
            self._rates = (0.0, 0.0)
        elif now - t_ref >= 0.5:
            self._rates = ((st.messages - n_ref) / (now - t_ref), (st.bytes - b_ref) /
                           (now - t_ref))
            self._rate_ref = (now, st.messages, st.bytes)
        msg_rate, byte_rate = self._rates
        level, problems = DiagLevel.OK, []
        if recording:           # stopped: only an error is a problem
            if st.lost:
                level = DiagLevel.WARN
                problems.append(f'{st.lost} messages lost before reception (sequence gaps)')
            if self._skipped:
                level = DiagLevel.WARN
                problems.append(f'{len(self._skipped)} topics not recordable')
            if self.stamper is not None and self.stamper.uncovered:
                level = DiagLevel.WARN
                problems.append(f'{self.stamper.uncovered} messages stamped without their '
                                'clock (recorder or clock late)')
            if self.clock_jumps_back:
                level = DiagLevel.WARN
                problems.append(f'the clock went back {self.clock_jumps_back} times '
                                f'(episodes interleave in the bag; see {DISCONTINUITY_TOPIC})')
            if self._sim_time and st.held:
                level = DiagLevel.WARN
                problems.append('use_sim_time is set but the clock has not started')
        if self._error:
            level = DiagLevel.ERROR
            problems.insert(0, self._error)
        recorded = sum(1 for e in self._entry_list if e.handle is not None)
        if recording:
            message = f'recording {recorded} topics to {self.bag_path}, {msg_rate:.0f} msg/s'
        elif self.bag_path is None:
            message = 'idle: waiting for ~/start'
        else:
            message = f'stopped; last bag {self.bag_path}'
        if problems:
            message += ': ' + '; '.join(problems)
        values = {
            'recording': 'true' if recording else 'false',
            'bag': self.bag_path or '', 'storage': self.params['storage'],
            'stamps': _STAMP_TEXT[self._mode],
            'topics': recorded, 'messages': st.messages, 'bytes': st.bytes,
            'write_rate_msg_per_s': msg_rate, 'write_rate_bytes_per_s': byte_rate,
            'lost': st.lost, 'held_before_clock': st.held,
            'clock_jumps_back': self.clock_jumps_back,
            'superseded_before_clock': st.superseded,
            'waiting_for_clock': self.stamper.pending if self.stamper is not None else 0,
            'stamped_without_clock': self.stamper.uncovered if self.stamper is not None else 0,
            'flushes': st.flushes, 'seconds_since_flush': st.seconds_since_flush,
            'flush_period_s': (rec.flush_period_s if rec is not None
                               else self.params['flush_period_s']),
        }
        values.update({f'skipped {t}': r for t, r in sorted(self._skipped.items())})
        per_topic: dict[str, Any] = {t: c.messages for t, c in sorted(st.per_topic.items())}
        per_topic.update({f'lost {t}': c.lost for t, c in sorted(st.per_topic.items())
                          if c.lost})
        per_topic.update({f'superseded {t}': c.superseded
                          for t, c in sorted(st.per_topic.items()) if c.superseded})
        return [self.make_status(level, message, values),
                self.make_status(DiagLevel.OK, f'{st.messages} messages on '
                                 f'{len(st.per_topic)} topics', per_topic, component='topics')]

    def stop_recording(self, timeout_s: float = _STOP_TIMEOUT_S) -> str:
        """Stop the recording thread and close the bag; return the last summary text."""
        with self._lock:
            self._stop_locked(timeout_s)
        return self._summary_text

    def on_shutdown(self) -> None:
        """Called by :func:`run_node` on SIGINT/SIGTERM: close the bag, print the summary."""
        text = self.stop_recording()
        if text and not self._summary_logged:
            print(f'[recorder] {text}', file=sys.stderr, flush=True)

    def destroy_node(self) -> None:
        self.stop_recording()
        super().destroy_node()


def _never_called(_msg: Any) -> None:
    raise AssertionError('recording subscriptions are served by the recording thread')


def main(args: list[str] | None = None) -> int:
    """Console script ``recorder_node``."""
    return run_node(RecorderNode, args)


if __name__ == '__main__':
    sys.exit(main())
