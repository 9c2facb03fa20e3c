"""Thread-safe bookkeeping of a bridge: error counters, connection history, latency window.

The I/O thread of a bridge writes here; the ROS thread reads snapshots for the diagnostics.
"""
from __future__ import annotations

import collections
import threading
from collections.abc import Mapping

import numpy as np

__all__ = ['Counters', 'ConnectionHistory', 'LatencyWindow']


class Counters:
    """Named non-negative integer counters."""

    def __init__(self, names: tuple[str, ...] = ()) -> None:
        self._lock = threading.Lock()
        self._c: dict[str, int] = {n: 0 for n in names}

    def incr(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._c[name] = self._c.get(name, 0) + n

    def get(self, name: str) -> int:
        with self._lock:
            return self._c.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._c)

    def merge(self, other: Mapping[str, int], prefix: str = '') -> None:
        """Set ``prefix + key`` to each value of ``other`` (counters kept elsewhere)."""
        with self._lock:
            for k, v in other.items():
                self._c[prefix + k] = int(v)


class ConnectionHistory:
    """Connection state and outages of one device link.

    States are free strings ('connecting', 'connected', 'backoff', 'stopped').  An outage
    starts when a connected link is lost and ends at the next successful connection.
    """

    def __init__(self, now: float) -> None:
        self._lock = threading.Lock()
        self.state = 'connecting'
        self.since = now
        self.connects = 0
        self.outages = 0
        self.last_outage_s: float | None = None
        self.last_error = ''
        self._outage_start: float | None = now

    def set_state(self, state: str, now: float, error: str = '') -> None:
        with self._lock:
            if state == 'connected' and self.state != 'connected':
                self.connects += 1
                if self._outage_start is not None and self.connects > 1:
                    self.last_outage_s = now - self._outage_start
                self._outage_start = None
            elif self.state == 'connected' and state != 'connected':
                self.outages += 1
                self._outage_start = now
            if error:
                self.last_error = error
            if state != self.state:
                self.state = state
                self.since = now

    def snapshot(self, now: float) -> dict[str, object]:
        with self._lock:
            current = None if self._outage_start is None or self.connects == 0 else (
                now - self._outage_start)
            return {
                'state': self.state, 'state_age_s': now - self.since,
                'connects': self.connects, 'outages': self.outages,
                'last_outage_s': self.last_outage_s, 'current_outage_s': current,
                'last_error': self.last_error,
            }


class LatencyWindow:
    """The last ``size`` latencies (s) with percentiles."""

    def __init__(self, size: int = 2000) -> None:
        self._lock = threading.Lock()
        self._d: collections.deque[float] = collections.deque(maxlen=size)

    def add(self, latency_s: float) -> None:
        with self._lock:
            self._d.append(float(latency_s))

    def __len__(self) -> int:
        with self._lock:
            return len(self._d)

    def percentile_ms(self, q: float) -> float | None:
        """The ``q``-th percentile in ms (None when empty)."""
        with self._lock:
            if not self._d:
                return None
            return float(np.percentile(np.fromiter(self._d, float), q)) * 1e3
