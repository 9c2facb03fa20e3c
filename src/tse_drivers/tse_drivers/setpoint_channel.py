"""One actuator set-point as a bridge sees it: the guard, what was written, what the device holds.

Both links (OPC UA, Modbus) apply the same rule to every read of the device's set-point
(:meth:`SetpointChannel.observe`, about 10 Hz); nothing here does I/O or takes a lock (the
link holds its own lock around every call).

- **Take-over** (start-up, reconnect, after local mode): the guard starts from the device's
  value, bumpless.  Above the guard's ``high`` it is clamped and written at once; below
  ``low`` it is not taken over until it is inside (a stopped machine is not started by a
  bridge that connects).
- **Foreign value**: the device holds something else than what the bridge last wrote (beyond
  ``readback_tolerance``: an HMI panel, a second master) while the bridge is in remote mode.
  The bridge (a) writes the value clamped into ``[low, high]`` at once when it is outside,
  (b) ramps from there back to its goal (the controller's latest command, else the value it
  held) within the rate limit, (c) opens an *episode*: logged once (error), counted
  (``foreign_values`` per read, ``foreign_episodes``), reported ERROR by the node, closed
  when the device holds what the bridge wrote and the ramp back is done.
- **Local mode**: the operator owns the set-point; the guard tracks it, nothing is written.

Returning inside the bounds is the safety action and may be a step; everything else moves
within the rate limit.  Following a foreign value instead (the old rule) left it in the
device, indefinitely when it was out of bounds; stepping straight back to the last written
value would undo the operator's change with a step of its full size.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from tse_drivers.command_guard import CommandGuard, GuardSettings, GuardState

__all__ = ['ForeignEpisode', 'SetpointChannel', 'LogLine']

#: ``(level, message)`` with level 'info' | 'warn' | 'error', for the link's ``on_log``.
LogLine = tuple[str, str]


@dataclass
class ForeignEpisode:
    """A foreign set-point being undone.

    Attributes
    ----------
    first_value, value : float
        First and latest foreign value read from the device, engineering units.
    written : float or None
        What the device should have held (last written or taken over), engineering units.
    t_start : float
        Start, monotonic s.
    count : int
        Reads that found a foreign value during the episode.
    """

    first_value: float
    value: float
    written: float | None
    t_start: float
    count: int = 1


def _g(v: float | None) -> str:
    return '-' if v is None else f'{v:g}'


class SetpointChannel:
    """Guard + write bookkeeping + read-back supervision of one set-point (see module doc).

    Parameters
    ----------
    topic : str
        The command topic (names the channel in logs and diagnostics).
    settings : GuardSettings
        Bounds, rate limit, watchdog.
    tolerance : float
        Largest read-back difference that still counts as the value written, engineering
        units (>= 0).
    unit : str
        Engineering unit (logs).
    source : str
        Where the device's value comes from, for the logs (``set-point tag ns=2;s=...``).
    remote : bool
        Start in remote mode.
    setpoint_topic : str, optional
        Topic of the read-back (the link publishes it; kept here for the link's use).
    two_way : bool
        The device's set-point is read back (False: one-way, DAC-like; no foreign value can
        be seen and an episode ends with the write that returned inside the bounds).
    """

    def __init__(self, topic: str, settings: GuardSettings, tolerance: float, unit: str,
                 source: str, remote: bool = True, setpoint_topic: str | None = None,
                 two_way: bool = True) -> None:
        self.topic = topic
        self.two_way = bool(two_way)
        self.unit = unit
        self.tolerance = float(tolerance)
        self.source = source
        self.setpoint_topic = setpoint_topic
        self.guard = CommandGuard(settings, remote=remote)
        self.needs_sync = True
        self.last_written: float | None = None
        self.t_written: float | None = None
        self.readback: float | None = None
        self.mismatch = False
        self.episode: ForeignEpisode | None = None
        self.last_episode: tuple[float, float] | None = None   # (first value, duration s)
        self.counters: dict[str, int] = {'foreign_values': 0, 'foreign_episodes': 0,
                                         'clamped_takeovers': 0}
        self._expected: float | None = None
        self._force_write = False
        self._below_reported = False

    # -- inputs (link thread, under the link's lock) ---------------------------------------
    def resync(self) -> None:
        """The next device value is a take-over (connection (re)opened, mode changed)."""
        self.needs_sync = True

    def observe(self, value: float, now: float) -> list[LogLine]:
        """A read of the device's set-point, engineering units; returns the lines to log.

        Sets :attr:`mismatch` when this read found a foreign value.
        """
        self.mismatch = False
        if not math.isfinite(value):
            return []
        self.readback = float(value)
        g = self.guard
        if not g.remote:
            g.sync(value, now)
            self._expected = float(value)
            self.last_written = None
            return self._close_episode(now, 'command mode local: the operator owns it')
        if self.needs_sync or g.state is GuardState.OUT_OF_BOUNDS:
            return self.take_over(value, now)
        if self._expected is not None and abs(value - self._expected) > self.tolerance:
            return self._foreign(value, now)
        if self.episode is not None and not g.restoring:
            return self._close_episode(now)
        return []

    def take_over(self, value: float, now: float, source: str | None = None) -> list[LogLine]:
        """Start from the device's ``value`` (also the one-way path, from the measured tag)."""
        g = self.guard
        first = self.needs_sync
        if not g.sync(value, now):
            return []
        self.needs_sync = False
        self.last_written = None
        self._expected = float(value)
        self._force_write = False
        s = g.settings
        where = source or self.source
        logs: list[LogLine] = []
        if g.state is GuardState.OUT_OF_BOUNDS:
            if not self._below_reported:
                logs.append(('error', f'{self.topic}: device at {value:g} {self.unit} ({where}) '
                                      f'is below the bounds [{s.low:g}, {s.high:g}]: not taken '
                                      'over until it is inside'))
            self._below_reported = True
            return logs
        if g.remote and value > s.high:
            self.counters['clamped_takeovers'] += 1
            self._force_write = True
            self._open_episode(value, None, now)
            logs.append(('error', f'{self.topic}: device at {value:g} {self.unit} ({where}) is '
                                  f'above the bound {s.high:g}: {s.high:g} written at once'))
        elif self._below_reported:
            logs.append(('info', f'{self.topic}: device inside the bounds again: taken over at '
                                 f'{value:g} {self.unit}'))
        elif first:
            logs.append(('info', f'{self.topic}: synchronised to {value:g} {self.unit} from '
                                 f'{where}'))
        self._below_reported = False
        return logs

    def next_output(self, now: float, refresh_s: float) -> float | None:
        """Step the guard; the value to write now, or None (nothing due)."""
        y = self.guard.step(now)
        if y is None or self.needs_sync:
            return None
        if (self._force_write or self.last_written is None or y != self.last_written
                or self.t_written is None or now - self.t_written >= refresh_s):
            return y
        return None

    def written(self, value: float, now: float) -> list[LogLine]:
        """``value`` was written to the device (the write was acknowledged)."""
        self.last_written = float(value)
        self.t_written = now
        self._expected = float(value)
        self._force_write = False
        if not self.two_way and self.episode is not None and not self.guard.restoring:
            return self._close_episode(now, f'{value:g} {self.unit} written (one-way: not read '
                                            'back)')
        return []

    # -- episodes ---------------------------------------------------------------------------
    def _foreign(self, value: float, now: float) -> list[LogLine]:
        g = self.guard
        s = g.settings
        self.mismatch = True
        self.counters['foreign_values'] += 1
        expected = self._expected
        g.restore(value, now)
        self._force_write = True
        if self.episode is not None:
            self.episode.value = float(value)
            self.episode.count += 1
            return []
        self._open_episode(value, expected, now)
        msg = (f'{self.topic}: the device holds {value:g} {self.unit}, not the {_g(expected)} '
               f'{self.unit} the bridge wrote (HMI panel or a second master?)')
        if not s.low <= value <= s.high:
            msg += (f'; outside the bounds [{s.low:g}, {s.high:g}]: {g.output:g} written at '
                    'once')
        msg += (f'; returning to {_g(g.goal)} {self.unit} at {s.rate_limit_per_s:g} '
                f'{self.unit}/s')
        return [('error', msg)]

    def _open_episode(self, value: float, written: float | None, now: float) -> None:
        if self.episode is None:
            self.counters['foreign_episodes'] += 1
            self.episode = ForeignEpisode(float(value), float(value), written, now)

    def _close_episode(self, now: float, why: str = '') -> list[LogLine]:
        ep = self.episode
        if ep is None:
            return []
        self.episode = None
        self.last_episode = (ep.first_value, now - ep.t_start)
        reason = why or (f'the device follows the bridge again at {_g(self.readback)} '
                         f'{self.unit}')
        return [('info', f'{self.topic}: {reason} ({now - ep.t_start:.1f} s after the foreign '
                         f'value {ep.first_value:g} {self.unit}, {ep.count} read(s))')]

    # -- inspection -------------------------------------------------------------------------
    def snapshot(self, now: float) -> dict[str, Any]:
        """State for the diagnostics (plain values)."""
        g = self.guard
        ep = self.episode
        last = self.last_episode
        return {
            'state': g.state.value, 'output': g.output, 'target': g.target, 'goal': g.goal,
            'last_written': self.last_written, 'readback': self.readback,
            'readback_mismatch': self.mismatch, 'command_age_s': g.command_age(now),
            'watchdog_tripped': g.watchdog_tripped, 'restoring': g.restoring,
            'foreign_value': None if ep is None else ep.value,
            'foreign_written': None if ep is None else ep.written,
            'foreign_age_s': None if ep is None else now - ep.t_start,
            'last_foreign_value': None if last is None else last[0],
            'last_foreign_episode_s': None if last is None else last[1],
            'bounds': f'[{g.settings.low:g}, {g.settings.high:g}]',
            'rate_limit_per_s': g.settings.rate_limit_per_s,
            **self.counters,
            **{f'guard_{k}': v for k, v in g.counters.items()}}
