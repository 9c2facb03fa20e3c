"""The result of one controller step, shared by the MPC and the PI baseline."""
from __future__ import annotations

from dataclasses import dataclass, field
import enum

import numpy as np

__all__ = ['Mode', 'Level', 'ControlMove']


class Mode(enum.Enum):
    """Operating mode: MANUAL (operator drives the inputs) or AUTO (controller drives)."""

    MANUAL = 'manual'
    AUTO = 'auto'


class Level(enum.IntEnum):
    """Severity, numerically equal to ``diagnostic_msgs/DiagnosticStatus`` levels."""

    OK = 0
    WARN = 1
    ERROR = 2


def _empty(shape: tuple[int, int]) -> np.ndarray:
    return np.zeros(shape)


@dataclass(frozen=True)
class ControlMove:
    """One step of a controller (``controller.step(measurement, time_s) -> ControlMove``).

    Attributes
    ----------
    commands : ndarray, shape (nu,)
        Input commands in engineering units (rpm, kg/h), always inside the bounds and rate
        limits in AUTO. In MANUAL: the measured inputs the estimator used.
    send : bool
        True when ``commands`` must be sent to the actuators (AUTO and initialised).
    mode : Mode
    level : Level
        OK, WARN (degraded but acting: a measurement missing shorter than the timeout, an
        inaccurate solve) or ERROR (holding the inputs: measurement fault, failed solve).
    status : str
        Short code: ``ok``, ``manual``, ``waiting``, ``hold_measurement``, ``hold_solver``,
        ``degraded``, ``returning`` (the command lies outside bounds tightened live and walks
        back at the rate limit); the nodes add ``tracking`` and ``foreign_writer``
        (:mod:`tse_mpc.actuator_supervision`).
    message : str
        Human-readable reason, empty when OK.
    time_s : float
        Time stamp of the step, s.
    solver_status : str
        OSQP status text (``'solved'`` ...), ``'none'`` when no QP was solved.
    solve_time_s : float
        Wall time of the QP solve, s (0 when no QP was solved).
    iterations : int
        Solver iterations (0 when no QP).
    predicted_outputs : ndarray, shape (P, ny)
        Predicted outputs ``y(k+1) .. y(k+P)`` in engineering units for the planned moves.
    planned_inputs : ndarray, shape (M, nu)
        Planned inputs ``u(k) .. u(k+M-1)``, engineering units (first row = ``commands``).
    valid_outputs : ndarray of bool, shape (ny,)
        Which measured outputs passed the plausibility and NaN checks this step.
    clamped : bool
        The final engineering-unit clamp changed the solver's move (numerical tolerance).
    disturbance : ndarray, shape (ny,)
        Estimated output disturbance (engineering units of the outputs).
    step_time_s : float
        Wall time of the whole step (validation, estimator, QP, clamp), s.
    step_cpu_time_s : float
        CPU time of the calling thread over the same span, s (where measured, else 0): the
        wall time less what the step spent waiting for a core.
    """

    commands: np.ndarray
    send: bool
    mode: Mode
    level: Level
    status: str
    message: str = ''
    time_s: float = 0.0
    solver_status: str = 'none'
    solve_time_s: float = 0.0
    iterations: int = 0
    predicted_outputs: np.ndarray = field(default_factory=lambda: _empty((0, 0)))
    planned_inputs: np.ndarray = field(default_factory=lambda: _empty((0, 0)))
    valid_outputs: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    clamped: bool = False
    disturbance: np.ndarray = field(default_factory=lambda: np.zeros(0))
    step_time_s: float = 0.0
    step_cpu_time_s: float = 0.0
