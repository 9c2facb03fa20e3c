"""The PLC bridge's device side: an asyncua client with reconnect, screening and guarded writes.

:class:`PlcLink` runs in its own asyncio thread (:class:`~tse_drivers.loop_thread.LoopThread`)
and talks to the PLC through OPC UA:

- measurements: one subscription with a monitored item per tag (data-change trigger
  StatusValueTimestamp, so every fresh sample of the PLC is reported even when its value
  repeats), or polling with one Read of all tags per period when ``acquisition='poll'`` or
  when the server refuses the subscription (automatic fallback);
- every value is screened (:func:`~tse_drivers.sample_screen.screen_value`): status code,
  source timestamp, NaN / inf, plausibility range; rejects are counted by reason;
- commands: one :class:`~tse_drivers.setpoint_channel.SetpointChannel` (guard + read-back
  supervision) per command tag, served every ``command_period_s`` in the I/O thread (so the
  watchdog works whatever the ROS side does): in two-way mode the set-point tag is read,
  published on the command's ``setpoint_topic`` and compared with what the bridge wrote (a
  foreign value is clamped into the guard's bounds at once and ramped back), then the guard's
  output is written when it changed (and re-written every ``command_refresh_s``); in one-way
  mode (the thesis's DAC path) nothing is read back, the guard starts from the measured tag
  and the last value written is published;
- on arrival (``write_on_command``, default): a command the guard accepts also wakes that
  same service at once, between two periodic ones in the same task (never concurrently with
  one), at most once per ``min_command_interval_s`` (faster commands are coalesced: the
  latest wins); so a command reaches the PLC a read-back and a write after it arrived, not at
  the next period.  The guard integrates its rate limit over the time since its previous
  step, whenever that step runs, so serving at arbitrary instants moves the output no faster
  (:class:`~tse_drivers.device_link.DeviceLink` has the wake-up);
- the connection: on loss (socket closed, failed health probe, request error) the session is
  torn down and re-opened after an exponential backoff (:class:`~tse_drivers.backoff.Backoff`);
  the subscription is re-created on the new session and the guards re-synchronised to the
  device's present set-point, so a reconnect never steps the actuator (the loop is
  :class:`~tse_drivers.device_link.DeviceLink`'s).

Accepted samples go to ``on_sample(sample)`` in the I/O thread; the ROS adapter hands them to
its executor through a thread-safe queue.  Nothing here imports rclpy.
"""
from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from datetime import datetime, timezone
from typing import Any, Unpack

from tse_drivers.backoff import Backoff, BackoffSettings
from tse_drivers.bridge_stats import LatencyWindow
from tse_drivers.command_guard import CommandVerdict, GuardState
from tse_drivers.device_link import (
    DeviceLink, LinkOptions, PeriodicSchedule, Sample, run_periodic)
from tse_drivers.interface import DriverConfigError
from tse_drivers.opcua_security import SecuritySettings
from tse_drivers.sample_screen import ScreenSettings, screen_value
from tse_drivers.setpoint_channel import SetpointChannel
from tse_drivers.tag_table import CommandTag, TagTable

__all__ = ['PlcLinkSettings', 'PlcLink', 'variant_type_name', 'posix_time']


@dataclass(frozen=True)
class PlcLinkSettings:
    """Connection, acquisition and command settings of the PLC link.

    Parameters
    ----------
    url : str
        Endpoint, ``opc.tcp://host:port/path``.
    acquisition : {'subscription', 'poll'}
        Monitored items or cyclic reads.
    publishing_interval_ms, sampling_interval_ms : float
        Subscription parameters, ms (10 Hz data: 100 ms).
    poll_period_s : float
        Period of the cyclic read, s.
    request_timeout_s : float
        Timeout of every OPC UA request, s.
    connect_timeout_s : float
        Timeout of the whole connect sequence, s.
    health_check_s : float
        Period of the client's server-state probe, s (detects a silent server).
    command_period_s : float
        Period of the guard step and command write, s.
    command_refresh_s : float
        An unchanged command is written again after this long, s.
    write_on_command : bool
        Serve an accepted command at once (read-back, then the guarded write) instead of at
        the next command period only.
    min_command_interval_s : float
        Shortest time between two on-arrival services, s (> 0); faster commands are
        coalesced (the latest wins).
    one_way : bool
        DAC-like command path: no read-back, the guard starts from the measured tag.
    remote : bool
        Start in remote mode (commands written) or local mode (device tracked).
    screen : ScreenSettings
        Acceptance rules of values.
    backoff : BackoffSettings
        Reconnect schedule.
    security : SecuritySettings
        Policy, mode, certificates, login.
    """

    url: str
    acquisition: str = 'subscription'
    publishing_interval_ms: float = 100.0
    sampling_interval_ms: float = 100.0
    poll_period_s: float = 0.1
    request_timeout_s: float = 2.0
    connect_timeout_s: float = 5.0
    health_check_s: float = 1.0
    command_period_s: float = 0.1
    command_refresh_s: float = 1.0
    write_on_command: bool = True
    min_command_interval_s: float = 0.02
    one_way: bool = False
    remote: bool = True
    screen: ScreenSettings = field(default_factory=ScreenSettings)
    backoff: BackoffSettings = field(default_factory=BackoffSettings)
    security: SecuritySettings = field(default_factory=SecuritySettings)

    def __post_init__(self) -> None:
        if not self.url.startswith('opc.tcp://'):
            raise DriverConfigError(f'url must start with opc.tcp://, got {self.url!r}')
        if self.acquisition not in ('subscription', 'poll'):
            raise DriverConfigError(
                f"acquisition must be 'subscription' or 'poll', got {self.acquisition!r}")
        for name in ('publishing_interval_ms', 'sampling_interval_ms', 'poll_period_s',
                     'request_timeout_s', 'connect_timeout_s', 'health_check_s',
                     'command_period_s', 'command_refresh_s', 'min_command_interval_s'):
            v = getattr(self, name)
            if not v > 0.0:
                raise DriverConfigError(f'{name} must be > 0, got {v}')


def posix_time(ts: datetime | None) -> float | None:
    """POSIX seconds of an OPC UA timestamp (asyncua gives aware or naive-UTC datetimes)."""
    if ts is None:
        return None
    if ts.tzinfo is None:
        ts = ts.replace(tzinfo=timezone.utc)
    if ts.year < 1602 or ts.year >= 9999:  # OPC UA 'null' DateTime
        return None
    return ts.timestamp()


def variant_type_name(data_type: str) -> Any:
    """The asyncua ``VariantType`` of a tag data type name."""
    from asyncua import ua
    return getattr(ua.VariantType, data_type)


class _CommandChannel(SetpointChannel):
    """The set-point channel of one command tag (guarded by the link's lock)."""

    def __init__(self, tag: CommandTag, remote: bool, one_way: bool) -> None:
        super().__init__(tag.topic, tag.guard, tag.readback_tolerance, tag.unit,
                         f'set-point tag {tag.node_id}', remote=remote,
                         setpoint_topic=tag.setpoint_topic, two_way=not one_way)
        self.tag = tag


class PlcLink(DeviceLink):
    """Device side of the PLC bridge (see the module docstring).

    Parameters
    ----------
    table : TagTable
        Tags and commands.
    settings : PlcLinkSettings
        Connection settings.
    on_sample : callable
        ``on_sample(Sample)``, called in the I/O thread for every accepted value.
    on_log : callable, optional
        ``on_log(level, message)`` with level 'info' | 'warn' | 'error', I/O thread.
    rng : numpy.random.Generator, optional
        Jitter of the reconnect backoff (default seeded with 0).
    on_setpoint : callable, optional
        ``on_setpoint(Sample)``, I/O thread: each command's set-point as read back at every
        command cycle (one-way: the last value written), topic = its ``setpoint_topic``.
    """

    settings: PlcLinkSettings
    library_logger = 'asyncua'

    def __init__(self, table: TagTable, settings: PlcLinkSettings,
                 on_sample: Callable[[Sample], None], **options: Unpack[LinkOptions]) -> None:
        super().__init__(
            settings, on_sample,
            stale_timeouts={t.topic: t.stale_timeout_s for t in table.tags},
            counter_names=('samples', 'reconnect_attempts', 'writes', 'write_errors',
                           'readback_mismatches', 'readback_errors', 'subscription_fallbacks'),
            thread_name='plc_link', **options)
        self.table = table
        self.transport_latency = LatencyWindow()
        self._last_source: dict[str, float] = {}
        self._commands = {c.topic: _CommandChannel(c, settings.remote, settings.one_way)
                          for c in table.commands}
        self._mode = 'none'
        self._handles: dict[int, str] = {}

    # -- life cycle ----------------------------------------------------------------------
    def start(self) -> None:
        """Log the security warnings, then start the I/O thread and the connection loop."""
        for w in self.settings.security.warnings():
            self._on_log('warn', w)
        super().start()

    # -- ROS-side API (any thread) -------------------------------------------------------
    def command(self, topic: str, value: float) -> CommandVerdict:
        """Offer a command for ``topic``; the I/O thread writes it through the guard (at once
        with ``write_on_command``, else at the next command period)."""
        with self._lock:
            ch = self._commands.get(topic)
            if ch is None:
                return CommandVerdict(False, None, f'no command tag for {topic}')
            verdict = ch.guard.command(value, time.monotonic())
            wake = verdict.accepted and self._wake_needed()
        if wake:
            self._wake_for_command()
        return verdict

    def set_remote(self, remote: bool) -> None:
        """Switch every command between remote and local mode (bumpless)."""
        with self._lock:
            for ch in self._commands.values():
                ch.guard.set_remote(remote, time.monotonic())
                if not remote:
                    ch.resync()

    def snapshot(self) -> dict[str, Any]:
        """State for the diagnostics: connection, channels, counters, commands."""
        now = time.monotonic()
        with self._lock:
            channels = self._channels_snapshot(now)
            commands = {topic: ch.snapshot(now) for topic, ch in self._commands.items()}
            mode = self._mode
        return {'connection': self.history.snapshot(now), 'acquisition': mode,
                'channels': channels, 'commands': commands,
                'counters': self.counters.snapshot(),
                'transport_latency_p99_ms': self.transport_latency.percentile_ms(99.0)}

    # -- I/O thread ------------------------------------------------------------------------
    def _label(self) -> str:
        return f'PLC {self.settings.url}'

    def _setpoint_channels(self) -> Iterable[SetpointChannel]:
        return self._commands.values()

    def _error_text(self, exc: Exception) -> str:
        # asyncua raises some errors without a message: no dangling ': ' then.
        return super()._error_text(exc).strip(': ')

    def _session_ended(self) -> None:
        with self._lock:
            self._mode = 'none'
        super()._session_ended()

    async def _session(self, backoff: Backoff) -> None:
        from asyncua import Client

        s = self.settings
        client = Client(s.url, timeout=s.request_timeout_s, watchdog_intervall=s.health_check_s)
        client.session_timeout = 30_000  # ms: a dead bridge's session is freed soon
        lost = asyncio.Event()
        lost_reason: list[str] = []

        async def _on_lost(exc: Exception) -> None:
            lost_reason.append(f'{type(exc).__name__}: {exc}')
            lost.set()

        client.connection_lost_callback = _on_lost
        await s.security.apply(client)
        tasks: list[asyncio.Task] = []
        try:
            await asyncio.wait_for(client.connect(), timeout=s.connect_timeout_s)
            await self._check_namespace(client)
            nodes = {t.topic: client.get_node(str(t.node_id)) for t in self.table.tags}
            self._session_started()
            acquire = await self._start_acquisition(client, nodes)
            tasks = [asyncio.create_task(acquire, name='plc_acquire'),
                     asyncio.create_task(self._command_loop(client), name='plc_commands'),
                     asyncio.create_task(lost.wait(), name='plc_lost'),
                     asyncio.create_task(self._stop_event.wait(), name='plc_stop')]
            self.history.set_state('connected', time.monotonic())
            backoff.reset()
            self._log('info', f'{self._label()}: connected ({self._mode}, security '
                              f'{s.security.policy}/{s.security.mode})')
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in done:
                if t.get_name() in ('plc_acquire', 'plc_commands') and t.exception():
                    raise t.exception()  # type: ignore[misc]
            if lost.is_set():
                raise ConnectionError(lost_reason[0] if lost_reason else 'connection lost')
        finally:
            for t in tasks:
                t.cancel()
            if tasks:
                await asyncio.gather(*tasks, return_exceptions=True)
            try:
                await asyncio.wait_for(client.disconnect(), timeout=1.0)
            except Exception:  # the server may be gone: drop the socket regardless
                try:
                    client.disconnect_socket()
                except Exception:
                    pass

    async def _check_namespace(self, client: Any) -> None:
        uri = self.table.namespace_uri
        if not uri:
            return
        ns_array = await client.get_namespace_array()
        used = sorted({t.node_id.namespace for t in (*self.table.tags, *self.table.commands)
                       if t.node_id.namespace > 1})
        for idx in used:
            if idx >= len(ns_array) or ns_array[idx] != uri:
                have = ns_array[idx] if idx < len(ns_array) else 'nothing'
                raise DriverConfigError(
                    f'namespace index {idx} of the tag table is {have!r} on the server, '
                    f'expected {uri!r}')

    # -- acquisition -----------------------------------------------------------------------
    async def _start_acquisition(self, client: Any, nodes: dict[str, Any]) -> Any:
        if self.settings.acquisition == 'subscription':
            try:
                sub = await self._subscribe(client, nodes)
            except (ConnectionError, OSError, asyncio.TimeoutError):
                raise
            except Exception as exc:  # the server refuses subscriptions: poll instead
                self.counters.incr('subscription_fallbacks')
                self._log('warn', f'PLC subscription refused ({exc}); falling back to polling')
                with self._lock:
                    self._mode = 'poll (fallback)'
                return self._poll_loop(client, nodes)
            with self._lock:
                self._mode = 'subscription'
            return self._consume(sub)
        with self._lock:
            self._mode = 'poll'
        return self._poll_loop(client, nodes)

    async def _subscribe(self, client: Any, nodes: dict[str, Any]) -> Any:
        from asyncua import ua

        s = self.settings
        sub = await client.create_subscription(s.publishing_interval_ms, handler=None,
                                               queue_maxsize=10_000)
        flt = ua.DataChangeFilter(Trigger=ua.DataChangeTrigger.StatusValueTimestamp)
        mirs = []
        self._handles = {}
        for i, (topic, node) in enumerate(nodes.items()):
            handle = 1000 + i
            self._handles[handle] = topic
            rv = ua.ReadValueId(NodeId=node.nodeid, AttributeId=ua.AttributeIds.Value)
            mp = ua.MonitoringParameters(ClientHandle=handle,
                                         SamplingInterval=s.sampling_interval_ms,
                                         Filter=flt, QueueSize=10, DiscardOldest=True)
            mirs.append(ua.MonitoredItemCreateRequest(
                ItemToMonitor=rv, MonitoringMode=ua.MonitoringMode.Reporting,
                RequestedParameters=mp))
        results = await sub.create_monitored_items(mirs)
        bad = [f'{self._handles[1000 + i]}: {r}' for i, r in enumerate(results)
               if isinstance(r, ua.StatusCode)]
        if bad:
            raise ua.UaError(f'monitored items refused: {bad}')
        return sub

    async def _consume(self, sub: Any) -> None:
        from asyncua.common.subscription import DataChangeEvent, StatusChangeEvent

        async for ev in sub:
            if isinstance(ev, DataChangeEvent):
                item = ev.data.monitored_item
                topic = self._handles.get(item.ClientHandle)
                if topic is not None:
                    self._ingest(topic, item.Value)
            elif isinstance(ev, StatusChangeEvent):
                raise ConnectionError(f'subscription status change {ev.notification.Status}')
        raise ConnectionError('subscription closed')

    async def _poll_loop(self, client: Any, nodes: dict[str, Any]) -> None:
        from asyncua import ua

        params = ua.ReadParameters(TimestampsToReturn=ua.TimestampsToReturn.Both)
        topics = list(nodes)
        params.NodesToRead = [ua.ReadValueId(NodeId=nodes[t].nodeid,
                                             AttributeId=ua.AttributeIds.Value) for t in topics]

        async def read_all() -> None:
            results = await client.uaclient.read(params)
            for topic, dv in zip(topics, results):
                self._ingest(topic, dv)

        await run_periodic(self.settings.poll_period_s, read_all)

    def _ingest(self, topic: str, dv: Any) -> None:
        tag = self.table.tag(topic)
        wall = time.time()
        mono = time.monotonic()
        raw = None if dv.Value is None else dv.Value.Value
        code = 0 if dv.StatusCode is None else int(dv.StatusCode.value)
        src = posix_time(dv.SourceTimestamp)
        with self._lock:
            last = self._last_source.get(topic)
        value, stamp, reason = screen_value(raw, code, src, wall, last, tag.scale, tag.valid,
                                            self.settings.screen)
        if reason is not None:
            self.counters.incr(f'dropped_{reason}')
            return
        with self._lock:
            self._last_source[topic] = stamp
        self.transport_latency.add(wall - stamp)
        self._accept(Sample(topic, value, stamp, wall, mono))

    # -- commands ----------------------------------------------------------------------------
    async def _command_loop(self, client: Any) -> None:
        """Every channel every ``command_period_s``, and on a command's arrival in between."""
        async def serve_all() -> None:
            self._take_command_wake()
            for ch in self._commands.values():
                await self._service_command(client, ch)

        schedule = PeriodicSchedule(self.settings.command_period_s)
        while True:
            await serve_all()
            t_due = time.monotonic() + schedule.next_delay()
            while await self._wait_command_wake(t_due - time.monotonic()):
                await serve_all()

    async def _read_eng(self, client: Any, node_id: str, scale: Any
                        ) -> tuple[float, float | None] | None:
        """Engineering value and source timestamp (POSIX s) of a tag; None: unreadable."""
        dv = await client.get_node(node_id).read_data_value(raise_on_bad_status=False)
        if dv.StatusCode is not None and not dv.StatusCode.is_good():
            return None
        raw = None if dv.Value is None else dv.Value.Value
        if isinstance(raw, bool) or not isinstance(raw, (int, float)):
            return None
        value = scale.to_engineering(raw)
        if not math.isfinite(value):
            return None
        return value, posix_time(dv.SourceTimestamp)

    def _publish_setpoint(self, ch: _CommandChannel, value: float,
                          source_time: float | None) -> None:
        if self._on_setpoint is None or not ch.setpoint_topic:
            return
        wall = time.time()
        self._on_setpoint(Sample(ch.setpoint_topic, value, source_time or wall, wall,
                               time.monotonic()))

    async def _observe_setpoint(self, client: Any, ch: _CommandChannel) -> None:
        """Two-way: read the set-point tag, publish it, hand it to the channel."""
        tag = ch.tag
        got = await self._read_eng(client, str(tag.node_id), tag.scale)
        if got is None:
            self.counters.incr('readback_errors')
            return
        value, src = got
        self._publish_setpoint(ch, value, src)
        with self._lock:
            logs = ch.observe(value, time.monotonic())
            if ch.mismatch:
                self.counters.incr('readback_mismatches')
        self._emit(logs)

    async def _follow_measured(self, client: Any, ch: _CommandChannel) -> None:
        """One-way: (re)start the guard from the measured tag when it has to (no read-back)."""
        tag = ch.tag
        with self._lock:
            due = (ch.needs_sync or not ch.guard.remote
                   or ch.guard.state is GuardState.OUT_OF_BOUNDS)
        if not due:
            return
        if tag.measured_topic is None:
            raise DriverConfigError(
                f'{tag.topic}: one-way mode needs measured_topic in the tag table')
        mtag = self.table.tag(tag.measured_topic)
        got = await self._read_eng(client, str(mtag.node_id), mtag.scale)
        if got is None:
            return
        with self._lock:
            logs = ch.take_over(got[0], time.monotonic(), f'measured tag {mtag.node_id}')
        self._emit(logs)

    async def _service_command(self, client: Any, ch: _CommandChannel) -> None:
        from asyncua import ua

        if self.settings.one_way:
            await self._follow_measured(client, ch)
        else:
            await self._observe_setpoint(client, ch)
        now = time.monotonic()
        with self._lock:
            y = ch.next_output(now, self.settings.command_refresh_s)
            last = ch.last_written
        if y is None:
            if self.settings.one_way and last is not None:
                self._publish_setpoint(ch, last, None)
            return
        tag = ch.tag
        raw = tag.raw_for(y)
        dv = ua.DataValue(ua.Variant(raw, variant_type_name(tag.data_type)))
        try:
            await client.get_node(str(tag.node_id)).write_value(dv)
        except ua.UaStatusCodeError as exc:
            self.counters.incr('write_errors')
            self._log('error', f'{tag.topic}: write of {y:g} refused: {exc}')
            return
        self.counters.incr('writes')
        with self._lock:
            logs = ch.written(y, now)
        self._emit(logs)
        if self.settings.one_way:
            self._publish_setpoint(ch, y, None)
