"""The n-PI and the n-MPC behind one per-sample interface (no ROS).

What a multimodel controller does at one sample of T_m (degC) by N (rpm): the hold on an
invalid T_m or unusable weights, the tracking in MANUAL, the step in AUTO and the values it
reports. :class:`tse_mpc.multimodel_loop.MultimodelLoop` drives a :class:`LoopController`;
the nodes (:mod:`tse_mpc.npi_node`, :mod:`tse_mpc.nmpc_node`) and the pure-Python closed
loop (:mod:`tse_mpc.closed_loop`) share it.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from tse_mpc.control_move import Level
from tse_mpc.measurement_guard import GuardSettings, MeasurementGuard, SignalChecks
from tse_mpc.nmpc_control import MultimodelMpc
from tse_mpc.npi_control import ControllerInputError, NonlinearPi, SpeedLimits

__all__ = ['SampleResult', 'LoopController', 'NpiLoopController', 'NmpcLoopController',
           'melt_temperature_guard']


@dataclass(frozen=True)
class SampleResult:
    """What one AUTO sample did.

    Attributes
    ----------
    command : float
        Screw-speed command (rpm) the controller wants; NaN when it has none (the loop keeps
        its previous one).
    level : Level
        Severity of the sample.
    status, message : str
        ``ok``, ``hold_measurement``, ``hold_weights``, ``hold_solver``, ``degraded``,
        ``waiting`` or ``returning``, and why (empty when ok).
    details : dict or None
        Diagnostic key/values of the sample; None keeps the previous ones.
    step_time_s : float
        Compute time of the controller's step (s, wall clock), NaN when it does not measure it.
    step_cpu_time_s : float
        CPU time of the thread over the same step (s), NaN when not measured.
    """

    command: float
    level: Level
    status: str
    message: str = ''
    details: dict[str, Any] | None = None
    step_time_s: float = math.nan
    step_cpu_time_s: float = math.nan


class LoopController(Protocol):
    """The per-sample verbs a multimodel controller offers the loop.

    ``y`` is T_m (degC, NaN when stale or missing), ``u`` the applied screw-speed command
    (rpm), ``h`` the scheduler weights in :attr:`names` order (None when unusable), ``r`` the
    T_m set-point (degC; None in :meth:`track` when not set yet), ``speed_rpm`` the measured
    screw speed (NaN when unknown), ``now_s`` the time of the sample (s).
    """

    @property
    def names(self) -> tuple[str, ...]:
        """Regimes whose weights the controller takes, in its order."""

    def initialise(self, y: float | None, u: float) -> None:
        """Start from the applied command ``u`` (and T_m ``y`` if valid, else None)."""

    def track(self, now_s: float, y: float, u: float, h: NDArray[np.float64] | None,
              r: float | None, speed_rpm: float) -> None:
        """MANUAL sample: follow the applied command ``u`` (bumpless return to AUTO)."""

    def step(self, now_s: float, y: float, r: float, h: NDArray[np.float64] | None,
             speed_rpm: float, weights_reason: str = '') -> SampleResult:
        """AUTO sample; ``weights_reason`` says why ``h`` is None."""

    def set_limits(self, limits: SpeedLimits) -> None:
        """Live change of the bounds and rate limit."""

    def reset(self) -> None:
        """Forget the measurement checks' timers and latches (operator's ``~/reset``)."""


def melt_temperature_guard(plausible_range_c: tuple[float, float] = (100.0, 350.0),
                           fault_timeout_s: float = 10.0,
                           checks: SignalChecks | None = None) -> MeasurementGuard:
    """Checks of T_m: plausibility band (degC), fault timeout (s), flat-line and rate checks.

    The defaults are :class:`tse_mpc.nmpc_control.NmpcSettings`'s (checks off).
    """
    lo, hi = plausible_range_c
    settings: GuardSettings = SignalChecks.settings(
        (lo,), (hi,), fault_timeout_s, (SignalChecks() if checks is None else checks,))
    return MeasurementGuard(settings, ('melt_temperature',), units=('degC',))


class NpiLoopController:
    """The fuzzy n-PI (thesis eq. 7.6-7.8) with its T_m checks.

    Parameters
    ----------
    pi : NonlinearPi
        The controller (its settings hold t_s, the limits and the set-point weight b).
    names : tuple of str
        Regime names, in the order of ``pi``'s local tunings.
    guard : MeasurementGuard, optional
        T_m checks; default :func:`melt_temperature_guard`.
    """

    def __init__(self, pi: NonlinearPi, names: tuple[str, ...],
                 guard: MeasurementGuard | None = None) -> None:
        if len(names) != pi.n_regimes:
            raise ValueError(f'names: {len(names)} for {pi.n_regimes} local PIs')
        self.pi = pi
        self._names = tuple(names)
        self.guard = guard if guard is not None else melt_temperature_guard()

    @property
    def names(self) -> tuple[str, ...]:
        return self._names

    def _rebuild(self, **changes: Any) -> None:
        """New n-PI with changed settings, continuing from the current command."""
        u, auto = self.pi.command, self.pi.auto
        self.pi = NonlinearPi(dataclasses.replace(self.pi.settings, **changes))
        self.pi.auto = auto
        if u is not None:
            self.pi.initialise(u)

    def set_limits(self, limits: SpeedLimits) -> None:
        self._rebuild(limits=limits)

    def set_setpoint_weight(self, weight: float) -> None:
        """Live change of b in the proportional error b r - y."""
        self._rebuild(setpoint_weight=weight)

    def set_guard(self, guard: MeasurementGuard) -> None:
        """Live change of the T_m checks."""
        self.guard = guard

    def reset(self) -> None:
        self.guard.reset()

    def initialise(self, y: float | None, u: float) -> None:
        self.pi.initialise(u)

    def track(self, now_s: float, y: float, u: float, h: NDArray[np.float64] | None,
              r: float | None, speed_rpm: float = math.nan) -> None:
        self.guard.check(np.array([y]), now_s)     # keeps its timers and latches current
        if math.isfinite(y) and r is not None:
            self.pi.track(u, r, y)
        else:
            self.pi.initialise(u)
        self.pi.set_auto(True)

    def step(self, now_s: float, y: float, r: float, h: NDArray[np.float64] | None,
             speed_rpm: float = math.nan, weights_reason: str = '') -> SampleResult:
        u_prev = self.pi.command
        if u_prev is None:
            raise ControllerInputError('n-PI has no command to start from: call initialise()')
        g = self.guard.check(np.array([y]), now_s)
        if not g.valid[0]:
            self.pi.hold()
            return SampleResult(u_prev, Level.ERROR if g.fault else Level.WARN,
                                'hold_measurement', 'holding: ' + '; '.join(g.reasons))
        if h is None:
            self.pi.hold()
            return SampleResult(u_prev, Level.WARN, 'hold_weights', 'holding: ' + weights_reason)
        try:
            u = self.pi.step(r, y, h)
        except ControllerInputError as exc:
            self.pi.hold()
            return SampleResult(u_prev, Level.WARN, 'hold_measurement', f'holding: {exc}')
        last = self.pi.last
        details = None if last is None else {
            'fused_increment_rpm': last.fused_increment, 'limited': last.limited,
            'error_c': last.error,
            **{f'du.{n}': v for n, v in zip(self._names, last.local_increments)}}
        return SampleResult(u, Level.OK, 'ok', '', details)


class NmpcLoopController:
    """The multimodel MPC (thesis section 7.5.3; its T_m checks are its own).

    Parameters
    ----------
    mpc : MultimodelMpc
        The controller (any variant; one regime is a linear MPC).
    """

    def __init__(self, mpc: MultimodelMpc) -> None:
        self.mpc = mpc

    @property
    def names(self) -> tuple[str, ...]:
        return self.mpc.spec.names

    def _weights(self, h: NDArray[np.float64] | None) -> NDArray[np.float64]:
        return h if h is not None else np.full(self.mpc.n_regimes, math.nan)

    def set_limits(self, limits: SpeedLimits) -> None:
        self.mpc.set_limits(limits)

    def set_guard(self, plausible_range_c: tuple[float, float], fault_timeout_s: float,
                  checks: SignalChecks) -> None:
        """Live change of the T_m plausibility band (degC), fault timeout (s) and checks."""
        self.mpc.set_guard(plausible_range_c, fault_timeout_s, checks)

    def reset(self) -> None:
        self.mpc.guard.reset()

    def initialise(self, y: float | None, u: float) -> None:
        if y is not None:
            self.mpc.initialise(y, u)

    def track(self, now_s: float, y: float, u: float, h: NDArray[np.float64] | None,
              r: float | None = None, speed_rpm: float = math.nan) -> None:
        self.mpc.track(y, u, self._weights(h), now_s, speed_rpm)

    def step(self, now_s: float, y: float, r: float, h: NDArray[np.float64] | None,
             speed_rpm: float = math.nan, weights_reason: str = '') -> SampleResult:
        if not self.mpc.initialised:
            return SampleResult(math.nan, Level.WARN, 'waiting',
                                'n-MPC not initialised: no valid T_m yet')
        move = self.mpc.step(y, r, self._weights(h), now_s, speed_rpm)
        message = move.message
        if h is None and move.status == 'hold_measurement' and math.isfinite(y):
            message = 'holding: ' + weights_reason
        details = {'solver': move.solver_status, 'solve_time_ms': 1e3 * move.solve_time_s,
                   'disturbance_c': float(move.disturbance[0]),
                   'speed_offset_rpm': self.mpc.speed_offset_rpm,
                   **{f'du.{n}': v for n, v in zip(self.names, self.mpc.last_local_moves)}}
        return SampleResult(float(move.commands[0]), Level(move.level), move.status, message,
                            details, move.step_time_s, move.step_cpu_time_s)
