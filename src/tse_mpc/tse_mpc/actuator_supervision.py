"""Supervision of the actuators a controller drives: envelope, reference, following, writers.

A DCS does four things at a controller's outputs that the control law itself does not:

* **Engineering envelope.** Absolute bounds and rate of each actuator from the machine's data
  (ZSK-25: do not run above 200 rpm, THESIS.md ch. 3), fixed at start. The live limits of a
  controller may move only inside it, and a live tightening is always accepted: the controller
  then returns inside at the rate limit (:class:`ActuatorEnvelope`).
* **Reference of the bumpless start.** AUTO starts from the last command actually sent to the
  actuator, never from a measurement: the drive of the ZSK-25 turns about 1 rpm above its
  command, and a wrong speed reading must not become a command. The reference is the
  actuator's own read-back of its set-point when fresh (a bridge or the simulator publishes
  it), else the last command seen on the command topic (the operator's, in MANUAL)
  (:meth:`ActuatorMonitor.reference`).
* **Following.** In AUTO the measured actuator must follow the command, beyond its known
  offset and lag: a sustained discrepancy means a tripped drive, a stalled feeder or a second
  writer, and the controller must drop to tracking instead of winding up against it
  (:meth:`ActuatorMonitor.check_following`).
* **Foreign writers.** A command on the controller's own command topic that it did not
  publish, while in AUTO, is a second writer: counted and reported
  (:meth:`ActuatorMonitor.observed`).

Plain module (no ROS); the controller nodes are thin adapters around it.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math

__all__ = ['ActuatorEnvelope', 'FollowSettings', 'ActuatorMonitor', 'Reference']


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f'{name}: must be finite, got {value!r}')
    return v


@dataclass(frozen=True)
class ActuatorEnvelope:
    """Engineering envelope of one actuator, engineering units (read-only at run time).

    Parameters
    ----------
    name : str
        Parameter prefix of the actuator's live limits (``screw_speed``, ``feed_rate``).
    unit : str
        Engineering unit of the values (rpm, kg/h).
    minimum, maximum : float
        Absolute bounds of any command.
    max_rate_per_s : float
        Largest |d command / dt| any live setting may allow, unit per s.
    """

    name: str
    unit: str
    minimum: float
    maximum: float
    max_rate_per_s: float

    def __post_init__(self) -> None:
        lo = _finite(f'envelope.{self.name} minimum', self.minimum)
        hi = _finite(f'envelope.{self.name} maximum', self.maximum)
        rate = _finite(f'envelope.{self.name} rate', self.max_rate_per_s)
        if not lo < hi:
            raise ValueError(f'envelope.{self.name}: need minimum < maximum, got {lo:g} >= '
                             f'{hi:g} {self.unit}')
        if not rate > 0.0:
            raise ValueError(f'envelope.{self.name}: rate must be > 0, got {rate:g}')
        object.__setattr__(self, 'minimum', lo)
        object.__setattr__(self, 'maximum', hi)
        object.__setattr__(self, 'max_rate_per_s', rate)

    def violation(self, minimum: float, maximum: float, rate_per_s: float) -> str | None:
        """Why live limits ``[minimum, maximum]``, ``rate_per_s`` leave the envelope (or None)."""
        u = self.unit
        if minimum < self.minimum:
            return (f'{self.name} minimum {minimum:g} {u} lies below the engineering envelope '
                    f'{self.minimum:g} {u} (read-only, machine data)')
        if maximum > self.maximum:
            return (f'{self.name} maximum {maximum:g} {u} lies above the engineering envelope '
                    f'{self.maximum:g} {u} (read-only, machine data)')
        if rate_per_s > self.max_rate_per_s:
            return (f'{self.name} rate {rate_per_s:g} {u}/s exceeds the engineering envelope '
                    f'{self.max_rate_per_s:g} {u}/s (read-only, machine data)')
        return None


@dataclass(frozen=True)
class FollowSettings:
    """When an actuator counts as not following its command.

    Parameters
    ----------
    tolerance : float
        Largest |measured - expected| of a following actuator, engineering units, where
        expected is the command through the actuator's lag plus its learnt offset.
    timeout_s : float
        A discrepancy longer than this is a failure to follow (s); 0 switches the check off.
    lag_s : float
        First-order time constant of the actuator (s): the drive's or feeder's response.
    offset_time_constant_s : float
        Time constant of the learnt offset (measured - command while following), s.
    max_offset : float
        Largest offset that is learnt (engineering units): the ZSK-25 drive's is +1 rpm.
    """

    tolerance: float
    timeout_s: float
    lag_s: float = 0.5
    offset_time_constant_s: float = 30.0
    max_offset: float = 2.0

    def __post_init__(self) -> None:
        for name in ('tolerance', 'timeout_s', 'lag_s', 'offset_time_constant_s', 'max_offset'):
            v = _finite(name, getattr(self, name))
            if v < 0.0:
                raise ValueError(f'{name}: must be >= 0, got {v:g}')
            object.__setattr__(self, name, v)
        if self.tolerance <= 0.0:
            raise ValueError(f'tolerance: must be > 0, got {self.tolerance:g}')


@dataclass(frozen=True)
class Reference:
    """The command an actuator holds, and where that value came from."""

    value: float
    source: str         # 'read-back set-point' | 'last command sent'
    age_s: float


class ActuatorMonitor:
    """What one actuator was sent, holds and does.

    Parameters
    ----------
    name : str
        Actuator name for messages (``screw speed``).
    unit : str
        Engineering unit (rpm, kg/h).
    follow : FollowSettings
    memory : int
        How many of its own recent commands the controller remembers to tell them from a
        foreign writer's.
    """

    def __init__(self, name: str, unit: str, follow: FollowSettings, memory: int = 512) -> None:
        self.name, self.unit, self.follow = name, unit, follow
        self._own: deque[float] = deque(maxlen=memory)
        self._own_set: dict[float, int] = {}
        self._seen: tuple[float, float] | None = None         # (value, t) any command
        self._readback: tuple[float, float] | None = None     # (value, t)
        self.foreign_count = 0
        self.last_foreign: tuple[float, float] | None = None  # (value, t)
        self._expected: float | None = None                   # lagged command
        self._t_expected: float | None = None
        self.offset = 0.0
        self._off_since: float | None = None

    # -- what was sent and held -----------------------------------------------------------
    def sent(self, value: float) -> None:
        """The controller published ``value`` to this actuator."""
        if len(self._own) == self._own.maxlen:
            old = self._own[0]
            self._own_set[old] -= 1
            if not self._own_set[old]:
                del self._own_set[old]
        self._own.append(value)
        self._own_set[value] = self._own_set.get(value, 0) + 1

    def observed(self, value: float, t: float, auto: bool) -> bool:
        """A command ``value`` was seen on the command topic at ``t``; True if foreign.

        Foreign means: in AUTO and not one of the controller's own recent commands (an exact
        comparison: a message carries the double the controller published).
        """
        if not math.isfinite(value):
            foreign = auto
        else:
            self._seen = (float(value), t)
            foreign = auto and value not in self._own_set
        if foreign:
            self.foreign_count += 1
            self.last_foreign = (float(value), t)
        return foreign

    def readback(self, value: float, t: float) -> None:
        """The actuator reports it holds the set-point ``value`` at ``t``."""
        if math.isfinite(value):
            self._readback = (float(value), t)

    def reference(self, now: float, max_age_s: float) -> Reference | None:
        """The last command actually sent to the actuator, or None when unknown.

        The read-back set-point when younger than ``max_age_s`` (it is what the actuator
        follows, after any clamp of a bridge or device), else the last command seen on the
        command topic (whoever sent it, of any age: it was sent and nothing newer was).
        """
        if self._readback is not None and 0.0 <= now - self._readback[1] <= max_age_s:
            return Reference(self._readback[0], 'read-back set-point', now - self._readback[1])
        if self._seen is not None:
            return Reference(self._seen[0], 'last command sent', now - self._seen[1])
        return None

    def foreign_since(self, now: float, window_s: float) -> tuple[float, float] | None:
        """The last foreign command ``(value, t)`` if seen within ``window_s`` of ``now``."""
        if self.last_foreign is None or now - self.last_foreign[1] > window_s:
            return None
        return self.last_foreign

    # -- following --------------------------------------------------------------------------
    def restart(self) -> None:
        """Forget the lag state and the discrepancy timer (on every change of mode)."""
        self._expected = self._t_expected = None
        self._off_since = None

    def check_following(self, now: float, command: float, measured: float | None
                        ) -> str | None:
        """Update with the command in force and the measured actuator; the reason if failed.

        ``measured`` None (stale, missing) neither accuses nor clears. The expected value is
        the command through a first-order lag of ``lag_s`` plus the learnt offset; a
        discrepancy above ``tolerance`` for longer than ``timeout_s`` is a failure.
        """
        s = self.follow
        dt = 0.0
        if self._expected is None or self._t_expected is None:
            self._expected, self._t_expected = command, now
        else:
            dt = max(0.0, now - self._t_expected)
            a = 1.0 - math.exp(-dt / s.lag_s) if s.lag_s > 0.0 else 1.0
            self._expected += a * (command - self._expected)
            self._t_expected = now
        if measured is None or not math.isfinite(measured) or s.timeout_s <= 0.0:
            return None
        error = measured - self._expected - self.offset
        if abs(error) <= s.tolerance:
            self._off_since = None
            if s.offset_time_constant_s > 0.0:
                self.offset += error * (1.0 - math.exp(-dt / s.offset_time_constant_s))
                self.offset = max(-s.max_offset, min(s.max_offset, self.offset))
            return None
        if self._off_since is None or now < self._off_since:
            self._off_since = now
        lasted = now - self._off_since
        if lasted <= s.timeout_s:
            return None
        return (f'{self.name} does not follow its command: measured {measured:.4g} {self.unit}, '
                f'command {command:.4g} {self.unit} (expected {self._expected + self.offset:.4g}'
                f' +- {s.tolerance:g}) for {lasted:.1f} s (> {s.timeout_s:g} s): tripped, '
                'stalled or driven by another writer')
