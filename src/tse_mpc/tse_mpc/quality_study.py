"""Quality runs on the same cores as the nodes: grade changes and soft-sensor evaluation.

:func:`run_grade_changes` builds the ``closed_loop_quality`` graph's loop
(:class:`tse_mpc.quality_loop.QualityLoop`) with the node defaults of the MPC (holding T_m and
P_m), the soft sensor and the MI controller, and plays a list of grade changes on it:

- the operator's part of a grade change is the new MI set-point of the ``quality_controller``
  and the new grade's T_m / P_m set-points of the ``mpc`` (the recipe);
- ``planned=True``: the MI controller plays its optimised transition and the MPC set-points
  follow the plan's predicted die material (:func:`tse_mpc.grade_transition.setpoint_trajectory`);
  ``planned=False``: the naive change, a (rate-limited) step of the blend and a step of the
  MPC set-points at the moment of the change;
- ``quality=False`` leaves the blend to the recipe (a step at the change, no MI loop): the
  soft sensor is then judged on its own.

The plant, its commands and the lab are passed in (``tse_mpc`` does not import the simulator):
``tse_sim.plant.ExtruderPlant``, ``tse_sim.plant.Commands`` and
``tse_sim.lab_samples.LabSampler`` in the benchmarks and tests.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from tse_mpc.grade_transition import setpoint_trajectory
from tse_mpc.limits import InputLimits
from tse_mpc.model_file import load_model_file
from tse_mpc.mpc_core import MpcController, MpcSettings
from tse_mpc.mpc_loop import MpcLoop
from tse_mpc.quality_control import QualityController, QualitySettings
from tse_mpc.quality_loop import QualityLoop, QualityRecord
from tse_mpc.soft_sensor import SoftSensor, load_process_model, load_soft_sensor_file

__all__ = ['Grade', 'GradeChange', 'MPC_LIMITS', 'grade_of', 'node_default_mpc', 'run_grade_changes',
           'tick_arrays']

#: The ``mpc`` node's default bounds and rate limits: N 110-170 rpm at 5 rpm/s, F 2-10 kg/h
#: at 0.1 kg/h/s.
MPC_LIMITS = InputLimits((110.0, 2.0), (170.0, 10.0), (5.0, 0.1))


@dataclass(frozen=True)
class Grade:
    """A grade's recipe: blend (HDPE1 fraction), MI (g/10 min), T_m (degC) and P_m (psi)
    set-points of the MPC at the nominal N and F."""

    blend: float
    melt_index: float
    tm_c: float
    pm_psi: float


@dataclass(frozen=True)
class GradeChange:
    """The operator changes to ``grade`` at ``t_s`` (s of plant time)."""

    t_s: float
    grade: Grade


def node_default_mpc(model: str = 'thesis_ch6') -> MpcController:
    """An MPC with the ``mpc`` node's defaults (P 70, M 1, weights 3 / 1 / 0.01 / 0.1)."""
    return MpcController(load_model_file(model), MpcSettings(limits=MPC_LIMITS))


def run_grade_changes(plant: Any, make_commands: Callable[[float, float, float | None], Any],
                      lab: Any, start: Grade, changes: Sequence[GradeChange],
                      duration_s: float, *, planned: bool = True, quality: bool = True,
                      soft_sensor_file: str = 'soft_sensor_thesis_ch6',
                      quality_settings: QualitySettings | None = None,
                      enable_at_s: float = 600.0, start_commands: tuple[float, float] = (
                          139.0, 6.0),
                      progress: Callable[[float], None] | None = None) -> QualityRecord:
    """Run the quality loop through ``changes``; the record (see :class:`QualityRecord`).

    The plant starts at rest at its nominal point and is fed ``start.blend`` from t = 0; the
    MPC and (with ``quality``) the MI controller are switched to AUTO at ``enable_at_s``,
    once the extruder is full of the start grade and the soft sensor has warmed up.
    """
    model = load_soft_sensor_file(soft_sensor_file)
    soft = SoftSensor(model, load_process_model(model))
    mpc = MpcLoop(node_default_mpc(), list(start_commands), ts_s=1.0, enable_at_s=enable_at_s)
    settings = quality_settings or QualitySettings(planned=planned)
    if settings.planned != planned:
        raise ValueError(f'quality_settings.planned={settings.planned} but planned={planned}')
    qc = QualityController(settings=settings, setpoint_mi=start.melt_index) if quality else None
    loop = QualityLoop(plant, make_commands, soft, lab, (*start_commands, start.blend),
                       mpc=mpc, quality=qc)
    loop.set_setpoints(start.tm_c, start.pm_psi)
    pending = sorted(changes, key=lambda c: c.t_s)
    state: dict[str, Any] = {'grade': start, 'change': None, 'plan': None, 'traj': None,
                             'enabled': False}

    def schedule(t: float, lp: QualityLoop) -> None:
        if qc is not None and not state['enabled'] and t >= enable_at_s:
            blend = lp.last.blend_fraction
            ok, why = qc.set_auto(True, blend)
            if not ok:
                raise RuntimeError(f'MI controller refused AUTO at {t:g} s: {why}')
            state['enabled'] = True
        while pending and t >= pending[0].t_s:
            ch = pending.pop(0)
            old, new = state['grade'], ch.grade
            state.update(grade=new, change=(ch.t_s, old), plan=None, traj=None)
            if qc is not None:
                qc.set_setpoint(new.melt_index)
            else:
                lp.set_commands(blend=new.blend)
            if not planned or qc is None:
                lp.set_setpoints(new.tm_c, new.pm_psi)
        if planned and qc is not None and state['change'] is not None:
            plan = qc.last_plan
            if plan is not None and plan is not state['plan']:
                _, old = state['change']
                new = state['grade']
                state['plan'] = plan
                state['traj'] = (t, plan, setpoint_trajectory(plan, old.tm_c, new.tm_c),
                                 setpoint_trajectory(plan, old.pm_psi, new.pm_psi))
            if state['traj'] is not None:
                t0, plan, tm_traj, pm_traj = state['traj']
                k = plan.at(t - t0)
                lp.set_setpoints(float(tm_traj[k]), float(pm_traj[k]))

    return loop.run(duration_s, schedule, progress)


def grade_of(blend: float, melt_index: float, offsets_tm_c: float, offsets_pm_psi: float,
             tm0_c: float = 211.0, pm0_psi: float = 350.0) -> Grade:
    """A recipe from the steady offsets of a blend relative to the model's nominal point."""
    if not all(math.isfinite(v) for v in (blend, melt_index, offsets_tm_c, offsets_pm_psi)):
        raise ValueError('grade_of: non-finite recipe values')
    return Grade(float(blend), float(melt_index), tm0_c + offsets_tm_c, pm0_psi + offsets_pm_psi)


def tick_arrays(record: QualityRecord) -> dict[str, np.ndarray]:
    """The record's tick columns as arrays (shortcut)."""
    return record.arrays()[0]
