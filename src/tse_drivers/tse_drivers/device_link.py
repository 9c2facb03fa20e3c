"""What the field links share: the I/O thread, reconnect with backoff, fixed-rate cycles.

:class:`DeviceLink` is the base of :class:`~tse_drivers.plc_link.PlcLink` (OPC UA) and
:class:`~tse_drivers.feeder_link.FeederLink` (Modbus).  It owns the link's asyncio thread
(:class:`~tse_drivers.loop_thread.LoopThread`) and runs the connection loop there: open a
session (the subclass's :meth:`DeviceLink._session`, which returns or raises when it ends),
then mark the outage, re-synchronise the set-point channels (so a reconnect never steps the
actuator) and wait out an exponential backoff (:class:`~tse_drivers.backoff.Backoff`) before
the next attempt.  The first failure of a series is logged once (warn), every lost connection
(error).  It also keeps, per topic, the staleness, update rate and last value for the
diagnostics, and delivers accepted :class:`Sample` s to ``on_sample`` in the I/O thread.

:class:`PeriodicSchedule` / :func:`run_periodic` are the links' fixed-rate cycles (polls,
command service).  Nothing here imports rclpy.
"""
from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Awaitable, Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Any, Protocol, TypedDict

import numpy as np

from tse_drivers.backoff import Backoff, BackoffSettings
from tse_drivers.bridge_stats import ConnectionHistory, Counters
from tse_drivers.interface import DriverConfigError
from tse_drivers.loop_thread import LoopThread
from tse_drivers.setpoint_channel import LogLine, SetpointChannel
from tse_drivers.staleness import RateMeter, StalenessTracker

__all__ = ['Sample', 'PeriodicSchedule', 'run_periodic', 'LinkSettings', 'LinkOptions',
           'DeviceLink']


@dataclass(frozen=True)
class Sample:
    """One accepted value.

    Attributes
    ----------
    topic : str
        Interface topic.
    value : float
        Engineering value.
    source_time : float
        Source timestamp, POSIX s (device clock; the arrival time where the device has none).
    received_wall : float
        Arrival at the bridge, POSIX s.
    received_mono : float
        Arrival at the bridge, monotonic s.
    """

    topic: str
    value: float
    source_time: float
    received_wall: float
    received_mono: float


class PeriodicSchedule:
    """Deadlines ``period_s`` apart from now on, skipping ahead after an overrun.

    Parameters
    ----------
    period_s : float
        Period of the cycle, s (> 0).
    """

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._t_next = time.monotonic()

    def next_delay(self) -> float:
        """Advance to the next deadline; time to wait for it, s (>= 0)."""
        self._t_next += self.period_s
        delay = self._t_next - time.monotonic()
        if delay < -self.period_s:  # fell behind (slow device): do not burst to catch up
            self._t_next = time.monotonic()
            delay = 0.0
        return max(delay, 0.0)


async def run_periodic(period_s: float, step: Callable[[], Awaitable[None]]) -> None:
    """Await ``step()`` every ``period_s`` seconds (:class:`PeriodicSchedule`) until cancelled."""
    schedule = PeriodicSchedule(period_s)
    while True:
        await step()
        await asyncio.sleep(schedule.next_delay())


class LinkSettings(Protocol):
    """What :class:`DeviceLink` reads of a link's settings."""

    @property
    def backoff(self) -> BackoffSettings: ...


class LinkOptions(TypedDict, total=False):
    """The optional keyword arguments of every link (see :class:`DeviceLink`)."""

    on_log: Callable[[str, str], None] | None
    rng: np.random.Generator | None
    on_setpoint: Callable[[Sample], None] | None


class DeviceLink:
    """Connection life cycle and per-topic bookkeeping of a field link (module docstring).

    Parameters
    ----------
    settings : LinkSettings
        The link's settings (``settings.backoff``: the reconnect schedule).
    on_sample : callable
        ``on_sample(Sample)``, called in the I/O thread for every accepted value.
    stale_timeouts : mapping
        Topic -> stale timeout, s (the published topics).
    counter_names : tuple of str
        Counters shown from the start (others appear when first counted);
        ``'reconnect_attempts'`` and ``'samples'`` are counted here.
    thread_name : str
        Name of the I/O thread.
    on_log : callable or None
        ``on_log(level, message)`` with level 'info' | 'warn' | 'error', I/O thread
        (None: the logger of the subclass's module).
    rng : numpy.random.Generator or None
        Jitter of the reconnect backoff (None: seeded with 0).
    on_setpoint : callable or None
        ``on_setpoint(Sample)``, I/O thread: the set-point as the device holds it.
    """

    #: Logger of the device library, silenced at start: the link reports the failures itself.
    library_logger = ''

    def __init__(self, settings: LinkSettings, on_sample: Callable[[Sample], None], *,
                 stale_timeouts: Mapping[str, float], counter_names: tuple[str, ...],
                 thread_name: str, on_log: Callable[[str, str], None] | None = None,
                 rng: np.random.Generator | None = None,
                 on_setpoint: Callable[[Sample], None] | None = None) -> None:
        self.settings = settings
        self._on_sample = on_sample
        self._on_setpoint = on_setpoint
        self._logger = logging.getLogger(type(self).__module__)
        self._on_log = on_log or self._default_log
        self._rng = rng if rng is not None else np.random.default_rng(0)
        self._lock = threading.Lock()
        now = time.monotonic()
        self.history = ConnectionHistory(now)
        self.counters = Counters(counter_names)
        self._stale = StalenessTracker(dict(stale_timeouts), now)
        self._rates = {t: RateMeter(2.0) for t in stale_timeouts}
        self._last_value: dict[str, float] = {}
        self._thread = LoopThread(thread_name)
        self._task: Any = None
        self._stop_event = asyncio.Event()  # loop-bound on first use (Python >= 3.10)
        self._stopped = False

    # -- what a link adds --------------------------------------------------------------------
    def _label(self) -> str:
        """The device in log lines, e.g. ``'PLC opc.tcp://...'``."""
        raise NotImplementedError

    async def _session(self, backoff: Backoff) -> None:
        """Connect and serve until the connection ends or stop(); reset ``backoff`` once the
        device answered.  Raises on failure (the message goes to the log and diagnostics)."""
        raise NotImplementedError

    def _setpoint_channels(self) -> Iterable[SetpointChannel]:
        """The link's set-point channels (call with the lock held)."""
        return ()

    def _error_text(self, exc: Exception) -> str:
        """How a failed session shows in the log and the diagnostics."""
        return f'{type(exc).__name__}: {exc}'

    def _session_ended(self) -> None:
        """After a session: the device's set-points are unknown until read again."""
        with self._lock:
            for ch in self._setpoint_channels():
                ch.resync()

    # -- life cycle ----------------------------------------------------------------------
    def start(self) -> None:
        """Start the I/O thread and the connection loop."""
        if self.library_logger:
            logging.getLogger(self.library_logger).setLevel(logging.CRITICAL)
        self._thread.start()
        self._task = self._thread.submit(self._main())

    def stop(self, timeout_s: float = 5.0) -> None:
        """Close the connection and stop the thread (idempotent), waiting up to ``timeout_s``
        seconds for each."""
        if self._stopped:
            return
        self._stopped = True
        if self._thread.alive:
            self._thread.call_soon(self._stop_event.set)
        if self._task is not None:
            try:
                self._task.result(timeout=timeout_s)
            except Exception:  # cancelled, timed out or failed: the thread goes anyway
                pass
        self._thread.stop(timeout_s)
        self.history.set_state('stopped', time.monotonic())

    # -- ROS-side API (any thread) -------------------------------------------------------
    def stale_transitions(self) -> tuple[list[str], list[str]]:
        """Topics that went stale / recovered since the previous call."""
        with self._lock:
            return self._stale.transitions(time.monotonic())

    def _channels_snapshot(self, now: float) -> dict[str, dict[str, Any]]:
        """Age (s), staleness, rate (Hz) and last value of every topic (lock held)."""
        return {t: {'age_s': self._stale.age(t, now), 'stale': self._stale.is_stale(t, now),
                    'rate_hz': self._rates[t].rate_hz(now), 'value': self._last_value.get(t)}
                for t in self._rates}

    # -- I/O thread ------------------------------------------------------------------------
    def _default_log(self, level: str, msg: str) -> None:
        getattr(self._logger, {'warn': 'warning'}.get(level, level))('%s', msg)

    def _log(self, level: str, msg: str) -> None:
        try:
            self._on_log(level, msg)
        except Exception:  # a broken logger must not kill the link
            self._logger.exception('on_log failed')

    def _emit(self, logs: list[LogLine]) -> None:
        for level, msg in logs:
            self._log(level, msg)

    async def _wait_unless_stopped(self, delay_s: float) -> None:
        """Sleep ``delay_s`` seconds, or less when stop() is called."""
        try:
            await asyncio.wait_for(self._stop_event.wait(), timeout=delay_s)
        except asyncio.TimeoutError:
            pass

    def _session_started(self) -> None:
        """A new session: staleness timers restart, set-points are taken over again."""
        with self._lock:
            self._stale.restart(time.monotonic())
            for ch in self._setpoint_channels():
                ch.resync()

    def _accept(self, sample: Sample) -> None:
        """Record an accepted value (freshness, rate) and hand it to ``on_sample``."""
        with self._lock:
            self._last_value[sample.topic] = sample.value
            self._stale.mark(sample.topic, sample.received_mono)
            self._rates[sample.topic].mark(sample.received_mono)
        self.counters.incr('samples')
        self._on_sample(sample)

    async def _main(self) -> None:
        backoff = Backoff(self.settings.backoff, self._rng)
        reported = False
        while not self._stop_event.is_set():
            self.history.set_state('connecting', time.monotonic())
            self.counters.incr('reconnect_attempts')
            try:
                await self._session(backoff)
                error = 'session ended'
            except asyncio.CancelledError:
                raise
            except DriverConfigError as exc:  # e.g. the server's namespaces do not match
                error = f'configuration mismatch: {exc}'
                if error != self.history.last_error:
                    self._log('error', f'{self._label()}: {error}')
                reported = True
            except Exception as exc:  # every transport / protocol error ends the session
                error = self._error_text(exc)
            if self._stop_event.is_set():
                break
            was_connected = self.history.state == 'connected'
            self.history.set_state('backoff', time.monotonic(), error=error)
            self._session_ended()
            if was_connected:
                self._log('error', f'{self._label()}: connection lost ({error}); reconnecting')
                reported = True
            elif not reported:
                self._log('warn', f'{self._label()}: cannot connect ({error}); retrying')
                reported = True
            await self._wait_unless_stopped(backoff.next_delay())
