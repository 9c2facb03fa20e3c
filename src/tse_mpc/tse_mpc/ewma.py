"""Exponentially weighted moving average filter (thesis eq. 4.10-4.12).

.. math::

    y_f(k) = \\alpha\\, y_r(k) + (1 - \\alpha)\\, y_f(k-1), \\qquad
    \\alpha = \\frac{t_s}{\\tau_f + t_s}

with ``tau_f`` below a tenth of the dominant time constant. Thesis defaults at 10 Hz:
``alpha = 0.03`` for the die melt pressure (ch. 4), melt temperature unfiltered
(``alpha = 1``); ch. 5 used 0.01 for both.

The filter initialises on its first accepted sample (``y_f = y_r``, no start-up transient),
holds its output on a NaN/inf or out-of-band sample without touching its state, and reports
why.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

__all__ = ['alpha_from_time_constant', 'EwmaSettings', 'EwmaSample', 'EwmaFilter',
           'THESIS_ALPHA']

#: Thesis ch. 4 defaults at 10 Hz, keyed by topic (``die/melt_temperature`` unfiltered).
THESIS_ALPHA = {'die/melt_pressure': 0.03, 'die/melt_temperature': 1.0}


def alpha_from_time_constant(tau_f_s: float, sample_time_s: float) -> float:
    """Smoothing factor ``alpha = t_s / (tau_f + t_s)`` (eq. 4.11).

    Parameters
    ----------
    tau_f_s : float
        Filter time constant, s (>= 0; 0 gives alpha = 1, no filtering).
    sample_time_s : float
        Sample time, s (> 0).

    Raises
    ------
    ValueError
        Negative/non-finite ``tau_f_s`` or non-positive ``sample_time_s``.
    """
    if not (math.isfinite(tau_f_s) and tau_f_s >= 0.0):
        raise ValueError(f'tau_f_s: must be finite and >= 0, got {tau_f_s}')
    if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
        raise ValueError(f'sample_time_s: must be finite and > 0, got {sample_time_s}')
    return sample_time_s / (tau_f_s + sample_time_s)


def _check_alpha(alpha: float) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, (int, float)):
        raise ValueError(f'alpha: expected a number, got {alpha!r}')
    alpha = float(alpha)
    if not (math.isfinite(alpha) and 0.0 < alpha <= 1.0):
        raise ValueError(f'alpha: must be in (0, 1], got {alpha}')
    return alpha


@dataclass(frozen=True)
class EwmaSettings:
    """Either ``alpha`` directly or ``tau_f_s`` with ``sample_time_s`` (eq. 4.11).

    Parameters
    ----------
    alpha : float, optional
        Smoothing factor in (0, 1]; 1 passes the input through.
    tau_f_s : float, optional
        Filter time constant, s.
    sample_time_s : float
        Sample time of the input, s (0.1 s at 10 Hz).
    """

    alpha: float | None = None
    tau_f_s: float | None = None
    sample_time_s: float = 0.1

    def __post_init__(self) -> None:
        if (self.alpha is None) == (self.tau_f_s is None):
            raise ValueError('alpha/tau_f_s: give exactly one of them')
        if self.alpha is not None:
            _check_alpha(self.alpha)
        else:
            alpha_from_time_constant(self.tau_f_s, self.sample_time_s)
        if not (math.isfinite(self.sample_time_s) and self.sample_time_s > 0.0):
            raise ValueError(f'sample_time_s: must be > 0, got {self.sample_time_s}')

    @property
    def effective_alpha(self) -> float:
        """The smoothing factor these settings give."""
        if self.alpha is not None:
            return float(self.alpha)
        return alpha_from_time_constant(self.tau_f_s, self.sample_time_s)


@dataclass(frozen=True)
class EwmaSample:
    """Result of one :meth:`EwmaFilter.step`.

    ``value`` is the filter output (NaN until the first accepted sample); ``accepted`` tells
    whether the raw sample entered the state; ``reason`` explains a rejection.
    """

    value: float
    accepted: bool
    reason: str = ''


class EwmaFilter:
    """One EWMA channel.

    Parameters
    ----------
    alpha : float
        Smoothing factor in (0, 1].
    valid_range : tuple of float, optional
        ``(low, high)``: samples outside are rejected like NaN (engineering units).
    """

    def __init__(self, alpha: float, valid_range: tuple[float, float] | None = None) -> None:
        self._alpha = _check_alpha(alpha)
        if valid_range is not None:
            lo, hi = (float(v) for v in valid_range)
            if not lo < hi:
                raise ValueError(f'valid_range: need low < high, got {valid_range}')
            valid_range = (lo, hi)
        self.valid_range = valid_range
        self._value = math.nan
        self._last_stamp: float | None = None
        self.rejected = 0
        self.accepted = 0

    @property
    def alpha(self) -> float:
        """Current smoothing factor."""
        return self._alpha

    def set_alpha(self, alpha: float) -> None:
        """Change the smoothing factor live (the state is kept)."""
        self._alpha = _check_alpha(alpha)

    @property
    def initialised(self) -> bool:
        """True once a sample was accepted (since construction or :meth:`reset`)."""
        return not math.isnan(self._value)

    @property
    def value(self) -> float:
        """Current output (NaN before the first accepted sample)."""
        return self._value

    @property
    def last_stamp(self) -> float | None:
        """Time stamp (s) of the last accepted sample, None if none."""
        return self._last_stamp

    def reset(self) -> None:
        """Forget the state; the next accepted sample re-initialises the output."""
        self._value = math.nan
        self._last_stamp = None

    def step(self, raw: float, stamp_s: float | None = None) -> EwmaSample:
        """Filter one raw sample (eq. 4.10); ``stamp_s`` (s) feeds :meth:`is_stale`."""
        try:
            x = float(raw)
        except (TypeError, ValueError):
            x = math.nan
        reason = ''
        if not math.isfinite(x):
            reason = f'input not finite ({raw!r}): output held'
        elif self.valid_range is not None and not (self.valid_range[0] <= x
                                                   <= self.valid_range[1]):
            reason = f'input {x:.6g} outside {self.valid_range}: output held'
        if reason:
            self.rejected += 1
            return EwmaSample(self._value, False, reason)
        if math.isnan(self._value):
            self._value = x
        else:
            self._value = self._alpha * x + (1.0 - self._alpha) * self._value
        self._last_stamp = stamp_s
        self.accepted += 1
        return EwmaSample(self._value, True)

    def is_stale(self, now_s: float, timeout_s: float) -> bool:
        """True when no sample was accepted within ``timeout_s`` before ``now_s``."""
        if self._last_stamp is None:
            return True
        return now_s - self._last_stamp > timeout_s
