"""Playing designed sequences into the plant: rate limits, safe bands, abort to nominal.

The pure core of the excitation node (no ROS). :class:`ExcitationPlayer` is stepped with
the current time and the latest controlled-variable values and returns the commands to
send. Commands move towards the sequence's current value at most ``rate_limit`` units per
second and stay inside ``[lower, upper]``, so an actuator never jumps. On :meth:`abort`
(Ctrl-C, service call) or when a controlled variable leaves its safe band, every command
ramps back to its nominal value within the same rate limits. After the sequence the
commands ramp back to nominal as well (unless ``return_to_nominal`` is off).

States: ``idle`` -> ``playing`` -> ``returning`` -> ``done``; any active state ->
``aborting`` -> ``aborted``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from .excitation_design import ExcitationSequence

__all__ = ['ChannelPlan', 'ExcitationPlayer', 'PlayerStep', 'SafeBand']

IDLE, PLAYING, RETURNING, DONE, ABORTING, ABORTED = (
    'idle', 'playing', 'returning', 'done', 'aborting', 'aborted')


def _finite(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f'{name} must be finite, got {value!r}')
    return value


@dataclass(frozen=True)
class ChannelPlan:
    """One manipulated variable to excite.

    Attributes
    ----------
    topic : str
        Command topic, e.g. ``drive/screw_speed/command``.
    sequence : ExcitationSequence
        Values in the command's units.
    nominal : float
        Value to return to (units of the command).
    rate_limit : float
        Largest change per second (units/s), e.g. 5 rpm/s, 0.1 kg/h per s.
    lower, upper : float
        Hard limits of the command; every sequence value must lie inside.
    """

    topic: str
    sequence: ExcitationSequence
    nominal: float
    rate_limit: float
    lower: float
    upper: float

    def __post_init__(self) -> None:
        if not self.topic:
            raise ValueError('topic must not be empty')
        lo = _finite('lower', self.lower)
        hi = _finite('upper', self.upper)
        if not lo < hi:
            raise ValueError(f'{self.topic}: lower must be < upper, got {lo}, {hi}')
        nom = _finite('nominal', self.nominal)
        if not lo <= nom <= hi:
            raise ValueError(f'{self.topic}: nominal {nom} outside [{lo}, {hi}]')
        rate = _finite('rate_limit', self.rate_limit)
        if rate <= 0.0:
            raise ValueError(f'{self.topic}: rate_limit must be > 0, got {rate}')
        try:
            self.sequence.check_bounds(lo, hi)
        except ValueError as exc:
            raise ValueError(f'{self.topic}: sequence {exc}') from None


@dataclass(frozen=True)
class SafeBand:
    """A controlled variable that must stay in ``[low, high]`` during the experiment."""

    topic: str
    low: float
    high: float

    def __post_init__(self) -> None:
        if not _finite('low', self.low) < _finite('high', self.high):
            raise ValueError(f'{self.topic}: safe band low must be < high, got '
                             f'{self.low}, {self.high}')

    def violation(self, value: float | None) -> str | None:
        """Reason the value breaks the band (None: fine or not yet measured)."""
        if value is None:
            return None
        if not math.isfinite(value):
            return f'{self.topic} is not finite ({value})'
        if not self.low <= value <= self.high:
            return f'{self.topic} = {value:.6g} left its safe band [{self.low:g}, {self.high:g}]'
        return None


@dataclass(frozen=True)
class PlayerStep:
    """What to do now: the commands, the progress (0-1), the state and the reason."""

    commands: dict[str, float]
    targets: dict[str, float]
    progress: float
    state: str
    reason: str
    value_index: int


class ExcitationPlayer:
    """Time-stepped player of one or more :class:`ChannelPlan` (see module docstring).

    Parameters
    ----------
    channels : sequence of ChannelPlan
    safe_bands : sequence of SafeBand
    return_to_nominal : bool
        Ramp back to nominal after the sequence (else hold the last value and finish).
    tolerance : float
        Relative closeness to nominal that counts as "back" (fraction of the range).
    """

    def __init__(self, channels: Sequence[ChannelPlan], safe_bands: Sequence[SafeBand] = (),
                 *, return_to_nominal: bool = True, tolerance: float = 1e-9) -> None:
        if not channels:
            raise ValueError('channels must not be empty')
        topics = [c.topic for c in channels]
        if len(set(topics)) != len(topics):
            raise ValueError(f'duplicate command topics {topics}')
        self.channels = tuple(channels)
        self.safe_bands = tuple(safe_bands)
        self.return_to_nominal = return_to_nominal
        self.tolerance = tolerance
        self.state = IDLE
        self.reason = ''
        self.t_start: float | None = None
        self._t_last: float | None = None
        self.commands: dict[str, float] = {}
        self.duration_s = max(c.sequence.duration_s for c in channels)

    @property
    def active(self) -> bool:
        return self.state in (PLAYING, RETURNING, ABORTING)

    @property
    def finished(self) -> bool:
        return self.state in (DONE, ABORTED)

    def start(self, t: float, initial: Mapping[str, float] | None = None) -> None:
        """Start at time ``t`` (s) from the current commands (default: nominal).

        ``initial`` values outside the limits are clamped into them first.
        """
        if self.state != IDLE:
            raise RuntimeError(f'cannot start: player is {self.state}')
        t = _finite('t', t)
        initial = dict(initial or {})
        for c in self.channels:
            v = initial.get(c.topic)
            v = c.nominal if v is None or not math.isfinite(v) else float(v)
            self.commands[c.topic] = min(max(v, c.lower), c.upper)
        self.t_start = t
        self._t_last = t
        self.state = PLAYING

    def abort(self, reason: str) -> None:
        """Ramp every command back to nominal (no effect once finished or aborting)."""
        if self.state in (PLAYING, RETURNING, IDLE):
            if self.state == IDLE:
                self.state = ABORTED
            else:
                self.state = ABORTING
            self.reason = reason

    def halt(self, reason: str) -> None:
        """Stop at once without a ramp (another controller has taken the commands)."""
        if not self.finished:
            self.state = ABORTED
            self.reason = reason

    def _targets(self, elapsed: float) -> dict[str, float]:
        if self.state == PLAYING:
            return {c.topic: c.sequence.value_at(elapsed) for c in self.channels}
        return {c.topic: c.nominal for c in self.channels}

    def step(self, t: float, cv: Mapping[str, float | None] | None = None) -> PlayerStep:
        """Advance to time ``t`` (s) with the latest controlled variables ``cv``.

        Raises
        ------
        RuntimeError
            Called before :meth:`start`.
        """
        if self.t_start is None:
            raise RuntimeError('step() before start()')
        t = _finite('t', t)
        dt = max(0.0, t - (self._t_last if self._t_last is not None else t))
        self._t_last = max(t, self._t_last or t)
        elapsed = t - self.t_start
        if self.state in (PLAYING, RETURNING):
            for band in self.safe_bands:
                why = band.violation((cv or {}).get(band.topic))
                if why:
                    self.abort(why)
                    break
        if self.state == PLAYING and elapsed >= self.duration_s:
            if self.return_to_nominal:
                self.state = RETURNING
            else:
                self.state = DONE
        targets = self._targets(elapsed)
        if self.state in (PLAYING, RETURNING, ABORTING):
            for c in self.channels:
                cur = self.commands[c.topic]
                limit = c.rate_limit * dt
                goal = min(max(targets[c.topic], c.lower), c.upper)
                self.commands[c.topic] = cur + max(-limit, min(limit, goal - cur))
            if self.state in (RETURNING, ABORTING) and all(
                    abs(self.commands[c.topic] - c.nominal) <= self.tolerance *
                    (c.upper - c.lower) for c in self.channels):
                for c in self.channels:
                    self.commands[c.topic] = c.nominal
                self.state = DONE if self.state == RETURNING else ABORTED
        progress = 1.0 if self.state == DONE else min(1.0, max(0.0, elapsed / self.duration_s))
        hold = self.channels[0].sequence.hold_s
        index = min(int(max(elapsed, 0.0) // hold), self.channels[0].sequence.n_values - 1)
        return PlayerStep(dict(self.commands), targets, progress, self.state, self.reason, index)

    def ramp_time_s(self) -> float:
        """Time the slowest channel needs to go from its current command to nominal (s)."""
        return max((abs(self.commands.get(c.topic, c.nominal) - c.nominal) / c.rate_limit
                    for c in self.channels), default=0.0)

    def metadata(self) -> dict[str, Any]:
        """JSON-ready description of the experiment (sequences, limits, bands, state)."""
        return {
            'schema': 'tse-excitation-run/1',
            'state': self.state, 'reason': self.reason, 't_start_s': self.t_start,
            'duration_s': self.duration_s, 'return_to_nominal': self.return_to_nominal,
            'channels': [{'topic': c.topic, 'nominal': c.nominal, 'rate_limit': c.rate_limit,
                          'lower': c.lower, 'upper': c.upper, 'sequence': c.sequence.to_dict()}
                         for c in self.channels],
            'safe_bands': [{'topic': b.topic, 'low': b.low, 'high': b.high}
                           for b in self.safe_bands],
        }
