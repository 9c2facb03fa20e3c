"""Last line of defence on an actuator command: bounds, rate limit and a command watchdog.

The bridges write every actuator command through a :class:`CommandGuard`.  The guard keeps
the value it last sent (``output``) and moves it towards its goal (the latest accepted
command) at most ``rate_limit_per_s * dt`` per step, so the actuator never sees a step:

.. math::

    y_k = y_{k-1} + \\operatorname{clip}(r_k - y_{k-1},\\; -R\\,\\Delta t_k,\\; R\\,\\Delta t_k),
    \\qquad \\Delta t_k = \\min(t_k - t_{k-1},\\; \\Delta t_{max})

with the target ``r_k`` the command clamped to ``[low, high]`` (the thesis's own limits are
|ΔN| <= 5 rpm/s and |ΔF| <= 0.1 kg/h per second, ch. 6; the bridge's are its own, looser or
equal).  ``Δt_max`` caps one step, so a late tick cannot produce a jump either.

States::

    UNSYNCED --sync(device value)--> LOCAL | REMOTE_WAITING | OUT_OF_BOUNDS
    LOCAL: the output tracks the device (bumpless transfer to remote)
    OUT_OF_BOUNDS: the device sits below low at a take-over: nothing is written until it is in
    REMOTE_WAITING --command--> REMOTE_ACTIVE
    REMOTE_* --no command for watchdog_timeout_s--> WATCHDOG_HOLD | WATCHDOG_RAMP
    WATCHDOG_* --valid command--> REMOTE_ACTIVE (ramping from the held value)

``WATCHDOG_HOLD`` keeps the last output; ``WATCHDOG_RAMP`` moves it to ``safe_value`` within
the rate limit.  Without a command (``REMOTE_WAITING``, ``WATCHDOG_HOLD``) the goal is the
*held* value: the last output the guard chose itself.

Two ways the device's value enters the output:

- :meth:`CommandGuard.sync` (take-over: start-up, reconnect, local tracking) adopts it as the
  guard's own.  In remote mode a value above ``high`` is clamped to ``high`` (written at once:
  returning inside the bounds is the safety action and may be a step); a value below ``low``
  is not taken over (``OUT_OF_BOUNDS``, nothing written) until a later sync finds it inside,
  because a stopped or slowed machine must not be started by a bridge that connects.
- :meth:`CommandGuard.restore` (a foreign write: the device holds what the guard did not
  write) continues from it clamped into ``[low, high]`` but keeps the goal, so the output
  returns to the controller's command (or the held value) within the rate limit.

The guard is a plain state machine (no threads, no clock): the caller passes the time ``now``
in seconds of a monotonic clock.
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
        self._hold: float | None = None
        self._restoring = False
        self.counters: dict[str, int] = {
            'accepted': 0, 'clamped': 0, 'rejected': 0, 'ignored_local': 0,
            'watchdog_trips': 0, 'watchdog_recoveries': 0, 'rate_limited_steps': 0,
            'resyncs': 0, 'out_of_bounds_steps': 0, 'clamped_syncs': 0, 'restores': 0,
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

    @property
    def goal(self) -> float | None:
        """Where the output is moving to, engineering units (None: nothing is written)."""
        if self._y is None or not self._remote or not self._inside(self._y):
            return None
        return self._goal()

    @property
    def restoring(self) -> bool:
        """Whether the output is on its way back after :meth:`restore` or a clamped sync."""
        return self._restoring

    def _inside(self, y: float) -> bool:
        return self.settings.low <= y <= self.settings.high

    def _clamp(self, y: float) -> float:
        return min(max(y, self.settings.low), self.settings.high)

    def _goal(self) -> float:
        s = self.settings
        if self._tripped and s.on_timeout == 'ramp':
            return s.safe_value  # type: ignore[return-value]
        if self._tripped or self._target is None:
            return self._hold if self._hold is not None else self._y  # type: ignore[return-value]
        return self._target

    def command_age(self, now: float) -> float | None:
        """Seconds since the last accepted command (or since remote mode began)."""
        return None if self._t_cmd is None else now - self._t_cmd

    # -- inputs ---------------------------------------------------------------------------
    def sync(self, device_value: float, now: float) -> bool:
        """Set the output to the device's present value (start-up, reconnect, local tracking).

        In remote mode a value above ``high`` becomes ``high`` (counted in ``clamped_syncs``;
        the next :meth:`step` returns it, to be written at once); a value below ``low`` leaves
        the guard ``OUT_OF_BOUNDS``.  Returns False (and changes nothing) when
        ``device_value`` is not finite.
        """
        if not math.isfinite(device_value):
            return False
        if self._y is not None and self._remote:
            self.counters['resyncs'] += 1
        y = float(device_value)
        self._restoring = False
        if self._remote and y > self.settings.high:
            y = self.settings.high
            self.counters['clamped_syncs'] += 1
            self._restoring = True
        self._y = y
        self._hold = self._clamp(y)
        self._t_step = now
        if self._remote and self._t_cmd is None:
            self._t_cmd = now
        return True

    def restore(self, device_value: float, now: float) -> bool:
        """Continue from a value the device holds but the guard did not write (foreign write).

        The output becomes ``device_value`` clamped into ``[low, high]`` (the next
        :meth:`step` returns exactly that, to be written at once); the goal stays (the latest
        command, the held value or the watchdog's safe value), so later steps return to it
        within the rate limit.  Not synced yet: same as :meth:`sync`.  Returns False (and
        changes nothing) when ``device_value`` is not finite.
        """
        if not math.isfinite(device_value):
            return False
        if self._y is None or not self._remote:
            return self.sync(device_value, now)
        self._y = self._clamp(float(device_value))
        self._t_step = now
        self._restoring = True
        self.counters['restores'] += 1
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
        self._restoring = False
        self._hold = None if self._y is None else self._clamp(self._y)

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
        unsynced, local mode, or the device below the bounds at a take-over)."""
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
        goal = self._goal()
        dt = 0.0 if self._t_step is None else min(max(now - self._t_step, 0.0), s.max_step_dt_s)
        self._t_step = now
        max_delta = s.rate_limit_per_s * dt
        delta = goal - self._y
        if abs(delta) > max_delta:
            self._y += math.copysign(max_delta, delta)
            self.counters['rate_limited_steps'] += 1
        else:
            self._y = goal          # exactly: a restore ends when the goal is reached
            self._restoring = False
        if not self._restoring:
            # The held value follows the guard's own output, never a foreign value on its
            # way back, so a watchdog trip during a restore still returns to it.
            self._hold = self._y
        return self._y
