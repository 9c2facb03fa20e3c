"""Screening of one value read from the PLC: status code, source timestamp, number, range.

A value is published only when its OPC UA status is Good (Uncertain optionally), it carries a
source timestamp that is newer than the previous accepted one, not in the future beyond the
allowed clock skew and not older than ``max_age_s``, and its scaled value is a finite number
inside the tag's plausibility range.  Anything else is dropped with a
:class:`~tse_drivers.scaling.Reject` reason that the bridge counts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from tse_drivers.interface import DriverConfigError
from tse_drivers.scaling import LinearScale, Reject, ValidRange, check_value

__all__ = ['ScreenSettings', 'status_severity', 'screen_value']


@dataclass(frozen=True)
class ScreenSettings:
    """Acceptance rules of PLC values.

    Parameters
    ----------
    max_clock_skew_s : float
        A source timestamp may lead the bridge's clock by this much, s (>= 0).
    max_age_s : float
        A source timestamp older than this at arrival is dropped, s (> 0).
    require_source_timestamp : bool
        Drop values without a source timestamp (else the arrival time is used).
    accept_uncertain : bool
        Publish values whose status is Uncertain.
    """

    max_clock_skew_s: float = 1.0
    max_age_s: float = 2.0
    require_source_timestamp: bool = True
    accept_uncertain: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_clock_skew_s) and self.max_clock_skew_s >= 0.0):
            raise DriverConfigError(f'max_clock_skew_s must be >= 0, got {self.max_clock_skew_s}')
        if not (math.isfinite(self.max_age_s) and self.max_age_s > 0.0):
            raise DriverConfigError(f'max_age_s must be > 0, got {self.max_age_s}')


def status_severity(code: int) -> str:
    """'good', 'uncertain' or 'bad' from the two top bits of an OPC UA StatusCode."""
    top = (int(code) >> 30) & 0b11
    return {0: 'good', 1: 'uncertain'}.get(top, 'bad')


def screen_value(raw: object, status_code: int, source_time: float | None, now: float,
                 last_source_time: float | None, scale: LinearScale, valid: ValidRange,
                 settings: ScreenSettings) -> tuple[float | None, float | None, str | None]:
    """Screen one PLC value.

    Parameters
    ----------
    raw : object
        Raw value of the variant (None when the server sent none).
    status_code : int
        OPC UA StatusCode value.
    source_time : float or None
        Source timestamp, POSIX seconds.
    now : float
        Arrival time, POSIX seconds (same clock family as the timestamps).
    last_source_time : float or None
        Source timestamp of the previous accepted value of the tag.
    scale, valid
        The tag's scaling and plausibility range.
    settings : ScreenSettings
        The rules.

    Returns
    -------
    (value, time, reason)
        Engineering value and its timestamp with ``reason`` None, or (None, None, reason).
    """
    sev = status_severity(status_code)
    if sev == 'bad':
        return None, None, Reject.BAD_STATUS
    if sev == 'uncertain' and not settings.accept_uncertain:
        return None, None, Reject.UNCERTAIN_STATUS
    if source_time is None:
        if settings.require_source_timestamp:
            return None, None, Reject.NO_TIMESTAMP
        source_time = now
    if source_time > now + settings.max_clock_skew_s:
        return None, None, Reject.FUTURE_TIMESTAMP
    if now - source_time > settings.max_age_s:
        return None, None, Reject.OLD_TIMESTAMP
    if last_source_time is not None and source_time <= last_source_time:
        return None, None, Reject.REPEATED_TIMESTAMP
    value, reason = check_value(raw)
    if reason:
        return None, None, reason
    eng, reason = check_value(scale.to_engineering(value), valid)
    if reason:
        return None, None, reason
    return eng, source_time, None
