"""The ``closed_loop_mpc`` graph around a 2x2 controller, without ROS, at the plant rate.

:class:`MpcLoop` plays what the graph's nodes do between the plant and a
:class:`tse_mpc.mpc_core.MpcController` (or :class:`tse_mpc.pi_control.PiController`):

- the ``ewma_filter`` node filters every raw die P_m sample (eq. 4.10, alpha = 0.03 at 10 Hz
  by default) and the controller reads the filtered value, T_m raw (the graph's wiring);
- the ``mpc`` node's timer takes a sample every t_s: ``controller.step([T_m, P_m_f], t, u)``
  with the measured N and F, and holds the commands of a move that says ``send``;
- AUTO is engaged once, at ``enable_at_s``, the way ``~/enable`` does it: bumpless from the
  commands the actuators hold (the node's default), or from the measured inputs.

Benchmarks and tests call :meth:`MpcLoop.sample` once per plant step, so they run the same
controller code as the node with the same filter and sampling; the node itself adds the DDS
plumbing, the actuator supervision and the diagnostics.  No ROS import.
"""
from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from tse_mpc.control_move import ControlMove, Mode
from tse_mpc.ewma import EwmaFilter, THESIS_ALPHA

__all__ = ['Controller2x2', 'MpcLoop']


class Controller2x2(Protocol):
    """What the loop needs of a T_m/P_m controller (MpcController and PiController have it)."""

    @property
    def mode(self) -> Mode:
        """MANUAL or AUTO."""

    def set_setpoint(self, setpoint: np.ndarray) -> None:
        """Set-points [T_m degC, P_m psi]."""

    def set_auto(self, auto: bool, measured_inputs: np.ndarray | None = None, *,
                 start_from: np.ndarray | None = None) -> tuple[bool, str]:
        """Switch AUTO / MANUAL."""

    def step(self, measurement: np.ndarray, time_s: float,
             measured_inputs: np.ndarray | None = None) -> ControlMove:
        """One controller sample."""


def _value(v: float | None) -> float:
    return math.nan if v is None else float(v)


class MpcLoop:
    """EWMA of P_m, controller samples every t_s and the held commands of a 2x2 loop.

    Parameters
    ----------
    controller : Controller2x2
        The controller (its own t_s is ``ts_s``).
    commands : array_like, shape (2,)
        The commands [N rpm, F kg/h] the actuators hold at the start.
    ts_s : float
        Controller sample time, s; a whole multiple of ``dt_s``.
    dt_s : float
        Plant step, s (the raw 10 Hz sensor period by default).
    pm_alpha : float
        EWMA weight of the P_m filter, in (0, 1] (1 = unfiltered).
    enable_at_s : float or None
        Time (s) of the one ``~/enable true``; None: stay in MANUAL until :meth:`enable`.
    start_from_commands : bool
        True (the node): AUTO starts from the commands the actuators hold; False: from the
        measured inputs (N includes the drive's offset).

    Raises
    ------
    ValueError
        ``ts_s`` not a positive multiple of ``dt_s``, or bad ``commands``/``pm_alpha``.
    """

    def __init__(self, controller: Controller2x2, commands: NDArray[np.float64] | list[float],
                 ts_s: float, dt_s: float = 0.1, *, pm_alpha: float = THESIS_ALPHA['die/melt_pressure'],
                 enable_at_s: float | None = None, start_from_commands: bool = True) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0 and math.isfinite(ts_s) and ts_s > 0.0):
            raise ValueError(f'ts_s={ts_s!r} and dt_s={dt_s!r} must be finite and > 0')
        ratio = ts_s / dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f'ts_s={ts_s:g} s must be a whole multiple of dt_s={dt_s:g} s')
        cmd = np.array(commands, dtype=float)
        if cmd.shape != (2,) or not np.all(np.isfinite(cmd)):
            raise ValueError(f'commands must be 2 finite values [rpm, kg/h], got {commands!r}')
        self.controller = controller
        self.ts_s = float(ts_s)
        self.dt_s = float(dt_s)
        self._every = int(round(ratio))
        self._pm_filter = EwmaFilter(pm_alpha)
        self.commands = cmd
        self.enable_at_s = enable_at_s
        self.start_from_commands = bool(start_from_commands)
        self.last_move: ControlMove | None = None
        self.enable_message = ''
        self._k = 0

    @property
    def auto(self) -> bool:
        """True while the controller is in AUTO."""
        return self.controller.mode is Mode.AUTO

    def set_setpoint(self, tm_c: float, pm_psi: float) -> None:
        """New set-points (degC, psi), as ``ros2 param set`` on the node does."""
        self.controller.set_setpoint(np.array([tm_c, pm_psi], dtype=float))

    def enable(self, measured_inputs: NDArray[np.float64]) -> tuple[bool, str]:
        """``~/enable true``: AUTO, bumpless (see ``start_from_commands``)."""
        start = self.commands.copy() if self.start_from_commands else None
        ok, why = self.controller.set_auto(True, measured_inputs, start_from=start)
        self.enable_message = why
        return ok, why

    def sample(self, time_s: float, melt_temperature_c: float | None,
               melt_pressure_psi: float | None, screw_speed_rpm: float | None,
               feed_rate_kg_h: float | None) -> ControlMove | None:
        """Feed one plant step's measurements (None: not sent); the move on a controller
        sample (None between samples). :attr:`commands` holds what the actuators follow.
        """
        pm = self._pm_filter.step(_value(melt_pressure_psi)).value
        k = self._k
        self._k += 1
        if k % self._every:
            return None
        y = np.array([_value(melt_temperature_c), pm])
        u = np.array([_value(screw_speed_rpm), _value(feed_rate_kg_h)])
        u_meas = u if np.all(np.isfinite(u)) else None
        if (self.enable_at_s is not None and time_s >= self.enable_at_s and not self.auto
                and u_meas is not None):
            ok, _ = self.enable(u_meas)
            if ok:
                self.enable_at_s = None
        move = self.controller.step(y, time_s, u_meas)
        self.last_move = move
        if move.send and np.all(np.isfinite(move.commands)):
            self.commands = np.array(move.commands, dtype=float)
        return move
