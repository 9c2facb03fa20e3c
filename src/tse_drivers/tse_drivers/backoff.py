"""Reconnect delays: exponential backoff with a cap and random jitter.

Delay of attempt k (k = 0, 1, ...) before jitter: ``d_k = min(initial_s * factor**k, max_s)``;
with jitter ``j`` each delay is multiplied by ``1 + u``, ``u ~ U(-j, j)``, so that several
clients that lost the same server do not reconnect in lockstep.  The cap keeps the time from
a server's return to the bridge's reconnect below ``max_s * (1 + j)`` plus one connect.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tse_drivers.interface import DriverConfigError

__all__ = ['BackoffSettings', 'Backoff']


@dataclass(frozen=True)
class BackoffSettings:
    """Parameters of the reconnect schedule.

    Parameters
    ----------
    initial_s : float
        First delay, s (> 0).
    factor : float
        Growth per failed attempt (>= 1).
    max_s : float
        Cap of the delay, s (>= initial_s).
    jitter : float
        Relative jitter in [0, 1).
    """

    initial_s: float = 0.5
    factor: float = 2.0
    max_s: float = 2.0
    jitter: float = 0.1

    def __post_init__(self) -> None:
        if not (math.isfinite(self.initial_s) and self.initial_s > 0.0):
            raise DriverConfigError(f'backoff.initial_s must be > 0, got {self.initial_s}')
        if not (math.isfinite(self.factor) and self.factor >= 1.0):
            raise DriverConfigError(f'backoff.factor must be >= 1, got {self.factor}')
        if not (math.isfinite(self.max_s) and self.max_s >= self.initial_s):
            raise DriverConfigError(
                f'backoff.max_s must be >= initial_s ({self.initial_s}), got {self.max_s}')
        if not (0.0 <= self.jitter < 1.0):
            raise DriverConfigError(f'backoff.jitter must be in [0, 1), got {self.jitter}')


class Backoff:
    """The delay schedule of one connection.

    Parameters
    ----------
    settings : BackoffSettings
        The schedule.
    rng : numpy.random.Generator
        Source of the jitter.
    """

    def __init__(self, settings: BackoffSettings, rng: np.random.Generator) -> None:
        self.settings = settings
        self._rng = rng
        self._attempt = 0

    @property
    def attempts(self) -> int:
        """Failed attempts since the last :meth:`reset`."""
        return self._attempt

    def nominal_delay(self, attempt: int) -> float:
        """Delay of ``attempt`` without jitter, s."""
        s = self.settings
        # factor**attempt overflows for long outages: cap the exponent first.
        k = min(attempt, 64)
        return min(s.initial_s * s.factor ** k, s.max_s)

    def next_delay(self) -> float:
        """Delay before the next attempt, s; advances the schedule."""
        d = self.nominal_delay(self._attempt)
        self._attempt += 1
        j = self.settings.jitter
        if j > 0.0:
            d *= 1.0 + float(self._rng.uniform(-j, j))
        return d

    def reset(self) -> None:
        """Back to the first delay (after a successful connection)."""
        self._attempt = 0
