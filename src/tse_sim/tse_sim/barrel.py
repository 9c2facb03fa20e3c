"""Five barrel heating zones under local PI control (thesis ch. 3).

Each zone is a lumped first-order thermal model in "rise over ambient" units:

.. math:: \\tau_i \\dot T_i = T_a + H_i u_i + Q_i (N / N_0)^{1.8} - C_i c_i - T_i

with heater fraction :math:`u_i \\in [0, 1]` from a positional PI(D) with
conditional-integration anti-windup, a cooling relay :math:`c_i \\in \\{0, 1\\}` with
hysteresis (on above SP + on, off below SP + off; the heater is held at 0 while cooling, as a
heat/cool controller does), and viscous heat :math:`Q_i` that scales like the dissipated
power :math:`N^{n+1} = N^{1.8}` (eq. 4.1-4.7).  Zone 4 (kneading blocks) receives so much
viscous heat that its heater output reaches zero at 200 rpm; above that its cooling relay
cycles and the zone swings between about SP + off and SP + on (a relay limit cycle), as the
thesis reports (the melt then runs more than 6 degC above zone 4).
Discretised exactly for a constant input over one step
(:math:`T_{k+1} = a T_k + (1 - a) T_{\\infty}`); the relay and PI run once per step.
"""
from __future__ import annotations

import math

from tse_sim.profile import N_ZONES, BarrelSpec

__all__ = ['BarrelZones']


class BarrelZones:
    """The five zones; ``temperatures_c`` holds the zone temperatures in degC.

    Parameters
    ----------
    spec : BarrelSpec
        Zone parameters from the profile.
    nominal_speed_rpm : float
        N_0 of the viscous-heat scaling, rpm.
    dt_s : float
        Step, s.
    """

    def __init__(self, spec: BarrelSpec, nominal_speed_rpm: float, dt_s: float) -> None:
        self.spec = spec
        self._n0 = float(nominal_speed_rpm)
        self._dt = float(dt_s)
        self._a = [math.exp(-dt_s / tau) for tau in spec.time_constants_s]
        self._sp = list(spec.setpoints_c)
        self.temperatures_c = list(spec.setpoints_c)
        self.heater = [0.0] * N_ZONES
        self.cooling = [False] * N_ZONES
        self._integral = [0.0] * N_ZONES
        self._prev_err = [0.0] * N_ZONES

    def steady_heater(self, speed_rpm: float) -> list[float]:
        """Heater fractions that hold every zone at its set-point at ``speed_rpm`` (unclamped)."""
        s = self.spec
        q = (max(speed_rpm, 0.0) / self._n0) ** 1.8
        return [(self._sp[i] - s.ambient_c - s.viscous_rise_c[i] * q) / s.heater_rise_c[i]
                for i in range(N_ZONES)]

    def reset(self, speed_rpm: float) -> None:
        """Steady state at the set-points for screw speed ``speed_rpm`` (bumpless integrators).

        Zones whose steady heater output would be negative start at the heater limit 0 with
        the cooling relay off; they settle into their relay cycle within a few minutes.
        """
        s = self.spec
        self.temperatures_c = list(self._sp)
        self.cooling = [False] * N_ZONES
        self._prev_err = [0.0] * N_ZONES
        for i, u in enumerate(self.steady_heater(speed_rpm)):
            u = min(max(u, 0.0), 1.0)
            self.heater[i] = u
            kc = s.pid_kc[i]
            self._integral[i] = u / kc if kc > 0.0 else 0.0

    def step(self, speed_rpm: float) -> list[float]:
        """Advance one step at screw speed ``speed_rpm``; return the zone temperatures."""
        s = self.spec
        q = (max(speed_rpm, 0.0) / self._n0) ** 1.8
        dt = self._dt
        temps = self.temperatures_c
        for i in range(N_ZONES):
            t = temps[i]
            err = self._sp[i] - t
            # Cooling relay with hysteresis on the deviation; a heat/cool zone never heats
            # while its cooling is on (the heater's upper limit drops to 0).
            if s.cooling_rise_c[i] > 0.0:
                if self.cooling[i]:
                    if -err < s.cooling_off_below_c:
                        self.cooling[i] = False
                elif -err > s.cooling_on_above_c:
                    self.cooling[i] = True
            u_max = 0.0 if self.cooling[i] else 1.0
            kc = s.pid_kc[i]
            deriv = s.pid_td_s[i] * (err - self._prev_err[i]) / dt
            self._prev_err[i] = err
            integ = self._integral[i]
            u = kc * (integ + err + deriv)
            # Conditional integration: integrate only when not pushing further into a limit.
            if (u < u_max or err < 0.0) and (u > 0.0 or err > 0.0):
                integ += err * dt / s.pid_ti_s[i]
                self._integral[i] = integ
                u = kc * (integ + err + deriv)
            u = 0.0 if u < 0.0 else (u_max if u > u_max else u)
            self.heater[i] = u
            t_inf = (s.ambient_c + s.heater_rise_c[i] * u + s.viscous_rise_c[i] * q
                     - (s.cooling_rise_c[i] if self.cooling[i] else 0.0))
            a = self._a[i]
            temps[i] = a * t + (1.0 - a) * t_inf
        return temps
