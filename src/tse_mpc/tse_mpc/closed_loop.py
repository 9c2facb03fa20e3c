"""Pure-Python closed loop of a multimodel controller (T_m by N) against a plant.

:class:`ClosedLoop` plays, at the plant rate dt (s), what the node graph does around the
plant: the ``scheduler`` node's weights h_i(N) (thesis eq. 7.4) from the measured screw
speed, and the controller node's two timers on the same :class:`MultimodelLoop` the node
uses: a controller sample every t_s and, every dt, the command sent to the drive moved
towards the controller's latest command within the rate limit. The feed rate F stays at its
set-point (the nodes do not touch it). :func:`run_closed_loop` runs it against a
:class:`tse_sim.plant.ExtruderPlant` (or anything with its ``reset``, ``step`` and
``held_commands``) and returns a :class:`tse_mpc.speed_range.ClosedLoopRecord`.

No ROS and no ``tse_sim`` import (``tse_mpc`` does not depend on the simulator): the plant,
its measurements and its commands are duck-typed (:class:`Plant`).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from tse_mpc.loop_controllers import SampleResult
from tse_mpc.memberships import RegimeMemberships
from tse_mpc.multimodel_loop import MultimodelLoop
from tse_mpc.speed_range import ClosedLoopRecord

__all__ = ['Measurements', 'Commands', 'Plant', 'ClosedLoop', 'run_closed_loop']


class Measurements(Protocol):
    """The sensor values the loop reads (:class:`tse_sim.plant.Measurements`); None: not
    sent this step."""

    @property
    def die_melt_temperature_c(self) -> float | None:
        """T_m, degC."""

    @property
    def screw_speed_rpm(self) -> float | None:
        """Measured N, rpm."""


class Commands(Protocol):
    """Actuator commands (:class:`tse_sim.plant.Commands`, a dataclass)."""

    screw_speed_rpm: float
    feed_rate_kg_h: float


class Plant(Protocol):
    """What the runner needs of a plant (:class:`tse_sim.plant.ExtruderPlant` has it)."""

    @property
    def held_commands(self) -> Commands:
        """The commands the actuators follow (rpm, kg/h)."""

    def reset(self) -> Measurements:
        """Back to the rest point; the measurements there."""

    def step(self, cmd: Commands | None = None) -> Measurements:
        """Advance one plant step under ``cmd`` (None: keep the held commands); the
        measurements at the new time."""


def _value(v: float | None) -> float:
    """A measurement as a float, NaN when the sensor sent nothing."""
    return math.nan if v is None else float(v)


class ClosedLoop:
    """A multimodel controller node and its scheduler, stepped at the plant rate.

    Parameters
    ----------
    loop : MultimodelLoop
        The controller loop (the node's per-tick logic).
    memberships : RegimeMemberships
        The scheduler's memberships; the controller gets the weights of its regimes by name
        (a single-regime controller gets ``[1]``, as the nodes do).
    ts_s : float
        Controller sample time t_s (s): a sample every ``round(ts_s / dt_s)`` steps, the
        first at the start.
    dt_s : float
        Plant step and command publication period (s).
    weights_timeout_s : float
        Weights older than this (s; the measured N was missing or not finite since) are
        unusable: the controller holds.
    """

    def __init__(self, loop: MultimodelLoop, memberships: RegimeMemberships, ts_s: float,
                 dt_s: float = 0.1, weights_timeout_s: float = 2.0) -> None:
        if not (dt_s > 0.0 and ts_s > 0.0):
            raise ValueError(f'ts_s and dt_s must be > 0, got {ts_s}, {dt_s}')
        names = loop.names
        missing = [n for n in names if n not in memberships.names]
        if len(names) > 1 and missing:
            raise ValueError(f'controller regimes {missing} are not among the scheduler '
                             f'regimes {list(memberships.names)}')
        self.loop = loop
        self.memberships = memberships
        self.ts_s = float(ts_s)
        self.dt_s = float(dt_s)
        self.every = max(1, int(round(ts_s / dt_s)))
        self.weights_timeout_s = float(weights_timeout_s)
        self._index = None if len(names) == 1 else [memberships.names.index(n) for n in names]
        self.weights: NDArray[np.float64] | None = None     # the scheduler's, all regimes
        self._t_weights: float | None = None
        self.sampled: SampleResult | None = None            # the sample of the last step
        self._ticks = 0
        self._held: Commands | None = None

    def _schedule(self, t_s: float, speed_rpm: float) -> tuple[NDArray[np.float64] | None, str]:
        """The scheduler's weights (kept from the last finite N) and the controller's."""
        if math.isfinite(speed_rpm):
            self.weights, self._t_weights = self.memberships.weights(speed_rpm), t_s
        if self._index is None:
            return np.ones(1), ''
        if self.weights is None or self._t_weights is None:
            return None, 'no weights yet'
        if t_s - self._t_weights > self.weights_timeout_s:
            return None, f'weights stale (> {self.weights_timeout_s} s)'
        return self.weights[self._index], ''

    def start(self, t_s: float, m: Measurements, held: Commands, setpoint_c: float) -> None:
        """AUTO from the commands the actuators hold, the controller started at rest on
        ``m`` (no tracking sample: the loop is in AUTO from ``t_s`` on)."""
        y = _value(m.die_melt_temperature_c)
        speed = _value(m.screw_speed_rpm)
        h, _ = self._schedule(t_s, speed)
        self.loop.engage(t_s, y if math.isfinite(y) else None, y, held.screw_speed_rpm, h,
                         setpoint_c, speed, track=False)
        self._held = held
        self._ticks = 0

    def step(self, t_s: float, m: Measurements, setpoint_c: float) -> Commands | None:
        """One plant step: weights, the controller sample when due, the ramped command.

        Returns the commands to send: the held ones of :meth:`start` with the new N (rpm;
        F unchanged), None when the loop sends nothing.
        """
        y = _value(m.die_melt_temperature_c)
        speed = _value(m.screw_speed_rpm)
        h, why = self._schedule(t_s, speed)
        self.sampled = None
        if self._ticks % self.every == 0 and self.loop.auto:
            self.sampled = self.loop.control(t_s, y, setpoint_c, h, speed, why)
        self._ticks += 1
        out = self.loop.ramp(self.dt_s, t_s)
        if out is None or self._held is None:
            return None
        return dataclasses.replace(self._held, screw_speed_rpm=out)  # type: ignore[type-var]


def run_closed_loop(plant: Plant, loop: ClosedLoop, reference: Callable[[float], float],
                    duration_s: float,
                    on_sample: Callable[[float, SampleResult], None] | None = None
                    ) -> ClosedLoopRecord:
    """Run ``loop`` against ``plant`` from its rest point for ``duration_s`` (s).

    Parameters
    ----------
    plant : Plant
        Reset here; stepped every ``loop.dt_s`` (its own step must be the same).
    loop : ClosedLoop
        Started in AUTO at t = 0 from the plant's held commands.
    reference : callable
        T_m set-point (degC) at time t (s), e.g. ``Staircase.setpoint_at``.
    duration_s : float
        Length of the run (s): ``round(duration_s / dt)`` plant steps.
    on_sample : callable, optional
        Called with (t, result) after every controller sample.

    Returns
    -------
    ClosedLoopRecord
        At every step t: the measurements at t, the set-point, the command sent at t (held
        over the step), the screw-speed command the plant applied over the step (its
        ``held_commands`` after the step: what bound and rate violations are counted on) and
        the scheduler's weights.
    """
    dt = loop.dt_s
    plant_dt = getattr(plant, 'dt_s', dt)
    if abs(plant_dt - dt) > 1e-12:
        raise ValueError(f'plant step {plant_dt} s differs from the loop step {dt} s')
    n_steps = int(round(duration_s / dt))
    rec = {k: np.empty(n_steps) for k in ('t', 'y', 'r', 'n', 'u', 'a')}
    m = plant.reset()
    held = plant.held_commands
    loop.start(0.0, m, held, float(reference(0.0)))
    out = held.screw_speed_rpm
    w = np.empty((n_steps, loop.memberships.n_regimes))
    for k in range(n_steps):
        t = k * dt
        r = float(reference(t))
        cmd = loop.step(t, m, r)
        if loop.sampled is not None and on_sample is not None:
            on_sample(t, loop.sampled)
        if cmd is not None:
            out = cmd.screw_speed_rpm
        rec['t'][k], rec['y'][k], rec['r'][k] = t, _value(m.die_melt_temperature_c), r
        rec['n'][k], rec['u'][k] = _value(m.screw_speed_rpm), out
        w[k] = loop.weights if loop.weights is not None else np.nan
        m = plant.step(cmd)
        rec['a'][k] = float(plant.held_commands.screw_speed_rpm)
    return ClosedLoopRecord(rec['t'], rec['y'], rec['r'], rec['n'], rec['u'], w,
                            applied_rpm=rec['a'])
