"""Run-time plant events (THESIS.md section 6 disturbances and equipment faults).

Each event is a small frozen dataclass; ``KIND`` is the name used by the ROS services
(``~/event/<kind>``) and by :func:`event_from_dict`.  Inject one with
``ExtruderPlant.inject(event)``; every event that happens is recorded as an
:class:`EventRecord` in ``ExtruderPlant.events_log``.

=================  ===============================  ==============================================
kind               event                            effect
=================  ===============================  ==============================================
``polypropylene``  ``PolypropyleneAddition``        PP mass fraction ``magnitude`` enters with the
                   ``(magnitude, duration_s)``      feed for ``duration_s`` s; it passes the
                                                    residence-time distribution (mean 98 s): T_m
                                                    falls, P_m rises, then both recover.
``bulk_density``   ``BulkDensityChange(factor)``    the feeder delivers ``factor`` x the set mass
                                                    rate (unmeasured: the feeder keeps reporting
                                                    its set-point response); 1.0 restores.
``die_blockage``   ``DieBlockage(pressure_jump_psi  P_m (and A/B pressures, torque) jump by
                   , duration_s=None)``             ``pressure_jump_psi`` with a fast lag, for
                                                    ``duration_s`` s or until replaced (None =
                                                    permanent); a jump of 0 clears.
``sensor_fault``   ``SensorFault(channel_topic,     ``'stuck'`` holds the last value, ``'nan'``
                   mode, duration_s=None)``         publishes NaN, ``'dropout'`` publishes nothing
                                                    (None); ``'clear'`` ends the channel's fault.
``feeder_fault``   ``FeederFault(mode)``            ``'stall'``: the feeder delivers (and reports)
                                                    0 kg/h; ``'clear'`` ends it.
``drive_fault``    ``DriveFault(mode)``             ``'trip'``: the drive trips (screw ramps to 0,
                                                    feeder interlocked); ``'clear'`` resets a trip
                                                    (also a torque trip).
=================  ===============================  ==============================================
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Mapping, Union

from tse_sim.profile import TOPICS

__all__ = [
    'BulkDensityChange', 'DieBlockage', 'DriveFault', 'EVENT_KINDS', 'EventRecord',
    'EventSchedule', 'FeederFault', 'PlantEvent', 'PolypropyleneAddition',
    'SENSOR_FAULT_MODES', 'SensorFault', 'event_detail', 'event_from_dict',
]


def _finite_number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f'{name} must be a finite number, got {v!r}')
    return float(v)


def _optional_duration(name: str, v: Any) -> float | None:
    if v is None:
        return None
    d = _finite_number(name, v)
    if d <= 0.0:
        raise ValueError(f'{name} must be > 0 s or None (permanent), got {v!r}')
    return d


@dataclass(frozen=True)
class PolypropyleneAddition:
    """A handful of polypropylene (MI 30) added to the feed (thesis ch. 6 disturbance run).

    Attributes
    ----------
    magnitude : float
        PP mass fraction of the feed while it is added, in (0, 1].
    duration_s : float
        How long it is added, s, > 0.
    """

    KIND: ClassVar[str] = 'polypropylene'
    magnitude: float = 0.5
    duration_s: float = 20.0

    def __post_init__(self) -> None:
        m = _finite_number('magnitude', self.magnitude)
        if not 0.0 < m <= 1.0:
            raise ValueError(f'magnitude must be in (0, 1] (PP mass fraction), got {m!r}')
        d = _finite_number('duration_s', self.duration_s)
        if d <= 0.0:
            raise ValueError(f'duration_s must be > 0, got {d!r}')


@dataclass(frozen=True)
class BulkDensityChange:
    """Feed bulk-density change: delivered mass rate = ``factor`` x set-point.

    Attributes
    ----------
    factor : float
        Ratio delivered / set mass rate, in [0.5, 1.5]; 1.0 restores normal feeding.
    """

    KIND: ClassVar[str] = 'bulk_density'
    factor: float = 1.0

    def __post_init__(self) -> None:
        f = _finite_number('factor', self.factor)
        if not 0.5 <= f <= 1.5:
            raise ValueError(f'factor must be in [0.5, 1.5], got {f!r}')


@dataclass(frozen=True)
class DieBlockage:
    """Partial die blockage: a jump of the die resistance, seen as a pressure jump.

    Attributes
    ----------
    pressure_jump_psi : float
        Added die pressure, psi, in [0, 5000]; 0 clears a blockage.
    duration_s : float or None
        Seconds until it clears by itself, or None (permanent until replaced).
    """

    KIND: ClassVar[str] = 'die_blockage'
    pressure_jump_psi: float = 100.0
    duration_s: float | None = None

    def __post_init__(self) -> None:
        p = _finite_number('pressure_jump_psi', self.pressure_jump_psi)
        if not 0.0 <= p <= 5000.0:
            raise ValueError(f'pressure_jump_psi must be in [0, 5000] psi, got {p!r}')
        _optional_duration('duration_s', self.duration_s)


SENSOR_FAULT_MODES = ('stuck', 'nan', 'dropout', 'clear')


@dataclass(frozen=True)
class SensorFault:
    """A sensor fault on one measurement topic.

    Attributes
    ----------
    channel_topic : str
        A measurement topic of common.md (e.g. ``'die/melt_pressure'``), or ``'*'`` with
        ``mode='clear'`` to clear all sensor faults.
    mode : str
        ``'stuck'``, ``'nan'``, ``'dropout'`` or ``'clear'``.
    duration_s : float or None
        Seconds until the fault clears by itself, or None (until cleared).
    """

    KIND: ClassVar[str] = 'sensor_fault'
    channel_topic: str = 'die/melt_pressure'
    mode: str = 'stuck'
    duration_s: float | None = None

    def __post_init__(self) -> None:
        if self.mode not in SENSOR_FAULT_MODES:
            raise ValueError(f'mode must be one of {SENSOR_FAULT_MODES}, got {self.mode!r}')
        if self.channel_topic not in TOPICS and not (
                self.channel_topic == '*' and self.mode == 'clear'):
            raise ValueError(f'channel_topic must be one of {list(TOPICS)} (or "*" with mode '
                             f'"clear"), got {self.channel_topic!r}')
        _optional_duration('duration_s', self.duration_s)


@dataclass(frozen=True)
class FeederFault:
    """Feeder fault: ``'stall'`` (delivers 0 kg/h) or ``'clear'``."""

    KIND: ClassVar[str] = 'feeder_fault'
    mode: str = 'stall'

    def __post_init__(self) -> None:
        if self.mode not in ('stall', 'clear'):
            raise ValueError(f"mode must be 'stall' or 'clear', got {self.mode!r}")


@dataclass(frozen=True)
class DriveFault:
    """Drive fault: ``'trip'`` (screw stops, feeder interlocked) or ``'clear'`` (reset)."""

    KIND: ClassVar[str] = 'drive_fault'
    mode: str = 'trip'

    def __post_init__(self) -> None:
        if self.mode not in ('trip', 'clear'):
            raise ValueError(f"mode must be 'trip' or 'clear', got {self.mode!r}")


PlantEvent = Union[PolypropyleneAddition, BulkDensityChange, DieBlockage, SensorFault,
                   FeederFault, DriveFault]

#: Event classes by service kind name.
EVENT_KINDS: dict[str, type] = {
    cls.KIND: cls for cls in (PolypropyleneAddition, BulkDensityChange, DieBlockage,
                              SensorFault, FeederFault, DriveFault)
}


def event_from_dict(kind: str, params: Mapping[str, Any] | None = None) -> PlantEvent:
    """Build an event from its kind name and a parameter mapping.

    Parameters
    ----------
    kind : str
        One of :data:`EVENT_KINDS` (``'polypropylene'``, ``'bulk_density'``,
        ``'die_blockage'``, ``'sensor_fault'``, ``'feeder_fault'``, ``'drive_fault'``).
    params : mapping, optional
        Field values; missing fields take the dataclass defaults.  A ``duration_s`` <= 0 is
        read as None (permanent), so that a ROS double parameter can express it.

    Raises
    ------
    ValueError
        Unknown kind, unknown field, or a field value out of range (message names it).
    """
    try:
        cls = EVENT_KINDS[kind]
    except (KeyError, TypeError):
        raise ValueError(f'unknown event kind {kind!r}; expected one of '
                         f'{sorted(EVENT_KINDS)}') from None
    params = dict(params or {})
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(params) - names)
    if unknown:
        raise ValueError(f'{kind}: unknown field(s) {unknown}; expected {sorted(names)}')
    if 'duration_s' in params and cls in (DieBlockage, SensorFault):
        d = params['duration_s']
        if isinstance(d, (int, float)) and not isinstance(d, bool) and d <= 0.0:
            params['duration_s'] = None
    try:
        return cls(**params)
    except ValueError as exc:
        raise ValueError(f'{kind}: {exc}') from None


@dataclass(frozen=True)
class EventRecord:
    """One thing that happened in the plant.

    Attributes
    ----------
    time_s : float
        Plant time at which it took effect, s.
    kind : str
        Event kind (``'polypropylene'``...) or a plant-generated kind: ``'drive_trip'``,
        ``'bad_command'``, ``'event_end'``, ``'clear_all'``, ``'reset'``.
    detail : dict
        JSON-serialisable details (fields of the event, reason, values).
    """

    time_s: float
    kind: str
    detail: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-serialisable dict (``{'time_s', 'kind', 'detail'}``)."""
        return {'time_s': self.time_s, 'kind': self.kind, 'detail': dict(self.detail)}


def event_detail(event: PlantEvent) -> dict[str, Any]:
    """Fields of an event as a plain dict."""
    return {f.name: getattr(event, f.name) for f in fields(event)}


class EventSchedule:
    """Events waiting for their time (stable for equal times: first added, first applied)."""

    def __init__(self) -> None:
        self._times: list[float] = []
        self._events: list[PlantEvent] = []

    def add(self, time_s: float, event: PlantEvent) -> None:
        """Schedule ``event`` at plant time ``time_s``."""
        t = _finite_number('time_s', time_s)
        i = bisect.bisect_right(self._times, t)
        self._times.insert(i, t)
        self._events.insert(i, event)

    def pop_due(self, time_s: float) -> list[PlantEvent]:
        """Remove and return the events with time <= ``time_s``, in order."""
        i = bisect.bisect_right(self._times, time_s + 1e-9)
        due = self._events[:i]
        del self._times[:i]
        del self._events[:i]
        return due

    def clear(self) -> None:
        """Drop every pending event."""
        self._times.clear()
        self._events.clear()

    def __len__(self) -> int:
        return len(self._times)
