"""Last line of defence on an actuator command: bounds, rate limit and a command watchdog.

The bridges write every actuator command through a :class:`CommandGuard`.  The guard keeps
the value it last sent (``output``) and moves it towards the latest accepted command at most
``rate_limit_per_s * dt`` per step, so the actuator never sees a step:

.. math::

    y_k = y_{k-1} + \\operatorname{clip}(r_k - y_{k-1},\\; -R\\,\\Delta t_k,\\; R\\,\\Delta t_k),
    \\qquad \\Delta t_k = \\min(t_k - t_{k-1},\\; \\Delta t_{max})

with the target ``r_k`` the command clamped to ``[low, high]`` (the thesis's own limits are
|ΔN| <= 5 rpm/s and |ΔF| <= 0.1 kg/h per second, ch. 6; the bridge's are its own, looser or
equal).  ``Δt_max`` caps one step, so a late tick cannot produce a jump either.

States::

    UNSYNCED --sync(device value)--> LOCAL | REMOTE_WAITING | OUT_OF_BOUNDS
    LOCAL: the output tracks the device (bumpless transfer to remote)
    OUT_OF_BOUNDS: the device sits outside [low, high]: nothing is written until it is back
    REMOTE_WAITING --command--> REMOTE_ACTIVE
    REMOTE_* --no command for watchdog_timeout_s--> WATCHDOG_HOLD | WATCHDOG_RAMP
    WATCHDOG_* --valid command--> REMOTE_ACTIVE (ramping from the held value)

``WATCHDOG_HOLD`` keeps the last output; ``WATCHDOG_RAMP`` moves it to ``safe_value`` within
the rate limit.  When the device sits outside ``[low, high]`` the guard does not take over
(it writes nothing, neither the out-of-bounds value nor a jump to the nearest bound) until a
later :meth:`CommandGuard.sync` finds it inside; the output therefore always stays inside
the bounds and moves from the device's own value.  The guard is a plain state machine (no
threads, no clock): the caller passes the time ``now`` in seconds of a monotonic clock.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import NamedTuple

from tse_drivers.interface import DriverConfigError

__all__ = ['GuardState', 'GuardSettings', 'CommandVerdict', 'CommandGuard']


class GuardState(str, enum.Enum):
    """Where the guard is; the value is what the diagnostics show."""

    UNSYNCED = 'unsynced'
    OUT_OF_BOUNDS = 'out_of_bounds'
    LOCAL = 'local'
    REMOTE_WAITING = 'remote_waiting'
    REMOTE_ACTIVE = 'remote_active'
    WATCHDOG_HOLD = 'watchdog_hold'
    WATCHDOG_RAMP = 'watchdog_ramp'


@dataclass(frozen=True)
class GuardSettings:
    """Limits of one actuator command.

    Parameters
    ----------
    low, high : float
        Bounds of the command, engineering units (rpm, kg/h).
    rate_limit_per_s : float
        Largest change of the output per second, engineering units per s (> 0).
    watchdog_timeout_s : float
        Remote mode without a valid command for this long trips the watchdog, s (> 0).
    on_timeout : {'hold', 'ramp'}
        Hold the last output, or ramp it to ``safe_value`` within the rate limit.
    safe_value : float, optional
        Target of the ramp; required for ``'ramp'``; inside ``[low, high]``.
    max_step_dt_s : float
        Longest time one step may integrate the rate limit over, s (> 0).
    """

    low: float
    high: float
    rate_limit_per_s: float
    watchdog_timeout_s: float = 3.0
    on_timeout: str = 'hold'
    safe_value: float | None = None
    max_step_dt_s: float = 0.2

    def __post_init__(self) -> None:
        for name in ('low', 'high', 'rate_limit_per_s', 'watchdog_timeout_s', 'max_step_dt_s'):
            if not math.isfinite(getattr(self, name)):
                raise DriverConfigError(f'guard.{name} must be finite, got {getattr(self, name)}')
        if self.low >= self.high:
            raise DriverConfigError(f'guard.low {self.low} must be below guard.high {self.high}')
        for name in ('rate_limit_per_s', 'watchdog_timeout_s', 'max_step_dt_s'):
            if getattr(self, name) <= 0.0:
                raise DriverConfigError(f'guard.{name} must be > 0, got {getattr(self, name)}')
        if self.on_timeout not in ('hold', 'ramp'):
            raise DriverConfigError(
                f"guard.on_timeout must be 'hold' or 'ramp', got {self.on_timeout!r}")
        if self.safe_value is not None:
            if not (math.isfinite(self.safe_value) and self.low <= self.safe_value <= self.high):
                raise DriverConfigError(
                    f'guard.safe_value {self.safe_value} must lie in [{self.low}, {self.high}]')
        elif self.on_timeout == 'ramp':
            raise DriverConfigError("guard.safe_value is required when on_timeout is 'ramp'")


class CommandVerdict(NamedTuple):
    """Outcome of :meth:`CommandGuard.command`."""

    accepted: bool
    target: float | None
    reason: str | None


class CommandGuard:
    """Bounds + rate limit + watchdog state machine of one actuator (see module docstring).

    Parameters
    ----------
    settings : GuardSettings
        The limits.
    remote : bool
        Start in remote mode (commands are written) or local mode (the output tracks the
        device and nothing is written).
    """

    def __init__(self, settings: GuardSettings, remote: bool = True) -> None:
        self.settings = settings
        self._remote = bool(remote)
        self._y: float | None = None
        self._target: float | None = None
        self._t_cmd: float | None = None
        self._t_step: float | None = None
        self._t_trip: float | None = None
        self._tripped = False
        self.counters: dict[str, int] = {
            'accepted': 0, 'clamped': 0, 'rejected': 0, 'ignored_local': 0,
            'watchdog_trips': 0, 'watchdog_recoveries': 0, 'rate_limited_steps': 0,
            'resyncs': 0, 'out_of_bounds_steps': 0,
        }

    # -- inspection -----------------------------------------------------------------------
    @property
    def state(self) -> GuardState:
        """The current :class:`GuardState`."""
        if self._y is None:
            return GuardState.UNSYNCED
        if not self._remote:
            return GuardState.LOCAL
        if not self._inside(self._y):
            return GuardState.OUT_OF_BOUNDS
        if self._tripped:
            return (GuardState.WATCHDOG_RAMP if self.settings.on_timeout == 'ramp'
                    else GuardState.WATCHDOG_HOLD)
        if self._target is None:
            return GuardState.REMOTE_WAITING
        return GuardState.REMOTE_ACTIVE

    @property
    def output(self) -> float | None:
        """The value last produced by :meth:`step` (or synced), engineering units."""
        return self._y

    @property
    def target(self) -> float | None:
        """The latest accepted command after clamping (None before the first one)."""
        return self._target

    @property
    def remote(self) -> bool:
        """Whether commands are written (remote) or the output tracks the device (local)."""
        return self._remote

    @property
    def watchdog_tripped(self) -> bool:
        """Whether the watchdog holds or ramps because commands stopped."""
        return self._tripped

    def _inside(self, y: float) -> bool:
        return self.settings.low <= y <= self.settings.high

    def command_age(self, now: float) -> float | None:
        """Seconds since the last accepted command (or since remote mode began)."""
        return None if self._t_cmd is None else now - self._t_cmd

    # -- inputs ---------------------------------------------------------------------------
    def sync(self, device_value: float, now: float) -> bool:
        """Set the output to the device's present value (start-up, reconnect, local tracking).

        Returns False (and changes nothing) when ``device_value`` is not finite.
        """
        if not math.isfinite(device_value):
            return False
        if self._y is not None and self._remote:
            self.counters['resyncs'] += 1
        self._y = float(device_value)
        self._t_step = now
        if self._remote and self._t_cmd is None:
            self._t_cmd = now
        return True

    def set_remote(self, remote: bool, now: float) -> None:
        """Switch between remote and local mode.

        Entering remote mode forgets old commands (a fresh command is needed) and starts
        the watchdog; the output starts from the tracked device value (bumpless).
        """
        remote = bool(remote)
        if remote == self._remote:
            return
        self._remote = remote
        self._target = None
        self._tripped = False
        self._t_trip = None
        self._t_cmd = now if remote else None
        self._t_step = now

    def command(self, value: float, now: float) -> CommandVerdict:
        """Offer a new command (engineering units).

        NaN and inf are rejected and do not feed the watchdog; values outside the bounds are
        clamped (and counted); in local mode commands are ignored.
        """
        if not self._remote:
            self.counters['ignored_local'] += 1
            return CommandVerdict(False, None, 'local mode: command ignored')
        v = float(value)
        if not math.isfinite(v):
            self.counters['rejected'] += 1
            return CommandVerdict(False, None, f'non-finite command {v!r} rejected')
        s = self.settings
        clamped = min(max(v, s.low), s.high)
        reason = None
        if clamped != v:
            self.counters['clamped'] += 1
            reason = f'command {v:g} outside [{s.low:g}, {s.high:g}], clamped to {clamped:g}'
        self._target = clamped
        self._t_cmd = now
        if self._tripped:
            self._tripped = False
            self._t_trip = None
            self.counters['watchdog_recoveries'] += 1
        self.counters['accepted'] += 1
        return CommandVerdict(True, clamped, reason)

    def step(self, now: float) -> float | None:
        """Advance to time ``now``; return the value to write, or None (nothing to write:
        unsynced, local mode, or the device outside the bounds)."""
        if self._y is None or not self._remote:
            self._t_step = now
            return None
        if not self._inside(self._y):
            self._t_step = now
            self.counters['out_of_bounds_steps'] += 1
            return None
        s = self.settings
        if (not self._tripped and self._t_cmd is not None
                and now - self._t_cmd > s.watchdog_timeout_s):
            self._tripped = True
            self._t_trip = now
            self.counters['watchdog_trips'] += 1
        if self._tripped:
            goal = s.safe_value if s.on_timeout == 'ramp' else self._y
        elif self._target is None:
            goal = self._y
        else:
            goal = self._target
        dt = 0.0 if self._t_step is None else min(max(now - self._t_step, 0.0), s.max_step_dt_s)
        self._t_step = now
        max_delta = s.rate_limit_per_s * dt
        delta = goal - self._y
        if abs(delta) > max_delta:
            delta = math.copysign(max_delta, delta)
            self.counters['rate_limited_steps'] += 1
        self._y += delta
        return self._y
