"""Scenario ``speed_range``: staircase, metrics on known signals, a short closed-loop check."""
from __future__ import annotations

import numpy as np
import pytest

from tse_mpc.closed_loop import ClosedLoop, run_closed_loop
from tse_mpc.loop_controllers import NmpcLoopController, NpiLoopController
from tse_mpc.memberships import thesis_ch7_memberships
from tse_mpc.model_plant import ModelPlant
from tse_mpc.multimodel import GlobalModel, thesis_ch7_spec
from tse_mpc.multimodel_loop import MultimodelLoop
from tse_mpc.nmpc_control import MultimodelMpc, NmpcSettings
from tse_mpc.npi_control import SpeedLimits, npi_from_spec
from tse_mpc.speed_range import (
    KICK_WINDOW_S, ClosedLoopRecord, SetpointStep, Staircase, moving_average, noise_band_c,
    speed_range_metrics, speed_range_staircase)

SPEC = thesis_ch7_spec()
MEM = thesis_ch7_memberships()
LIM = SpeedLimits(95.0, 165.0, 5.0)


def test_staircase_crosses_all_regimes_and_returns() -> None:
    st = speed_range_staircase()
    sp = [s.setpoint_c for s in st.steps]
    assert sp[0] == sp[-1] == 210.32
    g = GlobalModel(SPEC)
    n = np.linspace(95, 165, 7001)
    speeds = [n[np.argmin(np.abs(g.steady_state(n) - v))] for v in sp]
    regimes = {MEM.dominant(v) for v in speeds}
    assert regimes == {0, 1, 2}                       # every regime is visited
    assert min(speeds) < 110.0 and max(speeds) > 150.0
    assert st.setpoint_at(0.0) == 210.32 and st.setpoint_at(600.0) == 211.57
    np.testing.assert_allclose(st.setpoint_at([599.9, 1500.0, st.duration_s]),
                               [210.32, 210.32, 210.32])
    assert st.duration_s == 600.0 + 7 * 900.0


@pytest.mark.parametrize('steps, duration, match', [
    ((SetpointStep(5.0, 210.0),), 10.0, 'first step'),
    ((SetpointStep(0.0, 210.0), SetpointStep(0.0, 211.0)), 10.0, 'increase'),
    ((SetpointStep(0.0, float('nan')),), 10.0, 'finite'),
    ((SetpointStep(0.0, 210.0), SetpointStep(5.0, 211.0)), 5.0, 'duration_s')])
def test_bad_staircase_is_rejected(steps, duration, match) -> None:
    with pytest.raises(ValueError, match=match):
        Staircase(steps, duration)


def _record(t, y, r, n, u) -> ClosedLoopRecord:
    return ClosedLoopRecord(t, y, r, n, u, MEM.weights(n))


def test_metrics_on_known_signals() -> None:
    dt = 0.1
    t = np.arange(0.0, 200.0, dt)
    st = Staircase((SetpointStep(0.0, 210.0), SetpointStep(100.0, 211.0)), 200.0)
    r = st.setpoint_at(t)
    # y: at 210 until 100 s, dips 0.3 below, then 0.2 above the new set-point, then settles
    y = np.full_like(t, 210.0)
    y[(t >= 110) & (t < 130)] = 209.7
    y[(t >= 150) & (t < 170)] = 211.2
    y[t >= 170] = 211.0
    y[(t >= 130) & (t < 150)] = 210.5
    n = np.where(t < 120, 115.0, 125.0)            # regime 1 -> regime 2 (boundary 120)
    u = n.copy()
    m = speed_range_metrics(_record(t, y, r, n, u), st, MEM, LIM, 0.1, smooth_s=0.1)
    iae = dt * np.sum(np.abs(r - y))
    assert m.iae_c_s == pytest.approx(iae)
    assert m.worst_crossing_dip_c == pytest.approx(0.3)
    assert m.worst_crossing_overshoot_c == pytest.approx(0.2)
    assert m.total_variation_rpm == pytest.approx(10.0)
    assert m.max_abs_dn_rpm == pytest.approx(10.0)
    assert m.max_rate_rpm_s == pytest.approx(100.0)
    assert m.bound_violations == 0 and m.rate_violations == 1   # a 10 rpm jump in 0.1 s
    assert m.steps[0].regimes_crossed == (0,) and m.steps[1].regimes_crossed == (0, 1)
    assert m.steps[0].weight_change == 0.0 and m.steps[1].weight_change == pytest.approx(0.5)
    # the same dip on a tread that stays inside one regime is no crossing
    m2 = speed_range_metrics(_record(t, y, r, np.full_like(t, 150.0), np.full_like(t, 150.0)),
                             st, MEM, LIM, 0.1, smooth_s=0.1)
    assert m2.steps[1].inverse_dip_c == pytest.approx(0.3)
    assert m2.worst_crossing_dip_c == 0.0 and m2.worst_crossing_overshoot_c == 0.0


def test_a_kick_is_the_overshoot_soon_after_the_step_not_a_late_excursion() -> None:
    dt = 0.1
    t = np.arange(0.0, 1200.0, dt)
    st = Staircase((SetpointStep(0.0, 210.0), SetpointStep(100.0, 211.0)), 1200.0)
    r = st.setpoint_at(t)
    n = np.where(t < 120, 115.0, 125.0)            # crosses the regime 1/2 boundary
    late = np.where(t < 100.0, 210.0, 211.0)
    late[(t >= 100.0 + KICK_WINDOW_S + 200.0) & (t < 100.0 + KICK_WINDOW_S + 260.0)] = 211.4
    m = speed_range_metrics(_record(t, late, r, n, n.copy()), st, MEM, LIM, 0.1, smooth_s=0.1)
    assert m.worst_crossing_overshoot_c == pytest.approx(0.4)
    assert m.steps[1].overshoot_at_s == pytest.approx(KICK_WINDOW_S + 200.0)
    assert m.worst_crossing_kick_c == 0.0          # the wander of the plant, not a kick
    early = late.copy()
    early[(t >= 160.0) & (t < 180.0)] = 211.3      # 60 s after the step
    m = speed_range_metrics(_record(t, early, r, n, n.copy()), st, MEM, LIM, 0.1, smooth_s=0.1)
    assert m.worst_crossing_kick_c == pytest.approx(0.3)
    assert m.row()['worst kick degC'] == pytest.approx(0.3)


def test_violations_are_counted() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    u = np.clip(150.0 + 0.4 * np.arange(t.size), None, 170.0)   # 4 rpm/s, beyond 165
    st = Staircase((SetpointStep(0.0, 210.0),), 10.0)
    m = speed_range_metrics(_record(t, np.full_like(t, 210.0), np.full_like(t, 210.0), u, u),
                            st, MEM, LIM, 0.1)
    assert m.rate_violations == 0
    assert m.bound_violations == int(np.sum(u > 165.0)) > 0


def test_moving_average_and_noise_band() -> None:
    np.testing.assert_allclose(moving_average([1.0, 3.0, 5.0, 7.0], 2), [1.0, 2.0, 4.0, 6.0])
    assert noise_band_c(0.03, 0.04) == pytest.approx(0.1)


def _closed_loop(kind: str, stair: Staircase) -> ClosedLoopRecord:
    """Noise-free loop on the eq. 7.3 plant at 0.1 s (the structure of ``thesis_ch7``)."""
    if kind == 'npi':
        controller = NpiLoopController(npi_from_spec(SPEC, limits=LIM), SPEC.names)
    else:
        controller = NmpcLoopController(
            MultimodelMpc(SPEC, NmpcSettings(variant=kind, limits=LIM)))
    loop = ClosedLoop(MultimodelLoop(controller, LIM), MEM, ts_s=4.0, dt_s=0.1)
    return run_closed_loop(ModelPlant(SPEC, 140.0, dt_s=0.1), loop, stair.setpoint_at,
                           stair.duration_s)


def test_nmpc_is_smoother_than_npi_across_regimes() -> None:
    """Thesis 7.5.4: n-MPC transitions between regimes without the n-PI's kicks."""
    stair = Staircase((SetpointStep(0.0, 210.32), SetpointStep(50.0, 208.3),
                       SetpointStep(650.0, 209.5)), 1250.0)
    res = {k: speed_range_metrics(_closed_loop(k, stair), stair, MEM, LIM, 0.12)
           for k in ('npi', 'fused', 'blended')}
    for k in ('fused', 'blended'):
        assert res[k].total_variation_rpm < 0.5 * res['npi'].total_variation_rpm
        assert res[k].worst_crossing_dip_c < 0.5 * res['npi'].worst_crossing_dip_c
        assert res[k].bound_violations == res[k].rate_violations == 0
    assert res['npi'].bound_violations == res['npi'].rate_violations == 0
    assert res['npi'].worst_crossing_dip_c > 1.0      # the thesis's inverse-response kick


def test_scenario_actions_follow_the_staircase() -> None:
    from tse_mpc.speed_range import scenario_actions
    st = speed_range_staircase()
    acts = scenario_actions(st, node='nmpc_controller', enable_at_s=5.0)
    assert acts[1] == {'t': 5.0, 'call': {'service': 'nmpc_controller/enable',
                                          'type': 'SetBool', 'data': True}}
    sets = [(a['t'], a['set']['value']) for a in acts if 'set' in a]
    assert sets == [(5.0, st.steps[0].setpoint_c)] + [(s.start_s, s.setpoint_c)
                                                      for s in st.steps[1:]]
    assert all(a['set']['param'] == 'setpoint.melt_temperature' for a in acts if 'set' in a)


def test_report_from_run_series(monkeypatch, tmp_path) -> None:
    """The scenario-runner report: actions -> staircase, bag series -> metrics and figure."""
    import types

    import tse_bringup.run_series as sr
    from tse_mpc.speed_range import speed_range_report
    stair = Staircase((SetpointStep(0.0, 210.32), SetpointStep(300.0, 208.3)), 900.0)
    rec = _closed_loop('fused', stair)
    rng = np.random.default_rng(0)
    t = rec.time_s + 5.0                                # enabled at 5 s of the run
    y = rec.melt_temperature_c + rng.normal(0.0, 0.05, t.size)
    series = {'die/melt_temperature': (t, y), 'drive/screw_speed': (t, rec.screw_speed_rpm),
              'drive/screw_speed/command': (t, rec.command_rpm)}
    for i, n in enumerate(('regime1', 'regime2', 'regime3')):
        series[f'scheduler/weight/{n}'] = (t, rec.weights[:, i])
    monkeypatch.setattr(sr, 'load_run_series', lambda run, topics: series)
    run = types.SimpleNamespace(
        bag_path=tmp_path / 'bag', run_dir=tmp_path, seed=0, figures=[],
        scenario=types.SimpleNamespace(controller='nmpc', name='speed_range',
                                       real_time_factor=20.0),
        actions_done=[{'t_s': 5.0, 'action': 'set nmpc.setpoint.melt_temperature=210.32'},
                      {'t_s': 5.0, 'action': 'call nmpc/enable data=True'},
                      {'t_s': 305.0, 'action': 'set nmpc.setpoint.melt_temperature=208.3'}])
    out = speed_range_report(run)
    assert out['noise_band_c'] == pytest.approx(0.1, rel=0.15)          # 2 sigma of 0.05
    direct = speed_range_metrics(rec, stair, MEM, LIM, 0.1)
    assert out['TV(N) rpm'] == pytest.approx(direct.total_variation_rpm, rel=1e-6)
    assert out['targets_met']['zero_violations']
    assert [s['setpoint_c'] for s in out['steps']] == [210.32, 208.3]
    assert run.figures and run.figures[0].is_file()
    assert out['targets_met']['in_auto_to_the_end'] and out['compute'] == {}
    assert out['compute_cpu'] == {}
    # the controller left AUTO at 400 s (tracking): no commands after it; the run is still
    # reported to its end, on the measured N from then on, and says so
    cut = t <= 400.0
    series['drive/screw_speed/command'] = (t[cut], rec.command_rpm[cut])
    series['nmpc/step_time'] = (t[cut][::40], np.full(cut[::40].sum(), 3.0))
    series['nmpc/step_cpu_time'] = (t[cut][::40], np.full(cut[::40].sum(), 1.5))
    out = speed_range_report(run)
    assert not out['targets_met']['in_auto_to_the_end']
    assert out['commands_end_s'] == pytest.approx(395.0, abs=0.2)
    assert out['compute']['n'] == cut[::40].sum() and out['compute']['p99_ms'] == 3.0
    assert out['compute_cpu']['n'] == cut[::40].sum() and out['compute_cpu']['p99_ms'] == 1.5
