"""Thesis ch. 6 runs in pure Python: MPC and PI baseline on the simulated extruder.

The plant is :class:`tse_sim.plant.ExtruderPlant` (``thesis_ch6`` profile: nonlinear
transforms, the N -> P_m path the MPC model lacks, +1 rpm drive offset, P_m noise, surging,
T_m heat-loss drift). Sensors at 10 Hz, P_m through the EWMA filter (alpha 0.03), the
controller at 1 s on the latest values; each controller starts in MANUAL at the nominal point
and switches to AUTO after 60 s (bumpless). Scenarios (thesis section 6.6):

* ``regulation``: 20 min at the nominal set-points (T_m drifts down slowly);
* ``tm_step``: T_m set-point 211 -> 212 degC after 2 min;
* ``pm_step``: P_m set-point 350 -> 370 psi after 2 min;
* ``polypropylene``: a handful of PP in the feed 5 min after AUTO.

Printed per run: IAE of T_m and P_m (filtered, after AUTO), mean error over the last 5 min,
time to reach 90 % of a set-point step, largest |dN| and |dF| per second of the commands,
and the final inputs.

Usage::

    .venv/bin/python bench/bench_mpc_plant.py [--minutes 20] [--seed 3]
"""
from __future__ import annotations

import argparse
import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')

import numpy as np  # noqa: E402

from tse_mpc.ewma import EwmaFilter  # noqa: E402
from tse_mpc.model_file import load_model_file  # noqa: E402
from tse_mpc.mpc_core import MpcController  # noqa: E402
from tse_mpc.pi_control import PiController  # noqa: E402
from tse_sim.events import PolypropyleneAddition  # noqa: E402
from tse_sim.plant import Commands, ExtruderPlant  # noqa: E402
from tse_sim.profile import load_profile  # noqa: E402

SPEC = load_model_file('thesis_ch6')


def run(kind: str, scenario: str, minutes: float, seed: int) -> dict:
    plant = ExtruderPlant(load_profile('thesis_ch6'), seed=seed, dt_s=0.1)
    ctrl = MpcController(SPEC) if kind == 'mpc' else PiController(SPEC)
    pm_filter = EwmaFilter(0.03)
    cmd = np.array([140.0, 6.0])
    meas = plant.reset()
    sp = np.array([211.0, 350.0])
    ctrl.set_setpoint(sp)
    t_auto, t_step = 60.0, None
    log = []
    n_steps = int(minutes * 600)
    for i in range(n_steps):
        meas = plant.step(Commands(float(cmd[0]), float(cmd[1])))
        pm = pm_filter.step(meas.die_melt_pressure_psi if meas.die_melt_pressure_psi is not None
                            else float('nan')).value
        if i % 10:
            continue
        t = meas.time_s
        if scenario == 'tm_step' and t_step is None and t >= t_auto + 120.0:
            sp = np.array([212.0, 350.0])
            t_step = t
        if scenario == 'pm_step' and t_step is None and t >= t_auto + 120.0:
            sp = np.array([211.0, 370.0])
            t_step = t
        if scenario == 'polypropylene' and t_step is None and t >= t_auto + 300.0:
            plant.inject(PolypropyleneAddition(0.5, 20.0))
            t_step = t
        ctrl.set_setpoint(sp)
        y = np.array([meas.die_melt_temperature_c if meas.die_melt_temperature_c is not None
                      else np.nan, pm])
        u_meas = np.array([meas.screw_speed_rpm or np.nan, meas.feed_rate_kg_h or np.nan])
        if t >= t_auto and ctrl.mode.value == 'manual':
            ok, why = ctrl.set_auto(True, u_meas)
            assert ok, why
        mv = ctrl.step(y, t, u_meas)
        if mv.send:
            cmd = mv.commands
        log.append((t, y[0], y[1], sp[0], sp[1], cmd[0], cmd[1], mv.status))
    return summarise(kind, scenario, log, t_auto, t_step)


def summarise(kind, scenario, log, t_auto, t_step) -> dict:
    t = np.array([r[0] for r in log])
    y = np.array([[r[1], r[2]] for r in log])
    sp = np.array([[r[3], r[4]] for r in log])
    u = np.array([[r[5], r[6]] for r in log])
    auto = t >= t_auto
    e = y - sp
    iae = np.nansum(np.abs(e[auto]), axis=0)
    last = t >= t[-1] - 300.0
    du = np.abs(np.diff(u[auto], axis=0)).max(axis=0)
    reach = '-'
    if scenario in ('tm_step', 'pm_step') and t_step is not None:
        j = 0 if scenario == 'tm_step' else 1
        step = 1.0 if j == 0 else 20.0
        after = t >= t_step
        hit = np.flatnonzero(after & (y[:, j] - (sp[:, j] - step) >= 0.9 * step))
        reach = f'{t[hit[0]] - t_step:.0f} s' if hit.size else 'never'
    statuses = sorted({r[7] for r in log if r[0] >= t_auto})
    return dict(kind=kind, scenario=scenario, iae=iae, mean_last=np.nanmean(e[last], axis=0),
                reach=reach, du=du, u_end=u[-1], statuses=statuses)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--minutes', type=float, default=20.0)
    parser.add_argument('--seed', type=int, default=3)
    args = parser.parse_args()
    print(f'{"ctrl":<4} {"scenario":<14} {"IAE T_m":>9} {"IAE P_m":>9} {"mean e T_m":>10} '
          f'{"mean e P_m":>10} {"90% in":>7} {"max dN":>7} {"max dF":>7} {"N end":>7} '
          f'{"F end":>6}  statuses')
    for scenario in ('regulation', 'tm_step', 'pm_step', 'polypropylene'):
        for kind in ('mpc', 'pi'):
            r = run(kind, scenario, args.minutes, args.seed)
            print(f'{r["kind"]:<4} {r["scenario"]:<14} {r["iae"][0]:9.1f} {r["iae"][1]:9.0f} '
                  f'{r["mean_last"][0]:10.3f} {r["mean_last"][1]:10.2f} {r["reach"]:>7} '
                  f'{r["du"][0]:7.3f} {r["du"][1]:7.4f} {r["u_end"][0]:7.2f} '
                  f'{r["u_end"][1]:6.3f}  {",".join(r["statuses"])}')


if __name__ == '__main__':
    main()
