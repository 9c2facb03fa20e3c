"""Raw device values to engineering units and back, and the validity check of a value.

A device holds a raw number ``r`` (a PLC integer in tenths of a degree, a percentage of the
rated torque, a float in the device's unit); the bridge publishes ``y = scale * r + offset``
in the unit of the interface table and writes commands with the inverse.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from tse_drivers.interface import DriverConfigError

__all__ = ['LinearScale', 'ValidRange', 'Reject', 'check_value']


class Reject:
    """Reason codes of a dropped value (also the keys of the bridges' error counters)."""

    NOT_A_NUMBER = 'not_a_number'
    NAN = 'nan'
    INFINITE = 'infinite'
    OUT_OF_RANGE = 'out_of_range'
    BAD_STATUS = 'bad_status'
    UNCERTAIN_STATUS = 'uncertain_status'
    NO_TIMESTAMP = 'no_source_timestamp'
    FUTURE_TIMESTAMP = 'future_timestamp'
    OLD_TIMESTAMP = 'old_timestamp'
    REPEATED_TIMESTAMP = 'repeated_timestamp'


@dataclass(frozen=True)
class LinearScale:
    """Engineering value ``y = scale * raw + offset``.

    Parameters
    ----------
    scale : float
        Engineering units per raw unit (finite, non-zero).
    offset : float
        Engineering value at raw 0 (finite).
    """

    scale: float = 1.0
    offset: float = 0.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.scale) and self.scale != 0.0):
            raise DriverConfigError(f'scale must be finite and non-zero, got {self.scale!r}')
        if not math.isfinite(self.offset):
            raise DriverConfigError(f'offset must be finite, got {self.offset!r}')

    def to_engineering(self, raw: float) -> float:
        """Engineering value of a raw device value."""
        return self.scale * float(raw) + self.offset

    def to_raw(self, value: float) -> float:
        """Raw device value of an engineering value (the inverse of :meth:`to_engineering`)."""
        return (float(value) - self.offset) / self.scale


@dataclass(frozen=True)
class ValidRange:
    """Inclusive plausibility range of an engineering value.

    Parameters
    ----------
    low, high : float
        Bounds in the engineering unit, ``low <= high``; values outside are dropped.
    """

    low: float
    high: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            raise DriverConfigError(f'range bounds must be finite, got [{self.low}, {self.high}]')
        if self.low > self.high:
            raise DriverConfigError(f'range low {self.low} is above high {self.high}')

    def contains(self, value: float) -> bool:
        """Whether ``low <= value <= high``."""
        return self.low <= value <= self.high


def check_value(value: object, valid: ValidRange | None = None) -> tuple[float | None, str | None]:
    """Screen one engineering value.

    Parameters
    ----------
    value : object
        The decoded value (a bool, an int, a float or anything a device may send).
    valid : ValidRange, optional
        Plausibility range; no range check when None.

    Returns
    -------
    (float or None, str or None)
        The value as float and None, or None and the :class:`Reject` reason.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return None, Reject.NOT_A_NUMBER
    v = float(value)
    if math.isnan(v):
        return None, Reject.NAN
    if math.isinf(v):
        return None, Reject.INFINITE
    if valid is not None and not valid.contains(v):
        return None, Reject.OUT_OF_RANGE
    return v, None
