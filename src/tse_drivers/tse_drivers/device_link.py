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
command service).

Commands on arrival (``settings.write_on_command``): a link's ``command()`` (any thread)
marks one pending wake-up after the guard accepted a command (:meth:`DeviceLink._wake_needed`)
and, only when none was pending yet, hands ``event.set`` to the I/O loop
(:meth:`DeviceLink._wake_for_command`, ``call_soon_threadsafe``), so a flood of commands
costs one cross-thread call per service, not one per command.  The link's cycle task waits
for its next deadline *or* that wake-up (:meth:`DeviceLink._wait_command_wake`) and runs its
own command service (the same read-back-then-write as the cycle) in the same task, so a
wake-up never runs concurrently with a cycle.  Two on-arrival services are at least
``settings.min_command_interval_s`` apart; commands arriving faster are coalesced (the guard
keeps the latest, served at the next allowed instant, or by the cycle when its deadline comes
first).  Every command service starts with :meth:`DeviceLink._take_command_wake`: what was
accepted until then is served by it.

The guard integrates its rate limit over the time since its previous step, whenever that
step runs (capped at ``max_step_dt_s``), so extra services in between only split the same
movement into smaller steps: between any two writes the output moves at most the rate limit
times the time between their steps.  What the device receives can lead that by the rate
limit times one write's latency (the step is computed before the write goes out), as with
the cycle alone; more frequent service does not add to it.  Nothing here imports rclpy.
"""
from __future__ import annotations

import asyncio
import logging
import math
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

    @property
    def write_on_command(self) -> bool: ...

    @property
    def min_command_interval_s(self) -> float: ...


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
        The link's settings (``settings.backoff``: the reconnect schedule;
        ``settings.write_on_command``, ``settings.min_command_interval_s``: the on-arrival
        command service, module docstring).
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
        self._wake_event = asyncio.Event()  # I/O thread only; set through call_soon
        self._wake_pending = False          # guarded by self._lock
        self._t_wake_service = -math.inf    # start of the last on-arrival service, monotonic s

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
            self._thread.call_soon(self._wake_event.set)  # ends a wait for a command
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

    def _wake_needed(self) -> bool:
        """Lock held, after the guard accepted a command: whether to wake the I/O thread
        (on-arrival service enabled and no wake-up pending yet); marks one pending."""
        if not self.settings.write_on_command or self._wake_pending:
            return False
        self._wake_pending = True
        return True

    def _wake_for_command(self) -> None:
        """Any thread, lock not held, when :meth:`_wake_needed` said so: wake the I/O thread's
        command service."""
        try:
            self._thread.call_soon(self._wake_event.set)
        except RuntimeError:  # the loop is closed (link stopped): nothing to serve
            pass

    # -- I/O thread ------------------------------------------------------------------------
    def _take_command_wake(self) -> None:
        """At the start of every command service (cycle or on arrival), before the guard is
        stepped: the service serves every command accepted so far; a later one wakes again."""
        with self._lock:
            self._wake_pending = False
        self._wake_event.clear()

    async def _wait_command_wake(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` (the cycle's next deadline) for a command to serve.

        True: an on-arrival service is due now (at least ``min_command_interval_s`` after the
        previous one).  False: the deadline came first, or stop() was called (the caller's
        cycle runs, or ends).
        """
        if timeout_s <= 0.0:
            await asyncio.sleep(0)
            return False
        deadline = time.monotonic() + timeout_s
        # asyncio.wait, not wait_for: on Python < 3.12 wait_for loses a cancellation that
        # arrives together with the event (stop() sets both), and the task would never end.
        waiter = asyncio.ensure_future(self._wake_event.wait())
        try:
            done, _ = await asyncio.wait({waiter}, timeout=timeout_s)
        finally:
            if not waiter.done():
                waiter.cancel()
        if not done:
            return False
        if self._stop_event.is_set():
            return False
        now = time.monotonic()
        earliest = self._t_wake_service + self.settings.min_command_interval_s
        if earliest >= deadline:  # the cycle comes first and serves it
            await asyncio.sleep(max(deadline - now, 0.0))
            return False
        if earliest > now:        # coalesce: the latest command is served at `earliest`
            await asyncio.sleep(earliest - now)
        if self._stop_event.is_set():
            return False
        self._t_wake_service = time.monotonic()
        return True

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
