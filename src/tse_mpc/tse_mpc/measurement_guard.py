"""Validity of the controlled-variable measurements: NaN/inf, plausibility band, timeout.

A measurement that is not finite or lies outside its plausibility band is *invalid* for that
step (a stale topic is handed in as NaN by the node). Invalid for longer than
``fault_timeout_s`` is a *fault*: the controller holds its inputs and reports an ERROR until
the channel is valid again.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

__all__ = ['GuardSettings', 'GuardResult', 'MeasurementGuard', 'checked_setpoint',
           'usable_measured_inputs']


@dataclass(frozen=True)
class GuardSettings:
    """Plausibility bands (engineering units) and fault timeout (s), one entry per output.

    Defaults fit the thesis outputs [T_m degC, P_m psi].
    """

    plausible_min: tuple[float, ...] = (100.0, 0.0)
    plausible_max: tuple[float, ...] = (350.0, 5000.0)
    fault_timeout_s: float = 5.0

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


@dataclass(frozen=True)
class GuardResult:
    """Outcome of :meth:`MeasurementGuard.check` for one step."""

    valid: np.ndarray          # bool per output
    fault: bool                # some output invalid for longer than the timeout
    reasons: tuple[str, ...]   # one text per invalid output


class MeasurementGuard:
    """Tracks for how long each output has been invalid.

    Parameters
    ----------
    settings : GuardSettings
    names : sequence of str
        Output names for the messages.
    """

    def __init__(self, settings: GuardSettings, names: tuple[str, ...]) -> None:
        if len(settings.plausible_min) != len(names):
            raise ValueError(f'plausible_min: {len(settings.plausible_min)} entries for '
                             f'{len(names)} outputs {list(names)}')
        self.settings = settings
        self.names = tuple(names)
        self._lo = np.asarray(settings.plausible_min)
        self._hi = np.asarray(settings.plausible_max)
        self._invalid_since = [None] * len(names)

    def reset(self) -> None:
        """Forget the invalid-since times."""
        self._invalid_since = [None] * len(self.names)

    def check(self, y: np.ndarray, time_s: float) -> GuardResult:
        """Classify ``y`` (engineering units) at ``time_s``."""
        finite = np.isfinite(y)
        with np.errstate(invalid='ignore'):
            inside = finite & (y >= self._lo) & (y <= self._hi)
        reasons = []
        fault = False
        for i, ok in enumerate(inside):
            if ok:
                self._invalid_since[i] = None
                continue
            since = self._invalid_since[i]
            if since is None or time_s < since:
                since = self._invalid_since[i] = time_s
            age = time_s - since
            why = 'missing/NaN' if not finite[i] else \
                f'{y[i]:.6g} outside [{self._lo[i]:g}, {self._hi[i]:g}]'
            if age > self.settings.fault_timeout_s:
                fault = True
                reasons.append(f'{self.names[i]} {why} for {age:.1f} s '
                               f'(> {self.settings.fault_timeout_s:g} s)')
            else:
                reasons.append(f'{self.names[i]} {why}')
        return GuardResult(inside, fault, tuple(reasons))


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
