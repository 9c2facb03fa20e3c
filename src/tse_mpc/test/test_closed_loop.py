"""The pure-Python closed loop (:mod:`tse_mpc.closed_loop`) on the loop the nodes share.

Mostly on the noise-free eq. 7.3 plant (:class:`tse_mpc.model_plant.ModelPlant`), which
records every command it receives; one run on the ``tse_sim`` plant when it is installed.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from tse_mpc.closed_loop import ClosedLoop, run_closed_loop
from tse_mpc.control_move import Level
from tse_mpc.loop_controllers import NmpcLoopController, NpiLoopController, SampleResult
from tse_mpc.memberships import thesis_ch7_memberships
from tse_mpc.model_plant import ModelMeasurements, ModelPlant
from tse_mpc.multimodel import thesis_ch7_spec
from tse_mpc.multimodel_loop import MultimodelLoop
from tse_mpc.nmpc_control import MultimodelMpc, NmpcSettings, linear_mpc
from tse_mpc.npi_control import SpeedLimits, npi_from_spec
from tse_mpc.speed_range import SetpointStep, Staircase

SPEC = thesis_ch7_spec()
MEM = thesis_ch7_memberships()
LIM = SpeedLimits(95.0, 165.0, 5.0)
DT = 0.1


def _npi(limits: SpeedLimits = LIM) -> NpiLoopController:
    return NpiLoopController(npi_from_spec(SPEC, limits=limits), SPEC.names)


def _nmpc(variant: str = 'fused') -> NmpcLoopController:
    return NmpcLoopController(MultimodelMpc(SPEC, NmpcSettings(variant=variant, limits=LIM)))


def _closed(controller, limits: SpeedLimits = LIM) -> ClosedLoop:
    return ClosedLoop(MultimodelLoop(controller, limits), MEM, ts_s=4.0, dt_s=DT)


def test_the_plant_never_receives_a_move_beyond_the_rate_limit() -> None:
    # big set-point steps: the n-PI asks for moves of many rpm per 4 s sample
    stair = Staircase((SetpointStep(0.0, 210.32), SetpointStep(5.0, 208.3),
                       SetpointStep(50.0, 211.57)), 100.0)
    plant = ModelPlant(SPEC, 140.0, dt_s=DT)
    rec = run_closed_loop(plant, _closed(_npi()), stair.setpoint_at, stair.duration_s)
    got = np.array(plant.received)
    assert got.size == rec.time_s.size == 1000
    np.testing.assert_array_equal(rec.command_rpm, got)     # the record is what was sent
    moves = np.abs(np.diff(np.r_[140.0, got]))
    assert moves.max() <= LIM.rate_rpm_s * DT + 1e-9
    assert np.sum(moves > LIM.rate_rpm_s * DT - 1e-9) > 20    # the limit was reached
    assert np.all((got >= LIM.u_min_rpm) & (got <= LIM.u_max_rpm))
    # the controller's own moves are larger than one publication step: the ramp did it
    assert np.max(np.abs(np.diff(got[::40]))) > 2 * LIM.rate_rpm_s * DT


def test_the_controller_samples_every_ts_from_the_start() -> None:
    seen: list[tuple[float, SampleResult]] = []
    stair = Staircase((SetpointStep(0.0, 210.32),), 30.0)
    run_closed_loop(ModelPlant(SPEC, dt_s=DT), _closed(_npi()), stair.setpoint_at,
                    stair.duration_s, on_sample=lambda t, res: seen.append((t, res)))
    np.testing.assert_allclose([t for t, _ in seen], np.arange(0.0, 30.0, 4.0))
    assert all(res.status == 'ok' and res.level is Level.OK for _, res in seen)


@pytest.mark.parametrize('kind, setpoint_c, settled_s', [
    ('npi', 211.57, 300.0),      # into regime 3 (N about 155 rpm): no limit cycle there
    ('fused', 209.5, 500.0),     # regime 2 (about 130 rpm), where the n-PI cycles
])
def test_step_response_settles(kind: str, setpoint_c: float, settled_s: float) -> None:
    # a 1 s plant step and publication period keeps the test short (t_s stays 4 s)
    stair = Staircase((SetpointStep(0.0, 210.32), SetpointStep(10.0, setpoint_c)),
                      settled_s + 100.0)
    controller = _npi() if kind == 'npi' else _nmpc('fused')
    loop = ClosedLoop(MultimodelLoop(controller, LIM), MEM, ts_s=4.0, dt_s=1.0)
    rec = run_closed_loop(ModelPlant(SPEC, 140.0, dt_s=1.0), loop, stair.setpoint_at,
                          stair.duration_s)
    early = (rec.time_s >= 10.0) & (rec.time_s < 60.0)
    assert np.max(np.abs(rec.melt_temperature_c[early] - setpoint_c)) > 0.3   # it moved
    last = rec.time_s >= settled_s
    assert np.max(np.abs(rec.melt_temperature_c[last] - setpoint_c)) < 0.02
    assert np.ptp(rec.command_rpm[last]) < 0.2
    assert np.max(np.abs(np.diff(rec.command_rpm))) <= LIM.rate_rpm_s * 1.0 + 1e-9


class _SpeedDropout(ModelPlant):
    """The screw-speed sensor sends nothing from ``t_off_s`` on (the scheduler goes quiet)."""

    t_off_s = 20.0

    def step(self, cmd=None) -> ModelMeasurements:
        m = super().step(cmd)
        if m.time_s >= self.t_off_s:
            return ModelMeasurements(m.time_s, m.die_melt_temperature_c, None)
        return m


def test_stale_weights_hold_the_command() -> None:
    stair = Staircase((SetpointStep(0.0, 210.32), SetpointStep(10.0, 208.3)), 60.0)
    seen: list[tuple[float, SampleResult]] = []
    loop = _closed(_npi())
    rec = run_closed_loop(_SpeedDropout(SPEC, dt_s=DT), loop, stair.setpoint_at,
                          stair.duration_s, on_sample=lambda t, res: seen.append((t, res)))
    status = {t: res for t, res in seen}
    assert status[20.0].status == 'ok'                  # weights 0.1 s old: still fresh
    for t in (24.0, 28.0, 56.0):                         # > 2 s without N
        assert status[t].status == 'hold_weights'
        assert 'weights stale' in status[t].message
    held = rec.command_rpm[rec.time_s >= 32.0]
    assert np.ptp(held) == 0.0                           # reached the held target, stays
    assert held[0] == loop.loop.target


def test_weights_reach_the_controller_by_regime_name() -> None:
    names_seen = []

    class Spy(NpiLoopController):
        def step(self, now_s, y, r, h, speed_rpm=math.nan, weights_reason=''):
            names_seen.append(h.copy())
            return super().step(now_s, y, r, h, speed_rpm, weights_reason)

    # the controller's regimes in the reverse order of the scheduler's
    rev = SPEC.names[::-1]
    spy = Spy(npi_from_spec(SPEC, limits=LIM), rev)
    stair = Staircase((SetpointStep(0.0, 210.32),), 1.0)
    rec = run_closed_loop(ModelPlant(SPEC, 115.0, dt_s=DT), _closed(spy), stair.setpoint_at,
                          stair.duration_s)
    np.testing.assert_allclose(names_seen[0], MEM.weights(115.0)[::-1])
    np.testing.assert_allclose(rec.weights[0], MEM.weights(115.0))   # the scheduler's
    # a single-regime controller gets [1], as from the node
    single = ClosedLoop(MultimodelLoop(NmpcLoopController(linear_mpc(SPEC, 'regime2')), LIM),
                        MEM, ts_s=4.0, dt_s=DT)
    rec = run_closed_loop(ModelPlant(SPEC, 130.0, dt_s=DT), single, stair.setpoint_at, 1.0)
    assert rec.weights.shape == (10, 3)
    with pytest.raises(ValueError, match='not among the scheduler regimes'):
        _closed(NpiLoopController(npi_from_spec(SPEC, limits=LIM), ('a', 'b', 'c')))


def test_loop_modes_and_tightened_limits() -> None:
    loop = MultimodelLoop(_npi(), LIM)
    assert loop.ramp(DT) is None                         # nothing before AUTO
    loop.engage(0.0, 210.0, 210.0, 160.0, MEM.weights(160.0), 210.0)
    assert loop.auto and loop.target == loop.output == 160.0
    tight = SpeedLimits(95.0, 150.0, 5.0)
    loop.set_limits(tight)
    res = loop.control(4.0, 210.0, 210.0, MEM.weights(160.0))
    assert res.status == 'returning' and res.level is Level.WARN
    outs = [loop.ramp(DT) for _ in range(25)]
    np.testing.assert_allclose(outs[:20], 160.0 - 0.5 * np.arange(1, 21))
    assert outs[-1] == 150.0                             # back inside, not beyond
    loop.disengage()
    assert loop.ramp(DT) is None


def test_ramp_ticks_closer_than_the_period_move_by_the_time_that_passed() -> None:
    """A starved node's publish timer firing three times within 0.02 s of sim time sends
    one period's worth of ramp in all, not three: the drive never gets a burst."""
    loop = MultimodelLoop(_npi(), LIM)
    loop.engage(0.0, 210.0, 210.0, 130.0, MEM.weights(130.0), 210.0)
    loop.target = 160.0                                  # far: every tick wants the rate
    outs = [loop.ramp(DT, t) for t in (0.1, 0.2, 0.21, 0.22, 0.3, 0.3)]
    np.testing.assert_allclose(np.diff([130.0] + outs),
                               [0.5, 0.5, 0.05, 0.05, 0.4, 0.0], atol=1e-9)
    loop.disengage()
    assert loop.ramp(DT, 0.4) is None
    loop.engage(10.0, 210.0, 210.0, 131.0, MEM.weights(131.0), 210.0)
    loop.target = 160.0
    assert loop.ramp(DT, 10.1) == pytest.approx(131.5)  # a new AUTO: the full first step


def test_moved_outputs_are_sent_at_once_and_an_unchanged_one_every_refresh_period() -> None:
    """The ramp's values while it moves are all sent; at the target only one a second (the
    refresh), the first after a new AUTO at once."""
    loop = MultimodelLoop(_npi(), LIM)
    loop.engage(0.0, 210.0, 210.0, 130.0, MEM.weights(130.0), 210.0)
    loop.target = 131.0                                  # two ticks of ramp, then flat
    sent = []
    for k in range(1, 36):
        t = round(0.1 * k, 9)
        out = loop.ramp(DT, t)
        if loop.send_due(out, t, 1.0):
            sent.append((t, out))
    assert sent == [(0.1, 130.5), (0.2, 131.0), (1.2, 131.0), (2.2, 131.0), (3.2, 131.0)]
    loop.disengage()
    loop.engage(10.0, 210.0, 210.0, 131.0, MEM.weights(131.0), 210.0)
    out = loop.ramp(DT, 10.1)
    assert loop.send_due(out, 10.1, 1.0)                 # unchanged, but a new AUTO
    assert not loop.send_due(out, 10.2, 1.0)
    assert loop.send_due(out, 5.0, 1.0)                  # the clock went back: send


def test_run_on_the_simulated_extruder() -> None:
    plant_mod = pytest.importorskip('tse_sim.plant')
    profile = pytest.importorskip('tse_sim.profile')
    plant = plant_mod.ExtruderPlant(profile.load_profile('thesis_ch7'), seed=0, dt_s=DT)
    sent = []
    step = plant.step

    def spy(cmd=None):
        sent.append((cmd.screw_speed_rpm, cmd.feed_rate_kg_h))
        return step(cmd)

    plant.step = spy
    stair = Staircase((SetpointStep(0.0, 210.32), SetpointStep(5.0, 211.57)), 40.0)
    rec = run_closed_loop(plant, _closed(_npi()), stair.setpoint_at, stair.duration_s)
    n, f = np.array(sent).T
    np.testing.assert_array_equal(f, 6.0)                # F stays at its set-point
    assert np.max(np.abs(np.diff(np.r_[139.0, n]))) <= LIM.rate_rpm_s * DT + 1e-9
    assert n[-1] > 141.0                                 # N went up for the hotter T_m
    assert np.all(np.isfinite(rec.melt_temperature_c))
