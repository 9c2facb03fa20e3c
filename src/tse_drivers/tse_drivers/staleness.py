"""Age, staleness and update rate of the bridges' channels.

A channel (a topic) is *stale* when no accepted value arrived within its timeout; the bridge
then stops publishing it (it never repeats an old value) and raises a diagnostics ERROR.
Times are seconds of a monotonic clock handed in by the caller.
"""
from __future__ import annotations

import collections
import math
from collections.abc import Iterable, Mapping

from tse_drivers.interface import DriverConfigError

__all__ = ['StalenessTracker', 'RateMeter']


class StalenessTracker:
    """Last-update times of named channels with a timeout each.

    Parameters
    ----------
    timeouts_s : mapping of str to float
        Channel name -> staleness timeout, s (> 0).
    start : float
        Time the tracking starts; a channel that never updated is stale once its timeout
        has passed since ``start``.
    """

    def __init__(self, timeouts_s: Mapping[str, float], start: float) -> None:
        for name, t in timeouts_s.items():
            if not (math.isfinite(t) and t > 0.0):
                raise DriverConfigError(f'stale timeout of {name} must be > 0, got {t}')
        self._timeouts = dict(timeouts_s)
        self._last: dict[str, float | None] = {name: None for name in self._timeouts}
        self._start = start
        self._stale: set[str] = set()

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._timeouts)

    def restart(self, start: float) -> None:
        """Reset the grace period of channels that never updated (e.g. after a reconnect)."""
        self._start = start

    def mark(self, name: str, now: float) -> None:
        """Record an accepted value of ``name`` at ``now``."""
        if name not in self._timeouts:
            raise KeyError(f'unknown channel {name!r}')
        self._last[name] = now

    def age(self, name: str, now: float) -> float | None:
        """Seconds since the last update of ``name`` (None when it never updated)."""
        last = self._last[name]
        return None if last is None else now - last

    def is_stale(self, name: str, now: float) -> bool:
        """Whether ``name`` had no update within its timeout."""
        last = self._last[name]
        ref = self._start if last is None else last
        return now - ref > self._timeouts[name]

    def stale_names(self, now: float) -> list[str]:
        """Every stale channel, in declaration order."""
        return [n for n in self._timeouts if self.is_stale(n, now)]

    def transitions(self, now: float) -> tuple[list[str], list[str]]:
        """Channels that became stale and that recovered since the previous call."""
        current = set(self.stale_names(now))
        went = [n for n in self._timeouts if n in current and n not in self._stale]
        back = [n for n in self._timeouts if n in self._stale and n not in current]
        self._stale = current
        return went, back


class RateMeter:
    """Update rate of a channel over a sliding window.

    Parameters
    ----------
    window_s : float
        Length of the window, s (> 0).
    """

    def __init__(self, window_s: float = 2.0) -> None:
        if not (math.isfinite(window_s) and window_s > 0.0):
            raise DriverConfigError(f'window_s must be > 0, got {window_s}')
        self.window_s = window_s
        self._times: collections.deque[float] = collections.deque()

    def mark(self, now: float) -> None:
        self._times.append(now)
        self._trim(now)

    def mark_many(self, times: Iterable[float]) -> None:
        for t in times:
            self.mark(t)

    def _trim(self, now: float) -> None:
        while self._times and self._times[0] < now - self.window_s:
            self._times.popleft()

    def rate_hz(self, now: float) -> float:
        """Updates per second over the last ``window_s`` seconds."""
        self._trim(now)
        return len(self._times) / self.window_s
