"""Closed-loop performance metrics of a run (no ROS): IAE, ISE, settling, overshoot, limits.

Definitions (documented in the README's scenario table):

- IAE = ∫|r − y| dt and ISE = ∫(r − y)² dt over the evaluation window, sim seconds, with the
  measurement linearly resampled at 1 s (the controllers' sample time).
- Settling and recovery use the measurement smoothed by a centred moving average of
  ``smooth_s`` seconds (10 s by default), because the raw P_m carries ±10 psi of sensor noise:
  the settling time is the first time after the event from which the smoothed signal stays
  inside the band until the end of the run.
- Overshoot is the largest excursion of the smoothed signal beyond the new set-point, in % of
  the step size (0 when it never crosses).
- Steady-state error is the mean of r − y over the last ``final_window_s`` of the run (raw).
- Input checks count commands outside their bounds and moves beyond their rate limits, with a
  tolerance of 1e-6 of the unit for float round-off.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ['piecewise_reference', 'resample', 'moving_average', 'integral_errors',
           'settling_time', 'overshoot_percent', 'steady_state_error', 'CommandLimits',
           'command_checks', 'percentiles_ms']

TOL = 1e-6


def piecewise_reference(t_s: np.ndarray, initial: float,
                        changes: Sequence[tuple[float, float]]) -> np.ndarray:
    """Set-point at each time: ``initial`` then each ``(time_s, value)`` change, held."""
    r = np.full(np.shape(t_s), float(initial))
    for when, value in sorted(changes):
        r[np.asarray(t_s) >= when] = value
    return r


def resample(t_s: np.ndarray, y: np.ndarray, grid_s: np.ndarray) -> np.ndarray:
    """Linear interpolation of finite samples onto ``grid_s`` (NaN outside the data)."""
    t_s = np.asarray(t_s, float)
    y = np.asarray(y, float)
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return np.full(np.shape(grid_s), np.nan)
    return np.interp(grid_s, t_s[ok], y[ok], left=np.nan, right=np.nan)


def moving_average(y: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average over ``window`` samples (shorter at the ends)."""
    y = np.asarray(y, float)
    if window <= 1 or y.size == 0:
        return y.copy()
    kernel = np.ones(window)
    num = np.convolve(np.nan_to_num(y), kernel, mode='same')
    den = np.convolve(np.isfinite(y).astype(float), kernel, mode='same')
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(den > 0, num / den, np.nan)


def integral_errors(t_s: np.ndarray, r: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(IAE, ISE) by the trapezoidal rule over finite samples."""
    e = np.asarray(r, float) - np.asarray(y, float)
    ok = np.isfinite(e)
    t, e = np.asarray(t_s, float)[ok], e[ok]
    if t.size < 2:
        return float('nan'), float('nan')
    return float(np.trapezoid(np.abs(e), t)), float(np.trapezoid(e ** 2, t))


def settling_time(t_s: np.ndarray, y_smooth: np.ndarray, target: float, band: float,
                  t_event_s: float) -> float:
    """Seconds after ``t_event_s`` from which ``|y − target| ≤ band`` holds to the end (inf if never)."""
    t_s = np.asarray(t_s, float)
    after = t_s >= t_event_s
    t, y = t_s[after], np.asarray(y_smooth, float)[after]
    if t.size == 0:
        return float('inf')
    outside = ~(np.abs(y - target) <= band)
    if not outside.any():
        return 0.0
    last_out = np.nonzero(outside)[0][-1]
    if last_out == t.size - 1:
        return float('inf')
    return float(t[last_out + 1] - t_event_s)


def overshoot_percent(t_s: np.ndarray, y_smooth: np.ndarray, old: float, new: float,
                      t_event_s: float) -> float:
    """Largest excursion beyond ``new`` after the step, in % of ``|new − old|``."""
    step = new - old
    if step == 0:
        return 0.0
    y = np.asarray(y_smooth, float)[np.asarray(t_s) >= t_event_s]
    y = y[np.isfinite(y)]
    if y.size == 0:
        return float('nan')
    beyond = np.max((y - new) * np.sign(step))
    return float(max(0.0, beyond) / abs(step) * 100.0)


def steady_state_error(t_s: np.ndarray, r: np.ndarray, y: np.ndarray,
                       final_window_s: float) -> float:
    """Mean of r − y over the last ``final_window_s`` seconds."""
    t_s = np.asarray(t_s, float)
    sel = (t_s >= t_s[-1] - final_window_s) & np.isfinite(y)
    return float(np.mean(np.asarray(r)[sel] - np.asarray(y)[sel])) if sel.any() else float('nan')


@dataclass(frozen=True)
class CommandLimits:
    """Bounds and rate limit of one actuator command.

    Parameters
    ----------
    low, high : float
        Bounds in engineering units.
    max_rate : float
        Largest allowed change per ``rate_period_s`` (e.g. 5 rpm per 1 s, 0.1 kg/h per sample).
    rate_period_s : float
        Period the rate applies to; changes between samples ``dt`` apart are compared with
        ``max_rate * max(dt, rate_period_s) / rate_period_s``.
    """

    low: float
    high: float
    max_rate: float
    rate_period_s: float = 1.0


def command_checks(t_s: np.ndarray, u: np.ndarray, limits: CommandLimits) -> dict[str, float]:
    """Max move per rate period, number of bound and rate violations of a command series."""
    t_s = np.asarray(t_s, float)
    u = np.asarray(u, float)
    ok = np.isfinite(u)
    t_s, u = t_s[ok], u[ok]
    out = {'samples': int(u.size), 'bound_violations': int(np.sum(
        (u < limits.low - TOL) | (u > limits.high + TOL))), 'rate_violations': 0,
        'max_move_per_period': 0.0, 'min': float(u.min()) if u.size else float('nan'),
        'max': float(u.max()) if u.size else float('nan')}
    if u.size >= 2:
        du = np.abs(np.diff(u))
        dt = np.maximum(np.diff(t_s), 1e-9)
        periods = np.maximum(dt, limits.rate_period_s) / limits.rate_period_s
        out['rate_violations'] = int(np.sum(du > limits.max_rate * periods + TOL))
        out['max_move_per_period'] = float(np.max(du / periods))
    return out


def percentiles_ms(values_ms: np.ndarray, deadline_ms: float) -> dict[str, float]:
    """p50 / p99 / max of per-step compute times and the number of missed deadlines."""
    v = np.asarray(values_ms, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {'n': 0}
    return {'n': int(v.size), 'p50_ms': float(np.percentile(v, 50)),
            'p99_ms': float(np.percentile(v, 99)), 'max_ms': float(v.max()),
            'missed_deadlines': int(np.sum(v > deadline_ms))}
