"""Fuzzy nonlinear PI (n-PI) of T_m by the screw speed, thesis section 7.5.1.

Every regime i has a velocity-form PI (eq. 7.6-7.7) on the same error e(k) = r(k) - y(k):

.. math:: \\Delta u_i(k) = K_{c,i} [e_p(k) - e_p(k-1)] + K_{c,i} t_s / \\tau_{I,i} e(k),

with e_p = b r - y (b = 1 is the thesis; b = 0 takes the proportional action on the
measurement only, which removes the set-point kick). The increments are fused with the
membership weights and integrated on the command actually applied (eq. 7.8):

.. math:: u(k) = \\mathrm{sat}\\big(u(k-1) + \\sum_i h_i \\Delta u_i(k)\\big),

where sat clips to the screw-speed bounds and the rate limit. Because the integrator is the
applied command itself, a clipped move is not remembered (anti-windup at the N bounds and
rate limits). Manual mode tracks the applied command and the error so that the transfer back
to automatic starts without a proportional kick (bumpless, as the thesis did from the PC).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tse_mpc.multimodel import MultimodelSpec, PiTuning

__all__ = ['ControllerInputError', 'SpeedLimits', 'NpiSettings', 'NpiStep', 'NonlinearPi',
           'check_weights', 'npi_from_spec', 'single_pi']


class ControllerInputError(ValueError):
    """A measurement, set-point or weight vector is not usable (NaN, inf, wrong shape)."""


def _finite(name: str, value: float) -> float:
    v = float(value)
    if not math.isfinite(v):
        raise ControllerInputError(f'{name} must be finite, got {value!r}')
    return v


def check_weights(weights: ArrayLike, n: int, atol: float = 1e-6) -> NDArray[np.float64]:
    """Validate a weight vector h (shape (n,), entries in [0, 1], sum 1) and return it.

    Raises
    ------
    ControllerInputError
        Wrong length, non-finite or negative entries, or a sum away from 1 by more than
        ``atol``.
    """
    h = np.asarray(weights, dtype=float).reshape(-1)
    if h.size != n:
        raise ControllerInputError(f'weights: expected {n} entries, got {h.size}')
    if not np.all(np.isfinite(h)):
        raise ControllerInputError(f'weights must be finite, got {h.tolist()}')
    if np.any(h < -atol) or np.any(h > 1.0 + atol) or abs(h.sum() - 1.0) > atol:
        raise ControllerInputError(
            f'weights must lie in [0, 1] and sum to 1, got {h.tolist()} (sum {h.sum():.6g})')
    h = np.clip(h, 0.0, 1.0)
    return h / h.sum()


@dataclass(frozen=True)
class SpeedLimits:
    """Screw-speed command bounds and rate limit.

    Parameters
    ----------
    u_min_rpm, u_max_rpm : float
        Command bounds (rpm). Defaults 95-165 rpm: the ch. 7 range 100-160 rpm with 5 rpm of
        margin (the thesis gives no ch. 7 bounds).
    rate_rpm_s : float
        Largest |dN/dt| (rpm/s), thesis ch. 6: 5 rpm/s.
    """

    u_min_rpm: float = 95.0
    u_max_rpm: float = 165.0
    rate_rpm_s: float = 5.0

    def __post_init__(self) -> None:
        for f in ('u_min_rpm', 'u_max_rpm', 'rate_rpm_s'):
            v = float(getattr(self, f))
            if not math.isfinite(v):
                raise ValueError(f'{f} must be finite, got {v}')
            object.__setattr__(self, f, v)
        if self.u_min_rpm >= self.u_max_rpm:
            raise ValueError(f'u_min_rpm ({self.u_min_rpm}) must be < u_max_rpm '
                             f'({self.u_max_rpm})')
        if self.rate_rpm_s <= 0.0:
            raise ValueError(f'rate_rpm_s must be > 0, got {self.rate_rpm_s}')

    def move_bounds(self, u_prev: float, dt_s: float) -> tuple[float, float]:
        """Admissible increment interval [du_lo, du_hi] (rpm) from ``u_prev`` over ``dt_s``.

        When ``u_prev`` lies outside the bounds (e.g. a manual command), the interval moves it
        back towards them at the rate limit instead of jumping.
        """
        step = self.rate_rpm_s * dt_s
        lo = max(self.u_min_rpm - u_prev, -step)
        hi = min(self.u_max_rpm - u_prev, step)
        if lo > hi:   # outside the bounds: go back towards them at the full rate
            lo = hi = (step if u_prev < self.u_min_rpm else -step)
        return lo, hi

    def contains(self, u_rpm: float) -> bool:
        """``u_min_rpm <= u_rpm <= u_max_rpm`` (False for NaN)."""
        return self.u_min_rpm <= u_rpm <= self.u_max_rpm

    def apply(self, u_prev: float, u_target: float, dt_s: float) -> tuple[float, bool]:
        """Clip ``u_target`` to the bounds and to the rate limit from ``u_prev``.

        Returns
        -------
        u : float
            Admissible command (rpm).
        limited : bool
            True when the target was changed.
        """
        lo, hi = self.move_bounds(u_prev, dt_s)
        du = min(max(u_target - u_prev, lo), hi)
        u = u_prev + du
        return u, abs(u - u_target) > 1e-12


@dataclass(frozen=True)
class NpiSettings:
    """n-PI settings.

    Parameters
    ----------
    tunings : tuple of PiTuning
        One local PI per regime, in regime order (Table 7.3).
    ts_s : float
        Controller sample time t_s (s); 4 s as the ch. 7 models.
    limits : SpeedLimits
        Command bounds and rate limit.
    setpoint_weight : float
        b in [0, 1] of the proportional error b r - y (1 = thesis, 0 = no set-point kick).
    """

    tunings: tuple[PiTuning, ...]
    ts_s: float = 4.0
    limits: SpeedLimits = field(default_factory=SpeedLimits)
    setpoint_weight: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, 'tunings', tuple(self.tunings))
        if not self.tunings:
            raise ValueError('tunings: at least one local PI is needed')
        if not all(isinstance(t, PiTuning) for t in self.tunings):
            raise ValueError('tunings: every entry must be a PiTuning')
        if not (math.isfinite(self.ts_s) and self.ts_s > 0.0):
            raise ValueError(f'ts_s must be > 0, got {self.ts_s}')
        if not (math.isfinite(self.setpoint_weight) and 0.0 <= self.setpoint_weight <= 1.0):
            raise ValueError(f'setpoint_weight must be in [0, 1], got {self.setpoint_weight}')

    @classmethod
    def from_spec(cls, spec: MultimodelSpec, **kwargs) -> 'NpiSettings':
        """Settings with the local tunings of a multimodel spec (Table 7.3 for ch. 7)."""
        return cls(tunings=tuple(r.pi for r in spec.regimes), **kwargs)

    @property
    def kc(self) -> NDArray[np.float64]:
        """Local proportional gains (rpm/degC), shape (M,)."""
        return np.array([t.kc for t in self.tunings])

    @property
    def ki(self) -> NDArray[np.float64]:
        """Local integral gains per sample K_c t_s / tau_I (rpm/degC), shape (M,)."""
        return np.array([t.kc * self.ts_s / t.tau_i_s for t in self.tunings])


@dataclass(frozen=True)
class NpiStep:
    """What one n-PI step did (for diagnostics and tests)."""

    command: float                    # rpm, applied
    local_increments: tuple[float, ...]   # rpm, Delta u_i of eq. 7.7
    fused_increment: float            # rpm, sum h_i Delta u_i (eq. 7.8, before limits)
    weights: tuple[float, ...]
    limited: bool                     # bounds or rate limit clipped the move
    error: float                      # degC, r - y


class NonlinearPi:
    """Fuzzy velocity-form PI: ``step(setpoint, measurement, weights) -> command``.

    Parameters
    ----------
    settings : NpiSettings
        Local tunings, sample time, limits.
    """

    def __init__(self, settings: NpiSettings) -> None:
        self.settings = settings
        self._kc = settings.kc
        self._ki = settings.ki
        self._u: float | None = None
        self._ep_prev: float | None = None
        self.auto = True
        self.last: NpiStep | None = None

    @property
    def n_regimes(self) -> int:
        """Number of local controllers."""
        return int(self._kc.size)

    @property
    def command(self) -> float | None:
        """Last applied command (rpm), None before initialisation."""
        return self._u

    def initialise(self, command: float) -> None:
        """Start from the applied command (rpm, e.g. the measured speed); forget the error."""
        self._u = _finite('command', command)
        self._ep_prev = None

    def track(self, command: float, setpoint: float, measurement: float) -> None:
        """Manual mode: follow the applied command and the error (bumpless transfer)."""
        self._u = _finite('command', command)
        self._ep_prev = (self.settings.setpoint_weight * _finite('setpoint', setpoint)
                         - _finite('measurement', measurement))

    def hold(self) -> None:
        """Stale or bad data: keep the command, restart the P term on the next good sample."""
        self._ep_prev = None

    def set_auto(self, auto: bool) -> None:
        """Switch manual/automatic (the command continues from the tracked value)."""
        self.auto = bool(auto)

    def step(self, setpoint: float, measurement: float, weights: ArrayLike) -> float:
        """One controller sample (eq. 7.6-7.8).

        Parameters
        ----------
        setpoint : float
            T_m set-point r(k) (degC).
        measurement : float
            Measured T_m y(k) (degC).
        weights : array_like, shape (M,)
            Membership weights h_i at the current screw speed.

        Returns
        -------
        float
            Screw-speed command u(k) (rpm), within the bounds and rate limit.

        Raises
        ------
        ControllerInputError
            Non-finite input, bad weights, or no command to start from.
        RuntimeError
            Called in manual mode.
        """
        if not self.auto:
            raise RuntimeError('n-PI is in manual mode: call track() instead of step()')
        r = _finite('setpoint', setpoint)
        y = _finite('measurement', measurement)
        h = check_weights(weights, self.n_regimes)
        if self._u is None:
            raise ControllerInputError('n-PI has no command to start from: call initialise()')
        e = r - y
        ep = self.settings.setpoint_weight * r - y
        dep = 0.0 if self._ep_prev is None else ep - self._ep_prev
        du_local = self._kc * dep + self._ki * e
        du = float(h @ du_local)
        u, limited = self.settings.limits.apply(self._u, self._u + du, self.settings.ts_s)
        self._u = u
        self._ep_prev = ep
        self.last = NpiStep(command=u, local_increments=tuple(du_local.tolist()),
                            fused_increment=du, weights=tuple(h.tolist()), limited=limited,
                            error=e)
        return u


def npi_from_spec(spec: MultimodelSpec, **kwargs) -> NonlinearPi:
    """n-PI with the tunings of ``spec`` (Table 7.3 for the shipped ch. 7 file)."""
    return NonlinearPi(NpiSettings.from_spec(spec, **kwargs))


def single_pi(tuning: PiTuning, **kwargs) -> NonlinearPi:
    """A plain velocity-form PI (one regime): the reference the fusion must reduce to."""
    return NonlinearPi(NpiSettings(tunings=(tuning,), **kwargs))
