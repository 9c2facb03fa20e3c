"""The per-tick logic of a multimodel controller node, without ROS.

:class:`MultimodelLoop` holds a :class:`tse_mpc.loop_controllers.LoopController`, the
screw-speed limits and the loop state: initialised or not, AUTO or MANUAL, the controller's
latest command (the *target*, taken every t_s) and the command sent to the drive (the
*output*, moved towards the target within the rate limit every publish period, so the
actuator never jumps). :meth:`MultimodelLoop.send_due` decides which outputs are sent: each
one that moved, and an unchanged one at least every refresh period, so a bridge's command
watchdog stays fed without ten identical commands a second.
:class:`tse_mpc.multimodel_node.MultimodelControllerNode` calls it from its timers and
services; :class:`tse_mpc.closed_loop.ClosedLoop` calls it at the plant rate.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import NDArray

from tse_mpc.control_move import Level
from tse_mpc.loop_controllers import LoopController, SampleResult
from tse_mpc.npi_control import SpeedLimits

__all__ = ['MultimodelLoop']


class MultimodelLoop:
    """Mode, target and ramped output of a multimodel controller (T_m by N).

    Parameters
    ----------
    controller : LoopController
        The n-PI or n-MPC behind the per-sample verbs.
    limits : SpeedLimits
        Screw-speed bounds (rpm) and rate limit (rpm/s) of the output.

    Attributes
    ----------
    initialised, auto : bool
        The controller has started; it is in AUTO (else MANUAL: no output).
    target : float or None
        The controller's latest command (rpm).
    output : float or None
        The last command sent to the drive (rpm).
    """

    def __init__(self, controller: LoopController, limits: SpeedLimits) -> None:
        self.controller = controller
        self.limits = limits
        self.initialised = False
        self.auto = False
        self.target: float | None = None
        self.output: float | None = None
        self._t_ramp_s: float | None = None      # clock time of the last ramp tick (s)
        self._sent: tuple[float, float] | None = None    # (value rpm, clock s) last sent

    @property
    def names(self) -> tuple[str, ...]:
        """Regimes whose weights the controller takes, in its order."""
        return self.controller.names

    def set_limits(self, limits: SpeedLimits) -> None:
        """Live change of the bounds and rate limit (the controller's too)."""
        self.limits = limits
        self.controller.set_limits(limits)

    def initialise(self, y: float | None, u: float) -> None:
        """Start the controller from the applied command ``u`` (rpm), T_m ``y`` (degC) if
        valid."""
        self.controller.initialise(y, u)
        self.initialised = True

    def engage(self, now_s: float, y_valid: float | None, y: float, u: float,
               h: NDArray[np.float64] | None, r: float | None, speed_rpm: float = math.nan,
               *, track: bool = True) -> None:
        """AUTO from the command the actuator holds, ``u`` (rpm): bumpless.

        ``y_valid`` is T_m (degC) when valid (else None), ``y`` the same with NaN. With
        ``track`` (the nodes) one tracking sample first aligns the controller with ``u``;
        without it the controller starts in AUTO from its initialisation (a simulation that
        starts at rest).
        """
        if not self.initialised:
            self.initialise(y_valid, u)
        if track:
            self.controller.track(now_s, y, u, h, r, speed_rpm)
        self.target = self.output = u
        self.auto = True
        self._sent = None

    def disengage(self) -> None:
        """MANUAL: no output; the controller tracks the applied command from now on."""
        self.auto = False
        self._sent = None

    def track(self, now_s: float, y: float, u: float, h: NDArray[np.float64] | None,
              r: float | None, speed_rpm: float = math.nan) -> None:
        """MANUAL sample: the controller follows the applied command ``u`` (rpm)."""
        self.controller.track(now_s, y, u, h, r, speed_rpm)
        self.target = self.output = u

    def control(self, now_s: float, y: float, r: float, h: NDArray[np.float64] | None,
                speed_rpm: float = math.nan, weights_reason: str = '') -> SampleResult:
        """AUTO sample (every t_s): the controller's command becomes the target.

        ``y`` T_m (degC, NaN when invalid), ``r`` set-point (degC), ``h`` weights (None when
        unusable, ``weights_reason`` says why), ``speed_rpm`` measured N. An output outside
        tightened bounds is reported as ``returning`` (it comes back at the rate limit).
        """
        res = self.controller.step(now_s, y, r, h, speed_rpm, weights_reason)
        if math.isfinite(res.command):
            self.target = res.command
        if self.output is not None and not self.limits.contains(self.output):
            res = dataclasses.replace(
                res, level=max(res.level, Level.WARN), status='returning',
                message=(f'command {self.output:.2f} rpm outside [{self.limits.u_min_rpm:g}, '
                         f'{self.limits.u_max_rpm:g}] rpm: returning at the rate limit'))
        return res

    def ramp(self, period_s: float, now_s: float | None = None) -> float | None:
        """Publish tick: the output moved towards the target by at most ``rate * period_s``
        (rpm), inside the bounds; None when nothing is to be sent (MANUAL, no target).

        With ``now_s`` (the clock the actuator lives on, s) the move is also at most
        ``rate * (now_s - the last tick)``: a starved node whose timer fires several times
        in a row on sim time (a loaded graph at 20x) sends them as one rate step, not as a
        burst of steps the drive receives together.
        """
        if not self.auto or self.target is None or self.output is None \
                or not math.isfinite(self.target):
            self._t_ramp_s = self._sent = None
            return None
        dt = period_s
        if now_s is not None:
            last, self._t_ramp_s = self._t_ramp_s, now_s
            if last is not None and now_s >= last:
                dt = min(period_s, now_s - last)
        self.output, _ = self.limits.apply(self.output, self.target, dt)
        return self.output

    def send_due(self, output: float, now_s: float, refresh_s: float) -> bool:
        """Whether the ramped ``output`` (rpm) is to be sent at ``now_s`` (clock s).

        True for the first output of an AUTO period, for one that differs from the last
        sent, and for an unchanged one ``refresh_s`` (s) or more after the last send (or
        when the clock went back); the caller sends every output this says True for.
        """
        last = self._sent
        if (last is None or output != last[0] or now_s < last[1]
                or now_s - last[1] >= refresh_s - 1e-9):
            self._sent = (output, now_s)
            return True
        return False
