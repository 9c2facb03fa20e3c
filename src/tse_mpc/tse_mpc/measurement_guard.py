"""Validity of the controlled-variable measurements.

Each output is checked on every sample, in this order; the first failing check names the
sample's *kind* (:data:`KINDS`):

``'nan'``
    Not finite (a stale topic is handed in as NaN by the node).
``'band'``
    Outside the plausibility band ``[plausible_min, plausible_max]``.
``'jump'``
    Rate of change (``max_rate_per_s`` > 0). A finite, in-band sample ``y(t)`` that differs
    from the last *accepted* sample ``y_a``, taken at ``t_a``, by more than

    .. math::  |y(t) - y_a| > r_{max}\\,(t - t_a) + a_{noise}

    is an implausible jump and *latches* the output invalid. ``rate_noise_allowance``
    (``a_noise``, engineering units, default 0) is the sensor noise between two samples,
    which does not shrink with the sample time as the real motion does. Accepted means
    finite, in band and not a jump; frozen samples count, so that a sensor that freezes and
    then jumps is caught, and one that comes back from a freeze at steady state (the
    controller held its inputs) is taken. After NaN or out-of-band samples the allowance has
    grown over the gap: the process went on moving while it was not seen.

    The latch clears on a sample back within ``a_noise + r_max * (t - t_prev)`` of ``y_a``,
    ``t_prev`` the previous sample's time (the sensor came back where it was, give or take
    one sample's real motion), or on :meth:`MeasurementGuard.reset` (the operator's explicit
    confirmation: the node's ``~/reset`` service). Why a latch: a real process cannot step
    that fast, so the step came from the sensor or its signal path (wiring, transmitter,
    scaling), and the level it arrived at is not to be trusted later either. Were the
    comparison to go on with the growing ``r_max (t - t_a)``, a level that stays at the
    impossible value would be accepted ``|y - y_a| / r_max`` seconds later (18 s for
    211 -> 300 degC at 5 degC/s) and the controller would act on it. If the process really
    moved while the output was latched, it does not come back to ``y_a``: the operator resets.
``'frozen'``
    Flat line (``flatline_timeout_s`` > 0). A *run* starts at a finite sample and lasts while
    every later finite sample stays within ``flatline_band`` (engineering units; 0: the
    bit-identical value) of the run's first value; once the run is older than
    ``flatline_timeout_s`` its samples are invalid (a frozen sensor, or a link repeating the
    last value). The first sample out of the band starts a new run and is valid again.
    Non-finite samples neither end nor extend a run: its age is the time since its first
    sample.

A sample with none of these is ``'ok'`` and valid. Invalid (of any kind) for longer than
``fault_timeout_s`` is a *fault*: the controller holds its inputs and reports an ERROR until
the output is valid again.

A time earlier than the previous sample's (a restarted clock) restarts the flat-line runs
and takes the rate references as of that time; latches stay. :meth:`MeasurementGuard.reset`
forgets everything.

With ``flatline_timeout_s`` and ``max_rate_per_s`` all 0 (the defaults; 0 is off for both)
the guard gives the results of the NaN/band/timeout guard it was before they existed.
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Sequence

import numpy as np

__all__ = ['KINDS', 'GuardSettings', 'GuardResult', 'MeasurementGuard', 'checked_setpoint',
           'usable_measured_inputs', 'SignalChecks']

#: Kinds of sample, in the order the checks are applied (``'ok'``: valid).
KINDS = ('ok', 'nan', 'band', 'jump', 'frozen')

_PER_OUTPUT = ('flatline_timeout_s', 'flatline_band', 'max_rate_per_s', 'rate_noise_allowance')


def _per_output(name: str, values: Sequence[float], n: int) -> tuple[float, ...]:
    """``values`` as ``n`` finite floats >= 0; ``()`` is ``n`` zeros (the check off)."""
    if isinstance(values, (str, bytes)):
        values = [values]            # reported below as a non-number
    try:
        vals = tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise ValueError(f'{name}: expected a sequence of {n} numbers (one per output), '
                         f'got {values!r}') from None
    if not vals:
        return (0.0,) * n
    if len(vals) != n:
        raise ValueError(f'{name}: {len(vals)} values for {n} outputs (one per output, or '
                         f'none for all off)')
    for i, v in enumerate(vals):
        if not (math.isfinite(v) and v >= 0.0):
            off = ' (0 switches the check off)' if name in ('flatline_timeout_s',
                                                            'max_rate_per_s') else ''
            raise ValueError(f'{name}: output {i}: must be finite and >= 0, got {v}{off}')
    return vals


@dataclass(frozen=True)
class SignalChecks:
    """Flat-line and rate-of-change checks of one output, as the nodes declare them.

    ``flatline_timeout_s`` (s, 0 = off), ``flatline_band`` (engineering units, 0 =
    bit-identical), ``max_rate_per_s`` (engineering units per s, 0 = off).
    """

    flatline_timeout_s: float = 0.0
    flatline_band: float = 0.0
    max_rate_per_s: float = 0.0

    @staticmethod
    def settings(lo: tuple[float, ...], hi: tuple[float, ...], fault_timeout_s: float,
                 checks: tuple['SignalChecks', ...]) -> 'GuardSettings':
        """``GuardSettings`` of the bands, the timeout and one ``SignalChecks`` per output."""
        return GuardSettings(lo, hi, fault_timeout_s,
                             flatline_timeout_s=tuple(c.flatline_timeout_s for c in checks),
                             flatline_band=tuple(c.flatline_band for c in checks),
                             max_rate_per_s=tuple(c.max_rate_per_s for c in checks))


@dataclass(frozen=True)
class GuardSettings:
    """Checks of the measured outputs, one entry per output in every tuple.

    Defaults fit the thesis outputs [T_m degC, P_m psi], flat-line and rate checks off.

    Attributes
    ----------
    plausible_min, plausible_max : tuple of float
        Plausibility band, engineering units; finite, min < max.
    fault_timeout_s : float
        Invalid for longer than this (s) is a fault; >= 0.
    flatline_timeout_s : tuple of float
        A value within ``flatline_band`` for longer than this (s) is frozen; 0: check off.
        ``()`` (default): off for every output.
    flatline_band : tuple of float
        Change (engineering units) that still counts as the same value; 0: bit-identical.
        ``()``: 0 for every output.
    max_rate_per_s : tuple of float
        Largest real rate of change (engineering units per s); faster is a jump that latches
        the output invalid; 0: check off (``inf`` is refused: use 0). ``()``: off for every
        output.
    rate_noise_allowance : tuple of float
        Change (engineering units) allowed on top of ``max_rate_per_s * dt`` for sensor
        noise, also in the return window of a latched output. ``()``: 0 for every output.

    Raises
    ------
    ValueError
        From ``__post_init__``: lengths that differ from the number of outputs, non-finite or
        negative values, min >= max.
    """

    plausible_min: tuple[float, ...] = (100.0, 0.0)
    plausible_max: tuple[float, ...] = (350.0, 5000.0)
    fault_timeout_s: float = 5.0
    flatline_timeout_s: tuple[float, ...] = ()
    flatline_band: tuple[float, ...] = ()
    max_rate_per_s: tuple[float, ...] = ()
    rate_noise_allowance: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        lo = tuple(float(v) for v in self.plausible_min)
        hi = tuple(float(v) for v in self.plausible_max)
        if len(lo) != len(hi) or not lo:
            raise ValueError('plausible_min/plausible_max: need the same non-zero length')
        for i, (a, b) in enumerate(zip(lo, hi)):
            if not (math.isfinite(a) and math.isfinite(b) and a < b):
                raise ValueError(f'plausible_min/plausible_max: output {i}: need finite '
                                 f'min < max, got {a}, {b}')
        if not (math.isfinite(self.fault_timeout_s) and self.fault_timeout_s >= 0.0):
            raise ValueError(f'fault_timeout_s: must be >= 0, got {self.fault_timeout_s}')
        object.__setattr__(self, 'plausible_min', lo)
        object.__setattr__(self, 'plausible_max', hi)
        for name in _PER_OUTPUT:
            object.__setattr__(self, name, _per_output(name, getattr(self, name), len(lo)))


@dataclass(frozen=True)
class GuardResult:
    """Outcome of :meth:`MeasurementGuard.check` for one step."""

    valid: np.ndarray          # bool per output
    fault: bool                # some output invalid for longer than the timeout
    reasons: tuple[str, ...]   # one text per invalid output
    kinds: tuple[str, ...] = ()  # per output, one of KINDS ('ok' when valid)


@dataclass
class _Jump:
    """A latched jump of one output."""

    came_from: float           # last accepted value, engineering units
    went_to: float             # the sample that jumped
    rate: float                # its rate against came_from, units/s (inf for dt = 0)
    time_s: float              # when


class MeasurementGuard:
    """Checks each output's samples and tracks for how long each has been invalid.

    Parameters
    ----------
    settings : GuardSettings
    names : sequence of str
        Output names for the messages.
    units : sequence of str, optional
        Engineering units of the outputs, for the jump messages (``'degC'`` gives
        ``degC/s``); none: the rates are given as ``/s``.
    """

    def __init__(self, settings: GuardSettings, names: tuple[str, ...],
                 units: Sequence[str] | None = None) -> None:
        if len(settings.plausible_min) != len(names):
            raise ValueError(f'plausible_min: {len(settings.plausible_min)} entries for '
                             f'{len(names)} outputs {list(names)}')
        n = len(names)
        units = ('',) * n if units is None else tuple(str(u) for u in units)
        if len(units) != n:
            raise ValueError(f'units: {len(units)} entries for {n} outputs {list(names)}')
        self.settings = settings
        self.names = tuple(names)
        self.units = units
        self._lo = np.asarray(settings.plausible_min)
        self._hi = np.asarray(settings.plausible_max)
        self._flat = tuple(t > 0.0 for t in settings.flatline_timeout_s)
        self._rate = tuple(r > 0.0 for r in settings.max_rate_per_s)
        self._extra = any(self._flat) or any(self._rate)
        self.reset()

    def reset(self) -> None:
        """Forget everything: invalid-since times, flat-line runs, rate references, latches.

        The guard is as new: the next finite in-band sample is accepted as it is.
        """
        n = len(self.names)
        self._invalid_since: list[float | None] = [None] * n
        self._run_value: list[float] = [math.nan] * n
        self._run_start: list[float | None] = [None] * n
        self._ref_value: list[float] = [math.nan] * n
        self._ref_time: list[float | None] = [None] * n
        self._jump: list[_Jump | None] = [None] * n
        self._t_prev: float | None = None

    @property
    def latched(self) -> tuple[bool, ...]:
        """Per output: a jump latch is set (cleared by a return or :meth:`reset`)."""
        return tuple(j is not None for j in self._jump)

    def check(self, y: np.ndarray, time_s: float) -> GuardResult:
        """Classify one sample.

        Parameters
        ----------
        y : ndarray, shape (n_outputs,)
            Measured outputs, engineering units; NaN for missing/stale.
        time_s : float
            Time of the sample, s (drives every timeout and rate).

        Returns
        -------
        GuardResult
            ``valid`` per output, ``fault``, one reason per invalid output and the ``kinds``.
        """
        finite = np.isfinite(y)
        with np.errstate(invalid='ignore'):
            inside = finite & (y >= self._lo) & (y <= self._hi)
        kinds = ['ok' if ok else 'band' if f else 'nan' for ok, f in zip(inside, finite)]
        whys: list[str | None] = [None] * len(kinds)
        if self._extra:
            valid = inside.copy()
            self._screen(y, finite, inside, float(time_s), kinds, whys)
            valid &= np.array([k == 'ok' for k in kinds])
        else:
            valid = inside
        self._t_prev = float(time_s)
        reasons = []
        fault = False
        for i, ok in enumerate(valid):
            if ok:
                self._invalid_since[i] = None
                continue
            since = self._invalid_since[i]
            if since is None or time_s < since:
                since = self._invalid_since[i] = time_s
            age = time_s - since
            timeout = self.settings.fault_timeout_s
            if whys[i] is not None:
                why = f'{self.names[i]} {whys[i]}'
                if age > timeout:
                    fault = True
                    why += f', invalid for {age:.1f} s (> {timeout:g} s)'
                reasons.append(why)
                continue
            why = 'missing/NaN' if not finite[i] else \
                f'{y[i]:.6g} outside [{self._lo[i]:g}, {self._hi[i]:g}]'
            if age > timeout:
                fault = True
                reasons.append(f'{self.names[i]} {why} for {age:.1f} s '
                               f'(> {timeout:g} s)')
            else:
                reasons.append(f'{self.names[i]} {why}')
        return GuardResult(valid, fault, tuple(reasons), tuple(kinds))

    def _screen(self, y: np.ndarray, finite: np.ndarray, inside: np.ndarray, t: float,
                kinds: list[str], whys: list[str | None]) -> None:
        """Flat-line and rate checks; set ``kinds``/``whys`` of the outputs they reject."""
        s = self.settings
        t_prev = self._t_prev
        if t_prev is not None and t < t_prev:          # the clock went back
            self._run_start = [None if r is None else t for r in self._run_start]
            self._ref_time = [None if r is None else t for r in self._ref_time]
        dt_step = 0.0 if t_prev is None else max(t - t_prev, 0.0)
        for i in range(len(kinds)):
            if not finite[i]:
                continue
            v = float(y[i])
            frozen_for = None
            if self._flat[i]:
                start = self._run_start[i]
                if start is None or abs(v - self._run_value[i]) > s.flatline_band[i]:
                    self._run_value[i], self._run_start[i] = v, t
                elif t - start > s.flatline_timeout_s[i]:
                    frozen_for = t - start
            if not inside[i]:
                continue                              # 'band' already
            if self._rate[i]:
                rate, allow = s.max_rate_per_s[i], s.rate_noise_allowance[i]
                ref, jump = self._ref_value[i], self._jump[i]
                if jump is not None:
                    if abs(v - ref) <= allow + rate * dt_step:
                        self._jump[i] = None          # the sensor came back
                elif self._ref_time[i] is not None:
                    dt = max(t - self._ref_time[i], 0.0)
                    if abs(v - ref) > rate * dt + allow:
                        seen = abs(v - ref) / dt if dt > 0.0 else math.inf
                        self._jump[i] = _Jump(ref, v, seen, t)
                jump = self._jump[i]
                if jump is not None:
                    kinds[i], whys[i] = 'jump', self._jump_text(i, jump, v, t)
                    continue
                self._ref_value[i], self._ref_time[i] = v, t
            if frozen_for is not None:
                kinds[i] = 'frozen'
                whys[i] = (f'frozen at {self._run_value[i]:.6g} for {frozen_for:.1f} s '
                           f'(> {s.flatline_timeout_s[i]:g} s)')

    def _jump_text(self, i: int, jump: _Jump, v: float, t: float) -> str:
        unit = f' {self.units[i]}/s' if self.units[i] else '/s'
        text = (f'jumped {jump.came_from:.1f} -> {jump.went_to:.1f} ({jump.rate:.3g}{unit} > '
                f'{self.settings.max_rate_per_s[i]:g}{unit})')
        if t != jump.time_s:
            text += (f' {t - jump.time_s:.1f} s ago, now {v:.1f} (latched until back at '
                     f'{jump.came_from:.1f} or a reset)')
        return text


def checked_setpoint(setpoint, n_outputs: int, guard: GuardSettings) -> np.ndarray:
    """Set-points (engineering units) as an array, or ValueError with the reason.

    They must be ``n_outputs`` finite values inside the plausibility band: a set-point the
    guard would reject as a measurement could never be reached without a fault.
    """
    sp = np.asarray(setpoint, dtype=float).reshape(-1)
    if sp.shape != (n_outputs,):
        raise ValueError(f'setpoint: expected {n_outputs} values, got {sp.shape}')
    lo, hi = np.asarray(guard.plausible_min), np.asarray(guard.plausible_max)
    if not np.all(np.isfinite(sp)) or np.any(sp < lo) or np.any(sp > hi):
        raise ValueError(f'setpoint: {sp.tolist()} must be finite and inside the '
                         f'plausibility band {lo.tolist()}..{hi.tolist()}')
    return sp


def usable_measured_inputs(measured, inputs) -> np.ndarray | None:
    """Measured inputs (engineering units) as an array, or None when they cannot be used.

    ``inputs`` are the model's :class:`~tse_mpc.model_file.InputSpec`. None for no value, a
    non-finite value, or a value <= 0 on a power transform (N^1.8 needs N > 0); ValueError
    for the wrong number of values, which is a programming error rather than bad data.
    """
    if measured is None:
        return None
    u = np.asarray(measured, dtype=float).reshape(-1)
    if u.shape != (len(inputs),):
        raise ValueError(f'measured_inputs: expected {len(inputs)} values, got {u.shape}')
    if not np.all(np.isfinite(u)) or any(inp.transform.kind == 'power' and v <= 0.0
                                         for inp, v in zip(inputs, u)):
        return None
    return u
