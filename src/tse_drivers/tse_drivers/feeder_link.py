"""The feeder bridge's device side: a pymodbus client polling the feeder and writing set-points.

:class:`FeederLink` runs in its own asyncio thread.  Every ``poll_period_s`` it reads the
register map in the fewest requests (:meth:`RegisterMap.read_blocks`), screens the values
(NaN, inf, plausibility range), publishes the topic fields and the set-point register (on the
command's ``setpoint_topic``), hands the set-point to the feed-rate
:class:`~tse_drivers.setpoint_channel.SetpointChannel` (take-over, foreign values: clamped
into the guard's bounds at once and ramped back) and writes the guard's output when it is
due, in the same cycle.

On arrival (``write_on_command``, default): a command the guard accepts also wakes a command
service between two polls, in the same task as the poll cycle (so only one request is on the
line at a time: one RTU master, and ``_transact``'s spacing holds for every request): it
reads just the set-point register(s) (read-back and foreign-value detection, as the cycle
does; nothing is written when that read fails), then writes the guard's output when due.  At
most one such service per ``min_command_interval_s``; commands arriving faster are coalesced
(the latest wins).  A command made from cycle i's value thus reaches the feeder two
transactions after it arrived, not with cycle i+1.

Transactions are spaced by at least ``request_spacing_s`` (and, on RTU, by the 3.5-character
silent interval of the line, :class:`~tse_drivers.rtu_timing.SerialLine`), time out after
``timeout_s`` (which must cover the frames on the wire at the configured baud rate) and are
retried ``retries`` times.  Failures are counted by kind: ``timeouts``, ``crc_errors`` (a
complete RTU response with a wrong CRC, seen through pymodbus's packet trace),
``exception_<code>`` (Modbus exception responses; codes 1-3 are configuration errors and not
retried), ``failed_transactions``.  After ``reconnect_after_failures`` failed transactions in a
row, or when the transport drops, the connection is closed and re-opened after a backoff
(:class:`~tse_drivers.device_link.DeviceLink`).
"""
from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Unpack

from tse_drivers.backoff import Backoff, BackoffSettings
from tse_drivers.bridge_stats import LatencyWindow
from tse_drivers.command_guard import CommandVerdict
from tse_drivers.device_link import DeviceLink, LinkOptions, PeriodicSchedule, Sample
from tse_drivers.interface import DeviceIOError, DriverConfigError
from tse_drivers.registers import RegisterMap
from tse_drivers.rtu_timing import (
    SerialLine, read_request_bytes, read_response_bytes, rtu_frame_status, write_request_bytes,
    write_response_bytes)
from tse_drivers.scaling import check_value
from tse_drivers.setpoint_channel import LogLine, SetpointChannel

__all__ = ['FeederLinkSettings', 'FeederLink', 'PERMANENT_EXCEPTIONS']

#: Modbus exception codes that retrying cannot cure (illegal function, address, value).
PERMANENT_EXCEPTIONS = frozenset({1, 2, 3})

#: An unchanged set-point is written again after this long, s.
_REFRESH_S = 1.0


@dataclass(frozen=True)
class FeederLinkSettings:
    """Transport, timing and retry settings of the feeder link.

    Parameters
    ----------
    transport : {'tcp', 'rtu'}
        Modbus TCP or Modbus RTU over a serial port.
    host, port : str, int
        TCP server.
    serial_port : str
        Serial device (RTU).
    line : SerialLine
        Baud rate and character format (RTU).
    poll_period_s : float
        Period of the read cycle, s (10 Hz: 0.1).
    timeout_s : float
        Response timeout of one attempt, s.
    retries : int
        Extra attempts after a failed one (>= 0).
    request_spacing_s : float
        Shortest idle time between two transactions, s (>= 0; raised to t3.5 on RTU).
    turnaround_s : float
        Time the device may take to answer, s; ``timeout_s`` must cover the frames plus it.
    reconnect_after_failures : int
        Failed transactions in a row that close and re-open the connection (>= 1).
    remote : bool
        Start in remote mode (set-point written) or local mode (set-point tracked).
    write_on_command : bool
        Serve an accepted command at once (read of the set-point register(s), then the
        guarded write) instead of in the next poll cycle only.
    min_command_interval_s : float
        Shortest time between two on-arrival services, s (> 0); faster commands are
        coalesced (the latest wins).
    backoff : BackoffSettings
        Reconnect schedule.
    """

    transport: str = 'tcp'
    host: str = '127.0.0.1'
    port: int = 502
    serial_port: str = ''
    line: SerialLine = field(default_factory=SerialLine)
    poll_period_s: float = 0.1
    timeout_s: float = 0.25
    retries: int = 2
    request_spacing_s: float = 0.0
    turnaround_s: float = 0.02
    reconnect_after_failures: int = 5
    remote: bool = True
    write_on_command: bool = True
    min_command_interval_s: float = 0.02
    backoff: BackoffSettings = field(default_factory=BackoffSettings)

    def __post_init__(self) -> None:
        if self.transport not in ('tcp', 'rtu'):
            raise DriverConfigError(f"transport must be 'tcp' or 'rtu', got {self.transport!r}")
        if self.transport == 'rtu' and not self.serial_port:
            raise DriverConfigError('transport rtu needs serial_port')
        if self.transport == 'tcp' and not 1 <= self.port <= 65535:
            raise DriverConfigError(f'port must be in 1..65535, got {self.port}')
        for name in ('poll_period_s', 'timeout_s', 'min_command_interval_s'):
            if not getattr(self, name) > 0.0:
                raise DriverConfigError(f'{name} must be > 0, got {getattr(self, name)}')
        for name in ('request_spacing_s', 'turnaround_s'):
            if not getattr(self, name) >= 0.0:
                raise DriverConfigError(f'{name} must be >= 0, got {getattr(self, name)}')
        if self.retries < 0:
            raise DriverConfigError(f'retries must be >= 0, got {self.retries}')
        if self.reconnect_after_failures < 1:
            raise DriverConfigError('reconnect_after_failures must be >= 1')

    @property
    def spacing_s(self) -> float:
        """Idle time enforced between transactions, s."""
        if self.transport == 'rtu':
            return max(self.request_spacing_s, self.line.t3_5_s)
        return self.request_spacing_s


class _Failed(Exception):
    """One attempt failed (counted already)."""


class FeederLink(DeviceLink):
    """Device side of the feeder bridge (see the module docstring).

    Parameters
    ----------
    rmap : RegisterMap
        Fields and the command.
    settings : FeederLinkSettings
        Transport and timing.
    on_sample : callable
        ``on_sample(Sample)`` in the I/O thread (source time = arrival time).
    on_log : callable, optional
        ``on_log(level, message)``.
    rng : numpy.random.Generator, optional
        Jitter of the reconnect backoff.
    on_setpoint : callable, optional
        ``on_setpoint(Sample)`` in the I/O thread with the set-point register as read at
        every poll (topic: the command's ``setpoint_topic``; plausible values only).
    """

    settings: FeederLinkSettings
    library_logger = 'pymodbus'

    def __init__(self, rmap: RegisterMap, settings: FeederLinkSettings,
                 on_sample: Callable[[Sample], None], **options: Unpack[LinkOptions]) -> None:
        self.rmap = rmap
        self.blocks = rmap.read_blocks()
        if settings.transport == 'rtu':
            self._check_rtu_timeout(settings)
        super().__init__(
            settings, on_sample,
            stale_timeouts={f.topic: rmap.stale_timeout_s for f in rmap.topic_fields},
            counter_names=('cycles', 'samples', 'transactions', 'retries', 'timeouts',
                           'crc_errors', 'failed_transactions', 'writes',
                           'readback_mismatches', 'reconnect_attempts'),
            thread_name='feeder_link', **options)
        self.cycle_latency = LatencyWindow()
        self._bits: dict[str, dict[str, bool]] = {}
        self._extra: dict[str, float] = {}
        cmd = rmap.command
        self._channel = None if cmd is None else SetpointChannel(
            cmd.topic, cmd.guard, cmd.readback_tolerance, cmd.field.unit,
            f'set-point register {cmd.field.address} ({cmd.field.name})',
            remote=settings.remote, setpoint_topic=cmd.setpoint_topic)
        self._consecutive_failures = 0
        self._t_last_end = 0.0
        self._expect_len = 0
        self._crc_seen = False
        self._last_error = ''

    def _check_rtu_timeout(self, s: FeederLinkSettings) -> None:
        line = s.line
        need = max(line.min_timeout_s(read_request_bytes(), read_response_bytes(b.count),
                                      s.turnaround_s) for b in self.blocks)
        if self.rmap.command is not None:
            n = self.rmap.command.field.count
            need = max(need, line.min_timeout_s(write_request_bytes(n), write_response_bytes(),
                                                s.turnaround_s))
        if s.timeout_s < need:
            raise DriverConfigError(
                f'timeout_s {s.timeout_s} is shorter than the {need * 1e3:.1f} ms the frames '
                f'need at {line.baudrate} baud (plus {s.turnaround_s * 1e3:.0f} ms turnaround)')

    # -- ROS-side API ----------------------------------------------------------------------
    def command(self, topic: str, value: float) -> CommandVerdict:
        with self._lock:
            if self._channel is None or self.rmap.command.topic != topic:
                return CommandVerdict(False, None, f'no command for {topic}')
            verdict = self._channel.guard.command(value, time.monotonic())
            wake = verdict.accepted and self._wake_needed()
        if wake:
            self._wake_for_command()
        return verdict

    def set_remote(self, remote: bool) -> None:
        with self._lock:
            if self._channel is not None:
                self._channel.guard.set_remote(remote, time.monotonic())

    def snapshot(self) -> dict[str, Any]:
        now = time.monotonic()
        with self._lock:
            channels = self._channels_snapshot(now)
            command = {} if self._channel is None else self._channel.snapshot(now)
            bits = {k: dict(v) for k, v in self._bits.items()}
            extra = dict(self._extra)
        return {'connection': self.history.snapshot(now), 'channels': channels,
                'command': command, 'bits': bits, 'fields': extra,
                'counters': self.counters.snapshot(),
                'cycle_p99_ms': self.cycle_latency.percentile_ms(99.0)}

    # -- I/O thread ------------------------------------------------------------------------
    def _where(self) -> str:
        s = self.settings
        return (f'{s.host}:{s.port}' if s.transport == 'tcp'
                else f'{s.serial_port} @ {s.line.baudrate} baud')

    def _label(self) -> str:
        return f'feeder {self._where()}'

    def _setpoint_channels(self) -> Iterable[SetpointChannel]:
        return () if self._channel is None else (self._channel,)

    def _make_client(self) -> Any:
        from pymodbus.client import AsyncModbusSerialClient, AsyncModbusTcpClient
        s = self.settings
        common = dict(timeout=s.timeout_s, retries=0, reconnect_delay=0,
                      trace_packet=self._trace_packet)
        if s.transport == 'tcp':
            return AsyncModbusTcpClient(s.host, port=s.port, **common)
        return AsyncModbusSerialClient(
            s.serial_port, baudrate=s.line.baudrate, bytesize=s.line.bytesize,
            parity=s.line.parity, stopbits=s.line.stopbits, **common)

    async def _session(self, backoff: Backoff) -> None:
        s = self.settings
        client = self._make_client()
        try:
            ok = await asyncio.wait_for(client.connect(), timeout=max(2.0, s.timeout_s * 4))
            if not ok:
                raise ConnectionError(f'cannot open {self._where()}')
            client.set_max_no_responses(1_000_000)  # the link decides when to reconnect
            self._session_started()
            self._consecutive_failures = 0
            first = True
            schedule = PeriodicSchedule(s.poll_period_s)
            while not self._stop_event.is_set():
                t0 = time.monotonic()
                await self._cycle(client)
                if first:
                    # Connected means the device answered, not only that a socket opened.
                    self.history.set_state('connected', time.monotonic())
                    backoff.reset()
                    self._log('info', f'{self._label()}: connected')
                    first = False
                self.cycle_latency.add(time.monotonic() - t0)
                t_due = time.monotonic() + schedule.next_delay()
                while await self._wait_command_wake(t_due - time.monotonic()):
                    await self._serve_on_arrival(client)
        finally:
            client.close()

    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        if not sending and self.settings.transport == 'rtu' and self._expect_len:
            if rtu_frame_status(bytes(data), self._expect_len) == 'crc_error':
                self._crc_seen = True
        return data

    async def _transact(self, what: str, call: Callable[[], Any], expect_len: int) -> Any:
        """Run one request with spacing, timeout classification and retries."""
        from pymodbus.exceptions import ConnectionException, ModbusIOException

        s = self.settings
        for attempt in range(s.retries + 1):
            if attempt:
                self.counters.incr('retries')
            wait = self._t_last_end + s.spacing_s - time.monotonic()
            if wait > 0.0:
                await asyncio.sleep(wait)
            self._expect_len = expect_len
            self._crc_seen = False
            self.counters.incr('transactions')
            try:
                rr = await call()
            except ConnectionException as exc:
                raise ConnectionError(str(exc)) from exc
            except (ModbusIOException, asyncio.TimeoutError):
                self.counters.incr('crc_errors' if self._crc_seen else 'timeouts')
                continue
            finally:
                self._t_last_end = time.monotonic()
                self._expect_len = 0
            if rr.isError():
                code = int(getattr(rr, 'exception_code', 0))
                self.counters.incr(f'exception_{code}')
                if code in PERMANENT_EXCEPTIONS:
                    self._consecutive_failures += 1
                    raise DeviceIOError(f'{what}: Modbus exception {code} (not retried)')
                continue
            self._consecutive_failures = 0
            return rr
        self.counters.incr('failed_transactions')
        self._consecutive_failures += 1
        if self._consecutive_failures >= s.reconnect_after_failures:
            raise ConnectionError(
                f'{self._consecutive_failures} failed transactions in a row ({what})')
        raise DeviceIOError(f'{what}: no valid response after {s.retries + 1} attempt(s)')

    async def _cycle(self, client: Any) -> None:
        dev = self.rmap.device_id
        values: dict[str, Any] = {}
        ok = True
        for block in self.blocks:
            fn = (client.read_holding_registers if block.table == 'holding'
                  else client.read_input_registers)
            try:
                rr = await self._transact(
                    f'read {block.table} {block.address}+{block.count}',
                    lambda fn=fn, block=block: fn(block.address, count=block.count,
                                                  device_id=dev),
                    read_response_bytes(block.count))
            except DeviceIOError as exc:
                ok = False
                self._log_once_error(str(exc))
                continue
            if len(rr.registers) != block.count:
                self.counters.incr('short_responses')
                ok = False
                continue
            values.update(block.decode(rr.registers))
        self.counters.incr('cycles')
        if ok:
            self._last_error = ''
        wall, mono = time.time(), time.monotonic()
        self._ingest(values, wall, mono)
        await self._service_command(client, values)

    def _log_once_error(self, msg: str) -> None:
        if msg != self._last_error:
            self._last_error = msg
            self._log('warn', f'{self._label()}: {msg}')

    def _ingest(self, values: dict[str, Any], wall: float, mono: float) -> None:
        for f in self.rmap.fields:
            if f.name not in values:
                continue
            v = values[f.name]
            if f.kind == 'bits16':
                with self._lock:
                    self._bits[f.name] = v
                continue
            value, reason = check_value(v, f.valid)
            if reason is not None:
                self.counters.incr(f'dropped_{reason}')
                continue
            if f.topic:
                self._accept(Sample(f.topic, value, wall, wall, mono))
            else:
                with self._lock:
                    self._extra[f.name] = value

    async def _serve_on_arrival(self, client: Any) -> None:
        """A command arrived: read the set-point register(s), then the cycle's own service."""
        self._take_command_wake()  # a failed read leaves it to the next cycle
        cmd = self.rmap.command
        if cmd is None:
            return
        f = cmd.field
        fn = (client.read_holding_registers if f.table == 'holding'
              else client.read_input_registers)
        try:
            rr = await self._transact(
                f'read {f.name}',
                lambda: fn(f.address, count=f.count, device_id=self.rmap.device_id),
                read_response_bytes(f.count))
        except DeviceIOError as exc:  # no read-back, no write: the next cycle serves it
            self._log_once_error(str(exc))
            return
        if len(rr.registers) != f.count:
            self.counters.incr('short_responses')
            return
        await self._service_command(client, {f.name: f.decode(rr.registers)})

    async def _service_command(self, client: Any, values: dict[str, Any]) -> None:
        """Read-back of this cycle's set-point register -> channel; write the guard's output."""
        self._take_command_wake()
        ch = self._channel
        if ch is None:
            return
        cmd = self.rmap.command
        sp = values.get(cmd.field.name)
        now = time.monotonic()
        logs: list[LogLine] = []
        if isinstance(sp, float) and math.isfinite(sp):
            # Implausible but finite values are still compared (and undone); only plausible
            # ones are published, like every measurement.
            if (self._on_setpoint is not None and ch.setpoint_topic
                    and check_value(sp, cmd.field.valid)[1] is None):
                wall = time.time()
                self._on_setpoint(Sample(ch.setpoint_topic, sp, wall, wall, now))
            with self._lock:
                logs = ch.observe(sp, now)
                if ch.mismatch:
                    self.counters.incr('readback_mismatches')
        with self._lock:
            y = ch.next_output(now, _REFRESH_S)
        self._emit(logs)
        if y is None:
            return
        regs = cmd.field.encode(y)
        try:
            await self._transact(
                f'write {cmd.field.name}',
                lambda: client.write_registers(cmd.field.address, regs,
                                               device_id=self.rmap.device_id),
                write_response_bytes())
        except DeviceIOError as exc:
            self._log_once_error(str(exc))
            return
        self.counters.incr('writes')
        with self._lock:
            logs = ch.written(y, now)
        self._emit(logs)
