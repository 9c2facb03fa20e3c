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
- Input checks (:func:`actuator_checks`) are counted on what the actuator received and did,
  never on a limiter's output alone: the command stream as recorded (every message, with its
  sim stamp), the set-point the actuator holds (``drive/screw_speed/setpoint``,
  ``feeder/feed_rate/setpoint``, or a model plant's applied input) and the measured value.
  Bounds: a sample outside ``[low, high]`` (1e-6 of the unit for float round-off; a measured
  value gets its own tolerance, see :data:`MEASURED_TOL`). Rate, at the true spacing: a
  command arriving ``dt`` sim seconds after the previous one may move at most
  ``max_rate * (dt + quantum)`` (:func:`command_checks`); a held set-point may change at most
  ``max_rate * (time since it was last commanded otherwise + quantum)`` (:func:`held_checks`).
  ``quantum`` is the resolution of the stamps (:data:`STAMP_QUANTUM_S`, the simulator step, for
  a recorded run; 0 for a pure-Python loop, whose plant steps are exact).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ['piecewise_reference', 'resample', 'moving_average', 'integral_errors',
           'settling_time', 'overshoot_percent', 'steady_state_error', 'CommandLimits',
           'command_checks', 'held_checks', 'measured_bound_checks', 'actuator_checks',
           'STAMP_QUANTUM_S', 'MEASURED_TOL', 'percentiles_ms']

TOL = 1e-6

#: Resolution of the sim-time stamps of a recorded run (s): the simulator's step. The recorder
#: stamps a message with the ``/clock`` value published last before it (floor onto the 0.1 s
#: step) and the simulator applies a command at its first step after it arrived, so two stamps
#: ``dt`` apart can belong to commands up to ``dt + 0.1`` s apart, never more.
STAMP_QUANTUM_S = 0.1

#: Tolerance of a measured actuator value against the envelope (engineering units): what the
#: sensor and the actuator add without any command outside the envelope. N: the drive's
#: +1 rpm offset (actual = command + 1 rpm, thesis ch. 3) plus 5 sigma of the 0.1 rpm speed
#: noise; F: 5 sigma of the 0.02 kg/h feed-rate noise.
MEASURED_TOL = {'N': 1.5, 'F': 0.1}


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
        Largest allowed change per ``rate_period_s`` (e.g. 5 rpm per 1 s).
    rate_period_s : float
        Period ``max_rate`` is given for: the rate is ``max_rate / rate_period_s`` per second
        and applies at any spacing (a move 0.1 s after the previous one may be a tenth of a
        1 s move).
    """

    low: float
    high: float
    max_rate: float
    rate_period_s: float = 1.0

    def __post_init__(self) -> None:
        if not (self.low <= self.high and self.max_rate >= 0.0 and self.rate_period_s > 0.0):
            raise ValueError(f'CommandLimits: need low <= high, max_rate >= 0 and '
                             f'rate_period_s > 0, got {self}')

    @property
    def rate_per_s(self) -> float:
        """The rate limit per second of sim time."""
        return self.max_rate / self.rate_period_s


def _finite(t_s: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    t_s = np.asarray(t_s, float)
    u = np.asarray(u, float)
    if t_s.shape != u.shape or t_s.ndim != 1:
        raise ValueError(f't_s and u must be 1-D of the same length, got {t_s.shape}, '
                         f'{u.shape}')
    ok = np.isfinite(u) & np.isfinite(t_s)
    return t_s[ok], u[ok], int(np.sum(~ok))


def _out_of_bounds(u: np.ndarray, low: float, high: float, tol: float) -> int:
    return int(np.sum((u < low - tol) | (u > high + tol)))


def _rate_count(du: np.ndarray, spacing: np.ndarray, limits: CommandLimits,
                quantum_s: float) -> tuple[int, float]:
    """(moves beyond ``rate * (spacing + quantum)``, largest move per rate period at the
    stamps' spacing, the spacing taken as at least one quantum)."""
    if du.size == 0:
        return 0, 0.0
    bad = int(np.sum(du > limits.rate_per_s * (spacing + quantum_s) + TOL))
    with np.errstate(divide='ignore', invalid='ignore'):
        per = np.where(du > 0.0, du / np.maximum(spacing, quantum_s), 0.0)
    return bad, float(np.max(per) * limits.rate_period_s)


def command_checks(t_s: np.ndarray, u: np.ndarray, limits: CommandLimits,
                   quantum_s: float = 0.0, t_from_s: float = -np.inf) -> dict[str, float]:
    """Bound and rate violations of a command stream, every message at its true spacing.

    Parameters
    ----------
    t_s, u : ndarray, shape (n,)
        Every command the actuator was sent, in order, and its sim stamp (s). Non-finite
        values are dropped (the plant ignores them and holds the previous command) and
        counted in ``non_finite``.
    limits : CommandLimits
    quantum_s : float
        Resolution of the stamps (s), :data:`STAMP_QUANTUM_S` for a recorded run.
    t_from_s : float
        Count from this time on; a move just after it is still measured from the command
        before it.

    Returns
    -------
    dict
        ``samples``, ``bound_violations``, ``rate_violations``, ``max_move_per_period``
        (largest ``|du| / max(dt, quantum)`` times ``rate_period_s``), ``min``, ``max``,
        ``non_finite``.

    Notes
    -----
    Message ``i`` violates the rate when

    .. math:: |u_i - u_{i-1}| > r_{max} (t_i - t_{i-1} + q) + 10^{-6}

    which is what a drive that ramps every arriving command at its rate limit can follow:
    a command 0.1 s after the previous one may move ``r_max * 0.1``, two in the same step
    (``dt = 0``) ``r_max * q`` together.
    """
    t_s, u, bad = _finite(t_s, u)
    counted = t_s >= t_from_s
    uc = u[counted]
    out = {'samples': int(uc.size), 'bound_violations': _out_of_bounds(
        uc, limits.low, limits.high, TOL), 'rate_violations': 0, 'max_move_per_period': 0.0,
        'min': float(uc.min()) if uc.size else float('nan'),
        'max': float(uc.max()) if uc.size else float('nan'), 'non_finite': bad}
    if u.size >= 2:
        keep = counted[1:]
        du = np.abs(np.diff(u))[keep]
        dt = np.maximum(np.diff(t_s), 0.0)[keep]
        out['rate_violations'], out['max_move_per_period'] = _rate_count(du, dt, limits,
                                                                         quantum_s)
    return out


def held_checks(t_s: np.ndarray, u: np.ndarray, limits: CommandLimits,
                quantum_s: float = 0.0, t_from_s: float = -np.inf,
                command_t_s: np.ndarray | None = None) -> dict[str, float]:
    """Bound and rate violations of the value an actuator holds, sampled periodically.

    Parameters
    ----------
    t_s, u : ndarray, shape (n,)
        The held set-point as the actuator reports it (the simulator's ``.../setpoint``
        topics every step, or a model plant's applied input).
    limits : CommandLimits
    quantum_s : float
        Resolution of the stamps (s).
    t_from_s : float
        Bounds count on the samples from here on, the rate on the changes from here on.
    command_t_s : ndarray, optional
        Stamps of the commands sent to the actuator (the recorded command stream).

    Returns
    -------
    dict
        The keys of :func:`command_checks` plus ``changes``.

    Notes
    -----
    A change at :math:`t_i` is a violation when

    .. math:: |u_i - u_{i-1}| > r_{max} (t_i - \\max(t_{prev}, c_{i}) + q) + 10^{-6}

    with :math:`t_{prev}` the time of the previous change (the old value was held since) and
    :math:`c_i` the stamp of the command before the one that made the change: that one is the
    last stamped at or before :math:`t_i - q` (a command sent during a step is applied at the
    next one), the old value was commanded no later than the last stamp before it (commands
    that share its step were overwritten before the actuator applied them). Without
    ``command_t_s`` only :math:`t_{prev}`: a change too fast by that rule was too fast
    whatever the commands' timing, but a step after a long hold is not seen, which the
    command stamps catch (a held value that jumps with no command behind it, too).
    """
    t_s, u, bad = _finite(t_s, u)
    counted = t_s >= t_from_s
    uc = u[counted]
    out = {'samples': int(uc.size), 'changes': 0, 'bound_violations': _out_of_bounds(
        uc, limits.low, limits.high, TOL), 'rate_violations': 0, 'max_move_per_period': 0.0,
        'min': float(uc.min()) if uc.size else float('nan'),
        'max': float(uc.max()) if uc.size else float('nan'), 'non_finite': bad}
    if u.size >= 2:
        change = np.flatnonzero(np.diff(u) != 0.0) + 1
        prev = np.r_[0, change[:-1]]        # index of the previous change (or the first sample)
        since = t_s[prev]
        if command_t_s is not None:
            c = np.asarray(command_t_s, float)
            c = np.sort(c[np.isfinite(c)])
            # the command that made the change: the last one stamped a step or more before it;
            # the old value's: the last one stamped before that step (same-step commands were
            # overwritten before the actuator applied them)
            cause = np.searchsorted(c, t_s[change] - quantum_s + 1e-9, side='right') - 1
            before = np.searchsorted(c, c[np.clip(cause, 0, None)] - 1e-9, side='right') - 1 \
                if c.size else cause
            if c.size:
                since = np.where(before >= 0, np.maximum(since, c[np.clip(before, 0, None)]),
                                 since)
        keep = counted[change]
        du = np.abs(u[change] - u[prev])[keep]
        dt = (t_s[change] - since)[keep]
        out['changes'] = int(du.size)
        out['rate_violations'], out['max_move_per_period'] = _rate_count(du, dt, limits,
                                                                         quantum_s)
    return out


def measured_bound_checks(t_s: np.ndarray, y: np.ndarray, limits: CommandLimits, tol: float,
                          t_from_s: float = -np.inf) -> dict[str, float]:
    """Samples of a measured actuator value outside ``[low - tol, high + tol]``.

    No rate check: the measurement carries sensor noise and the actuator's own dynamics.
    """
    t_s, y, bad = _finite(t_s, y)
    y = y[t_s >= t_from_s]
    return {'samples': int(y.size), 'bound_violations': _out_of_bounds(
        y, limits.low, limits.high, tol), 'tolerance': float(tol),
        'min': float(y.min()) if y.size else float('nan'),
        'max': float(y.max()) if y.size else float('nan'), 'non_finite': bad}


Series = tuple[np.ndarray, np.ndarray]


def actuator_checks(command: Series, limits: CommandLimits, *, setpoint: Series | None = None,
                    measured: Series | None = None, measured_tol: float = 0.0,
                    quantum_s: float = STAMP_QUANTUM_S, t_from_s: float = -np.inf,
                    command_from_s: float | None = None) -> dict:
    """Bound and rate violations of one actuator, on what it received and did.

    Parameters
    ----------
    command : (t_s, u)
        The recorded command stream (:func:`command_checks`).
    limits : CommandLimits
        The envelope.
    setpoint : (t_s, u), optional
        The set-point the actuator holds (:func:`held_checks`, with the command stamps).
    measured : (t_s, y), optional
        The measured actuator value (:func:`measured_bound_checks` with ``measured_tol``).
    quantum_s : float
        Stamp resolution (s).
    t_from_s : float
        Count from here on (the controller's AUTO); ``command_from_s`` (default ``t_from_s``)
        for the command stream.

    Returns
    -------
    dict
        ``bound_violations`` and ``rate_violations``: the sums over the streams given (a
        violation seen on several streams counts on each; zero means none showed anywhere);
        ``samples``, ``min``, ``max``, ``max_move_per_period`` of the command stream (as
        before); ``command``, ``setpoint``, ``measured``: each stream's own figures (None when
        not recorded); ``rule``: the rate rule in words.
    """
    c_from = t_from_s if command_from_s is None else command_from_s
    cmd = command_checks(*command, limits, quantum_s, c_from)
    held = None if setpoint is None else held_checks(*setpoint, limits, quantum_s, t_from_s,
                                                     command_t_s=command[0])
    meas = None if measured is None else measured_bound_checks(*measured, limits,
                                                               measured_tol, t_from_s)
    streams = [x for x in (cmd, held, meas) if x is not None]
    return {'samples': cmd['samples'], 'min': cmd['min'], 'max': cmd['max'],
            'max_move_per_period': cmd['max_move_per_period'],
            'bound_violations': int(sum(x['bound_violations'] for x in streams)),
            'rate_violations': int(cmd['rate_violations'] +
                                   (held['rate_violations'] if held else 0)),
            'command': cmd, 'setpoint': held, 'measured': meas,
            'rule': (f'|du| <= {limits.rate_per_s:g}/s x (spacing + {quantum_s:g} s); bounds '
                     f'[{limits.low:g}, {limits.high:g}], measured +-{measured_tol:g}')}


def percentiles_ms(values_ms: np.ndarray, deadline_ms: float) -> dict[str, float]:
    """p50 / p99 / max of per-step compute times and the number of missed deadlines."""
    v = np.asarray(values_ms, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {'n': 0}
    return {'n': int(v.size), 'p50_ms': float(np.percentile(v, 50)),
            'p99_ms': float(np.percentile(v, 99)), 'max_ms': float(v.max()),
            'missed_deadlines': int(np.sum(v > deadline_ms))}
