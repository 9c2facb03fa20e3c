"""Bound and rate violations counted on what the actuator received and did (issue 15).

Each check is shown failing on a record built for it: a move too fast for its true spacing
that the old ``max_rate * max(dt, 1 s)`` rule passed, a bound exceeded at the plant while the
command stayed clamped, and the pure-Python loop counting on the plant's applied input.
"""
from __future__ import annotations

import numpy as np
import pytest

from tse_mpc.closed_loop import ClosedLoop, run_closed_loop
from tse_mpc.loop_controllers import NpiLoopController
from tse_mpc.loop_metrics import (
    MEASURED_TOL, STAMP_QUANTUM_S, CommandLimits, actuator_checks, command_checks,
    held_checks, measured_bound_checks)
from tse_mpc.memberships import thesis_ch7_memberships
from tse_mpc.model_plant import ModelCommands, ModelPlant
from tse_mpc.multimodel import thesis_ch7_spec
from tse_mpc.multimodel_loop import MultimodelLoop
from tse_mpc.npi_control import SpeedLimits, npi_from_spec
from tse_mpc.speed_range import (
    ClosedLoopRecord, SetpointStep, Staircase, speed_range_metrics)

N_LIM = CommandLimits(110.0, 170.0, 5.0, 1.0)     # 5 rpm/s
Q = STAMP_QUANTUM_S


def _old_rule_rate_violations(t, u, lim: CommandLimits) -> int:
    """The rule this replaces: ``max_rate * max(dt, 1 s)`` (kept here only to show it passes)."""
    du, dt = np.abs(np.diff(u)), np.diff(t)
    return int(np.sum(du > lim.max_rate * np.maximum(dt, lim.rate_period_s) + 1e-6))


def test_move_too_fast_at_0p1s_spacing_fails_the_true_spacing_rule():
    t = np.array([0.0, 1.0, 1.1])
    u = np.array([140.0, 144.0, 148.0])               # +4 rpm only 0.1 s after the last
    assert _old_rule_rate_violations(t, u, N_LIM) == 0
    assert command_checks(t, u, N_LIM)['rate_violations'] == 1        # 4 > 5 * 0.1
    c = command_checks(t, u, N_LIM, quantum_s=Q)
    assert c['rate_violations'] == 1                                   # 4 > 5 * (0.1 + 0.1)
    assert c['max_move_per_period'] == pytest.approx(40.0)            # 4 rpm in 0.1 s


@pytest.mark.parametrize('t, u, quantum, bad', [
    # the multimodel ramp: 0.5 rpm every 0.1 s is the rate exactly
    (np.arange(0.0, 2.0, 0.1), 140.0 + 0.5 * np.arange(20), 0.0, 0),
    # two ramp ticks published in the same 0.1 s step share a stamp: together 1 quantum
    (np.array([0.0, 0.1, 0.1, 0.2]), np.array([140.0, 140.5, 141.0, 141.5]), Q, 0),
    # ... but a full 1 s move with the same stamp as the one before is too fast
    (np.array([0.0, 1.0, 1.0]), np.array([140.0, 145.0, 150.0]), Q, 1),
    # a 1 s controller's 5 rpm move stamped 0.9 s after the previous one (its publication
    # was floored onto the clock): within the stamp resolution, but not without it
    (np.array([0.0, 1.0, 1.9]), np.array([140.0, 145.0, 150.0]), Q, 0),
    (np.array([0.0, 1.0, 1.9]), np.array([140.0, 145.0, 150.0]), 0.0, 1),
    # 0.8 s is beyond the resolution: 5 > 5 * (0.8 + 0.1)
    (np.array([0.0, 1.0, 1.8]), np.array([140.0, 145.0, 150.0]), Q, 1),
])
def test_rate_at_true_spacing_with_the_stamp_quantum(t, u, quantum, bad):
    assert command_checks(t, u, N_LIM, quantum_s=quantum)['rate_violations'] == bad


def test_command_window_measures_the_first_move_from_the_command_before_it():
    t = np.array([0.0, 4.95, 5.0])
    u = np.array([140.0, 140.0, 145.0])
    assert command_checks(t, u, N_LIM, t_from_s=5.0)['rate_violations'] == 1
    assert command_checks(t, u, N_LIM, t_from_s=5.0)['samples'] == 1


def test_non_finite_commands_are_dropped_and_counted():
    c = command_checks(np.arange(4.0), np.array([140.0, np.nan, 141.0, np.inf]), N_LIM)
    assert (c['samples'], c['non_finite'], c['rate_violations']) == (2, 2, 0)
    with pytest.raises(ValueError, match='same length'):
        command_checks(np.arange(3.0), np.arange(4.0), N_LIM)
    with pytest.raises(ValueError, match='low <= high'):
        CommandLimits(170.0, 110.0, 5.0)


def test_held_setpoint_rate_is_measured_from_its_previous_change():
    t = np.round(np.arange(0.0, 4.0, 0.1), 1)
    ok = np.where(t >= 1.0, 145.0, 140.0) + np.where(t >= 2.0, 5.0, 0.0)   # 5 rpm per 1 s
    assert held_checks(t, ok, N_LIM, Q)['rate_violations'] == 0
    assert held_checks(t, ok, N_LIM, Q)['changes'] == 2
    fast = ok + np.where(t >= 2.3, 5.0, 0.0)         # another 5 rpm 0.3 s later
    h = held_checks(t, fast, N_LIM, Q)
    assert h['rate_violations'] == 1 and h['max_move_per_period'] == pytest.approx(5.0 / 0.3)


def test_held_step_after_a_long_hold_is_seen_through_the_command_stamps():
    t = np.round(np.arange(0.0, 30.0, 0.1), 1)
    held = np.where(t >= 20.1, 150.0, 140.0)          # +10 rpm after 20 s at 140
    assert held_checks(t, held, N_LIM, Q)['rate_violations'] == 0     # 10 in 20 s
    stamps = np.arange(0.0, 30.0, 1.0)                # commanded every 1 s meanwhile
    assert held_checks(t, held, N_LIM, Q, command_t_s=stamps)['rate_violations'] == 1
    ramp = np.minimum(140.0 + 5.0 * np.floor(np.maximum(t - 0.1, 0.0)), 160.0)
    ramp[0] = 140.0                                   # applied one step after each command
    assert held_checks(t, ramp, N_LIM, Q, command_t_s=stamps)['rate_violations'] == 0
    # three 0.5 rpm ramp ticks sent within one step after a 0.3 s gap: the actuator applies
    # the last (+1.5 rpm over 0.4 s at most): allowed; with no gap before them it is not
    ticks = np.array([9.7, 10.0, 10.03, 10.06])
    t2 = np.round(np.arange(9.0, 11.0, 0.1), 1)
    held2 = np.where(t2 >= 10.1, 141.5, np.where(t2 >= 9.8, 140.0, 139.5))
    assert held_checks(t2, held2, N_LIM, Q, command_t_s=ticks)['rate_violations'] == 0
    held3 = np.where(t2 >= 10.1, 141.5, 140.0)
    held3[t2 >= 10.2] = 143.0                         # +1.5 one step later, no command gap
    assert held_checks(t2, held3, N_LIM, Q,
                       command_t_s=np.r_[ticks, 10.1, 10.1, 10.1])['rate_violations'] == 1


def test_bound_exceeded_at_the_plant_while_the_command_was_clamped():
    t_cmd = np.arange(0.0, 10.0, 1.0)
    cmd = np.minimum(160.0 + 5.0 * t_cmd, 170.0)      # the limiter clamps at 170
    t = np.round(np.arange(0.0, 10.0, 0.1), 1)
    held = np.interp(np.floor(t), t_cmd, cmd)
    held[t >= 6.0] = 175.0                            # the actuator got something else
    meas = held + 1.0                                 # the drive offset, within tolerance
    c = actuator_checks((t_cmd, cmd), N_LIM, setpoint=(t, held), measured=(t, meas),
                        measured_tol=MEASURED_TOL['N'])
    assert c['command']['bound_violations'] == 0 and c['command']['rate_violations'] == 0
    assert c['setpoint']['bound_violations'] == int(np.sum(t >= 6.0)) == 40
    assert c['setpoint']['rate_violations'] == 0        # +5 in 1 s: within the rate
    assert c['measured']['bound_violations'] == 40      # 176 > 170 + 1.5
    assert c['bound_violations'] == 80 and c['rate_violations'] == 0
    # the same plant values inside the envelope: only the offset, nothing counted
    inside = actuator_checks((t_cmd, cmd), N_LIM, setpoint=(t, np.minimum(held, 170.0)),
                             measured=(t, np.minimum(held, 170.0) + 1.0),
                             measured_tol=MEASURED_TOL['N'])
    assert inside['bound_violations'] == inside['rate_violations'] == 0


def test_measured_value_counts_only_beyond_its_tolerance():
    t = np.arange(5.0)
    y = np.array([171.0, 171.4, 171.6, 108.6, 108.4])
    m = measured_bound_checks(t, y, N_LIM, 1.5)
    assert m['bound_violations'] == 2 and m['tolerance'] == 1.5
    assert actuator_checks((t, np.full(5, 140.0)), N_LIM)['setpoint'] is None


SPEC = thesis_ch7_spec()
MEM = thesis_ch7_memberships()
LIM = SpeedLimits(95.0, 165.0, 5.0)


def test_speed_range_metrics_count_on_the_applied_input():
    t = np.round(np.arange(0.0, 20.0, 0.1), 1)
    st = Staircase((SetpointStep(0.0, 210.0),), 20.0)
    y = np.full_like(t, 210.0)
    command = np.full_like(t, 160.0)                  # the limiter's output: always inside
    applied = command.copy()
    applied[t >= 10.0] = 168.0                        # the plant applied more: +8 in 0.1 s
    rec = ClosedLoopRecord(t, y, y, applied, command, MEM.weights(applied),
                           applied_rpm=applied)
    m = speed_range_metrics(rec, st, MEM, LIM, 0.1)
    assert m.bound_violations == int(np.sum(t >= 10.0)) and m.rate_violations == 1
    assert m.measured_bound_violations == int(np.sum(t >= 10.0))     # 168 > 165 + 1.5
    assert m.row()['violations'] == 2 * m.bound_violations + 1
    clean = speed_range_metrics(ClosedLoopRecord(t, y, y, command, command,
                                                 MEM.weights(command)), st, MEM, LIM, 0.1)
    assert clean.row()['violations'] == 0


class _BiasedPlant(ModelPlant):
    """A plant whose drive applies 20 rpm more than it is sent from 4 s on (a bad scaling)."""

    def step(self, cmd=None):
        if cmd is not None and self.time_s >= 4.0 - 1e-9:
            cmd = ModelCommands(cmd.screw_speed_rpm + 20.0, cmd.feed_rate_kg_h)
        return super().step(cmd)


def test_run_closed_loop_records_what_the_plant_applied():
    stair = Staircase((SetpointStep(0.0, 211.0),), 8.0)     # up: N rises from 150 rpm
    loop = ClosedLoop(MultimodelLoop(NpiLoopController(npi_from_spec(SPEC, limits=LIM),
                                                       SPEC.names), LIM), MEM, 4.0, 0.1)
    rec = run_closed_loop(_BiasedPlant(SPEC, 150.0, dt_s=0.1), loop, stair.setpoint_at, 8.0)
    assert rec.applied_rpm is not None
    late = rec.time_s >= 4.0 - 1e-9
    np.testing.assert_allclose(rec.applied_rpm, rec.command_rpm + np.where(late, 20.0, 0.0))
    assert np.all(rec.command_rpm <= LIM.u_max_rpm)            # the limiter's output is fine
    assert command_checks(rec.time_s, rec.command_rpm, CommandLimits(
        LIM.u_min_rpm, LIM.u_max_rpm, LIM.rate_rpm_s))['rate_violations'] == 0
    m = speed_range_metrics(rec, stair, MEM, LIM, 0.1)
    assert m.bound_violations == int(late.sum()) == 40          # 170+ rpm from 4 s on
    assert m.rate_violations == 1                               # the +20 rpm jump at 4 s
