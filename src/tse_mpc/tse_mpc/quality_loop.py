"""The ``closed_loop_quality`` graph without ROS, at the plant rate.

:class:`QualityLoop` plays, every plant step dt (0.1 s), what the graph's nodes do around the
plant, with the cores the nodes run:

- ``mpc`` (+ ``ewma_filter``): :class:`tse_mpc.mpc_loop.MpcLoop`, holding T_m and P_m at
  their set-points with N and F (or fixed N and F when there is no MPC);
- ``soft_sensor``: the tick means of the raw die T_m and P_m (the node's
  :class:`tse_mpc.soft_sensor.TickAverager`) and the latest N and F, every t_s (1 s), into
  :class:`tse_mpc.soft_sensor.SoftSensor`; every lab result as it arrives;
- ``quality_controller``: :class:`tse_mpc.quality_control.QualityController` every its t_s
  (2 s) on the soft-sensed MI, the measured blend and feed rate; its blend command goes to
  the plant in AUTO;
- the simulator's lab (duck-typed: ``step(t, mi, eta)`` and ``pop_ready(t)``, the sim node's
  :class:`tse_sim.lab_samples.LabSampler`).

What the actuators received is logged on the wire, every plant step (:attr:`QualityRecord.wire`),
so bound and rate checks count what was sent, at its true spacing, not a limiter's output.
No ROS and no ``tse_sim`` import: the plant, its commands and the lab are duck-typed.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from tse_mpc.mpc_loop import MpcLoop
from tse_mpc.quality_control import QualityController, QualityMove
from tse_mpc.soft_sensor import SoftSensor, SoftSensorEstimate, TickAverager

__all__ = ['Lab', 'QualityLoop', 'QualityRecord']


class Lab(Protocol):
    """What the loop needs of the lab."""

    def step(self, t: float, melt_index: float | None, viscosity: float | None) -> Any:
        """Advance to ``t`` with the true die MI (g/10 min) and viscosity (Pa*s)."""

    def pop_ready(self, t: float) -> list[Any]:
        """Lab results (:class:`tse_bringup.lab_result.LabResult`) ready at ``t``."""


def _value(v: float | None) -> float:
    return math.nan if v is None else float(v)


@dataclass
class QualityRecord:
    """What a run recorded.

    ``tick`` columns (one row per soft-sensor tick, s, g/10 min, fraction, rpm, kg/h, degC,
    psi): ``t``, ``mi_true``, ``mi_soft``, ``mi_soft_std``, ``mi_lab_last`` (the latest lab
    result as it arrived: what an operator without a soft sensor holds), ``blend_die``,
    ``blend_measured``, ``n``, ``f``, ``f_delivered``, ``tm``, ``pm``, ``tm_sp``, ``pm_sp``,
    ``mi_sp``. ``wire``: per plant step ``t`` and the commands sent ``n_cmd``, ``f_cmd``,
    ``blend_cmd``. ``status``: soft sensor and quality controller status per tick.
    """

    tick: dict[str, list[float]] = field(default_factory=dict)
    wire: dict[str, list[float]] = field(default_factory=dict)
    soft_status: list[str] = field(default_factory=list)
    quality_status: list[str] = field(default_factory=list)
    lab_results: list[Any] = field(default_factory=list)

    def arrays(self) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """``(tick, wire)`` as numpy arrays."""
        return ({k: np.asarray(v, float) for k, v in self.tick.items()},
                {k: np.asarray(v, float) for k, v in self.wire.items()})


_TICK = ('t', 'mi_true', 'mi_soft', 'mi_soft_std', 'mi_lab_last', 'blend_die',
         'blend_measured', 'n', 'f', 'f_delivered', 'tm', 'pm', 'tm_sp', 'pm_sp', 'mi_sp')
_WIRE = ('t', 'n_cmd', 'f_cmd', 'blend_cmd')


class QualityLoop:
    """Plant, MPC, soft sensor, MI controller and lab, stepped at the plant rate.

    Parameters
    ----------
    plant
        ``reset()`` and ``step(commands)`` returning measurements with the fields of
        :class:`tse_sim.plant.Measurements` (``blend_fraction``, ``melt_index_g_10min``,
        ``viscosity_pa_s`` included); ``delivered_feed_kg_h``.
    make_commands : callable
        ``(n_rpm, f_kg_h, blend) -> commands`` for ``plant.step`` (blend None: keep).
    soft_sensor : SoftSensor
    lab : Lab
    commands : tuple of 3 float
        The commands the actuators hold at the start: N rpm, F kg/h, blend fraction.
    mpc : MpcLoop, optional
        Without it N and F stay at ``commands`` (or what :meth:`set_commands` sets).
    quality : QualityController, optional
        Without it the blend stays at ``commands[2]`` (or what :meth:`set_commands` sets).
    dt_s, soft_ts_s : float
        Plant step and soft-sensor tick, s (the tick a whole multiple of the step).
    """

    def __init__(self, plant: Any, make_commands: Callable[[float, float, float | None], Any],
                 soft_sensor: SoftSensor, lab: Lab, commands: tuple[float, float, float], *,
                 mpc: MpcLoop | None = None, quality: QualityController | None = None,
                 dt_s: float = 0.1, soft_ts_s: float = 1.0) -> None:
        ratio = soft_ts_s / dt_s
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f'soft_ts_s={soft_ts_s:g} s must be a whole multiple of '
                             f'dt_s={dt_s:g} s')
        self.plant = plant
        self.make_commands = make_commands
        self.soft = soft_sensor
        self.lab = lab
        self.mpc = mpc
        self.quality = quality
        self.dt_s = float(dt_s)
        self._soft_every = int(round(ratio))
        q_ratio = (quality.settings.ts_s / dt_s) if quality is not None else 1.0
        if abs(q_ratio - round(q_ratio)) > 1e-9:
            raise ValueError('the quality controller t_s must be a whole multiple of dt_s')
        self._q_every = int(round(q_ratio))
        self.n_cmd, self.f_cmd, self.blend_cmd = (float(c) for c in commands)
        self._tm, self._pm = TickAverager(), TickAverager()
        self._latest: dict[str, tuple[float, float]] = {}
        self.estimate: SoftSensorEstimate | None = None
        self.quality_move: QualityMove | None = None
        self.mi_lab_last = math.nan
        self.record = QualityRecord(tick={k: [] for k in _TICK}, wire={k: [] for k in _WIRE})
        self.setpoints = (math.nan, math.nan)
        self._k = 0
        self.last = plant.reset()

    def set_commands(self, n_rpm: float | None = None, f_kg_h: float | None = None,
                     blend: float | None = None) -> None:
        """Operator commands (in MANUAL): what a ``ros2 topic pub`` on the command topics does."""
        if n_rpm is not None:
            self.n_cmd = float(n_rpm)
        if f_kg_h is not None:
            self.f_cmd = float(f_kg_h)
        if blend is not None:
            self.blend_cmd = float(blend)
        if self.mpc is not None:
            self.mpc.commands = np.array([self.n_cmd, self.f_cmd])

    def set_setpoints(self, tm_c: float, pm_psi: float) -> None:
        """MPC set-points (degC, psi)."""
        self.setpoints = (float(tm_c), float(pm_psi))
        if self.mpc is not None:
            self.mpc.set_setpoint(tm_c, pm_psi)

    @property
    def time_s(self) -> float:
        """Plant time of the last step, s."""
        return float(self.last.time_s)

    def step(self) -> None:
        """One plant step and whatever node timers fall on it."""
        if self.mpc is not None:
            self.n_cmd, self.f_cmd = (float(c) for c in self.mpc.commands)
        w = self.record.wire
        m = self.plant.step(self.make_commands(self.n_cmd, self.f_cmd, self.blend_cmd))
        self.last = m
        t = float(m.time_s)
        w['t'].append(t)
        w['n_cmd'].append(self.n_cmd)
        w['f_cmd'].append(self.f_cmd)
        w['blend_cmd'].append(self.blend_cmd)
        for key, v in (('n', m.screw_speed_rpm), ('f', m.feed_rate_kg_h),
                       ('blend', m.blend_fraction)):
            if v is not None and math.isfinite(v):
                self._latest[key] = (float(v), t)
        if m.die_melt_temperature_c is not None:
            self._tm.add(m.die_melt_temperature_c, t)
        if m.die_melt_pressure_psi is not None:
            self._pm.add(m.die_melt_pressure_psi, t)
        if self.mpc is not None:
            self.mpc.sample(t, m.die_melt_temperature_c, m.die_melt_pressure_psi,
                            m.screw_speed_rpm, m.feed_rate_kg_h)
        self.lab.step(t, m.melt_index_g_10min, m.viscosity_pa_s)
        for r in self.lab.pop_ready(t):
            self.record.lab_results.append(r)
            self.soft.apply_lab_result(r)
            self.mi_lab_last = float(r.melt_index_g_10min)
        k = self._k
        self._k += 1
        if k % self._soft_every == 0:
            self._soft_tick(t, m)
        if self.quality is not None and k % self._q_every == 0:
            self._quality_tick(t)

    def _soft_tick(self, t: float, m: Any) -> None:
        (tm, tm_at), (pm, pm_at) = self._tm.take(), self._pm.take()
        n, n_at = self._latest.get('n', (math.nan, None))
        f, f_at = self._latest.get('f', (math.nan, None))
        est = self.soft.step(t, [tm, pm, n, f], [tm_at, pm_at, n_at, f_at])
        self.estimate = est
        row = self.record.tick
        blend_meas = self._latest.get('blend', (math.nan, 0.0))[0]
        q = self.quality
        for key, v in (('t', t), ('mi_true', _value(m.melt_index_g_10min)),
                       ('mi_soft', est.melt_index), ('mi_soft_std', est.melt_index_std),
                       ('mi_lab_last', self.mi_lab_last),
                       ('blend_die', _value(getattr(self.plant, 'blend_at_die', None))),
                       ('blend_measured', blend_meas), ('n', n), ('f', f),
                       ('f_delivered', _value(getattr(self.plant, 'delivered_feed_kg_h',
                                                      None))),
                       ('tm', tm), ('pm', pm), ('tm_sp', self.setpoints[0]),
                       ('pm_sp', self.setpoints[1]),
                       ('mi_sp', q.setpoint if q is not None else math.nan)):
            row[key].append(float(v))
        self.record.soft_status.append(est.status)
        self.record.quality_status.append(self.quality_move.status if self.quality_move
                                          else '')

    def _quality_tick(self, t: float) -> None:
        est = self.estimate
        mi = est.melt_index if est is not None else math.nan
        ok = est is not None and est.status == 'ok'
        blend = self._latest.get('blend', (math.nan, 0.0))[0]
        f = self._latest.get('f', (math.nan, 0.0))[0]
        move = self.quality.step(t, mi, ok, blend, f,
                                 mi_reason='' if est is None else est.status)
        self.quality_move = move
        if move.send and math.isfinite(move.command):
            self.blend_cmd = float(move.command)

    def run(self, duration_s: float,
            schedule: Callable[[float, QualityLoop], None] | None = None,
            progress: Callable[[float], None] | None = None) -> QualityRecord:
        """Step until ``duration_s`` of plant time; ``schedule(t, loop)`` before each step
        (operator actions), ``progress(t)`` every simulated minute."""
        n = int(round(duration_s / self.dt_s))
        for i in range(n):
            if schedule is not None:
                schedule(round(i * self.dt_s, 9), self)
            self.step()
            if progress is not None and i % 600 == 0:
                progress(self.time_s)
        return self.record
