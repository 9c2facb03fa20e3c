"""closed_loop_report: each target of ch. 6 fails on a record built to fail it.

The series are what a scenario's bag holds (``load_run_series``): T_m and P_m at 10 Hz, the
commands once per controller sample with their sim stamps, the held set-points and the
measured N and F at 10 Hz. Most tests hand them in directly; one writes them to a real bag.
"""
from __future__ import annotations

import types

import numpy as np
import pytest

import tse_mpc.closed_loop_report as clr

DT = 0.1
T_END = 420.0
ENABLE = 5.0


def _series(scenario: str, seed: int = 0, t_end: float = T_END
            ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """A run that meets every target of ``scenario``."""
    rng = np.random.default_rng(seed)
    t = np.round(np.arange(0.0, t_end, DT), 1)
    tm = np.full_like(t, 211.0)
    pm = np.full_like(t, 350.0)
    after = t >= 120.0
    if scenario == 'tm_step':
        tm[after] += 1.0 - np.exp(-(t[after] - 120.0) / 20.0)
    elif scenario == 'pm_step':
        pm[after] += 20.0 * (1.0 - np.exp(-(t[after] - 120.0) / 20.0))
    else:                                   # pp_disturbance at 120 s, recovered in ~2 min
        tm[after] -= 1.0 * np.exp(-(t[after] - 120.0) / 25.0)
        pm[after] += 20.0 * np.exp(-(t[after] - 120.0) / 25.0)
    tm += rng.normal(0.0, 0.03, t.size)
    pm += rng.normal(0.0, 3.0, t.size)
    t_cmd = np.arange(ENABLE, t_end, 1.0)            # one command per 1 s sample
    n_cmd = 139.0 + np.minimum(0.5 * (t_cmd >= 120.0) * (t_cmd - 119.0), 4.0)
    f_cmd = np.full_like(t_cmd, 6.0)
    idx = np.clip(np.searchsorted(t_cmd, t, side='right') - 1, 0, None)
    n_held = np.where(t >= ENABLE, n_cmd[idx], 139.0)
    f_held = np.where(t >= ENABLE, f_cmd[idx], 6.0)
    return {'die/melt_temperature': (t, tm), 'die/melt_pressure': (t, pm),
            'drive/screw_speed/command': (t_cmd, n_cmd),
            'feeder/feed_rate/command': (t_cmd, f_cmd),
            'drive/screw_speed/setpoint': (t, n_held),
            'feeder/feed_rate/setpoint': (t, f_held),
            'drive/screw_speed': (t, n_held + 1.0 + rng.normal(0.0, 0.1, t.size)),
            'feeder/feed_rate': (t, f_held + rng.normal(0.0, 0.02, t.size))}


ACTIONS = {
    'tm_step': [{'t_s': ENABLE, 'action': 'call mpc/enable data=True'},
                {'t_s': 120.0, 'action': 'set mpc.setpoint.melt_temperature=212.0'}],
    'pm_step': [{'t_s': ENABLE, 'action': 'call mpc/enable data=True'},
                {'t_s': 120.0, 'action': 'set mpc.setpoint.melt_pressure=370.0'}],
    'pp_disturbance': [{'t_s': ENABLE, 'action': 'call mpc/enable data=True'},
                       {'t_s': 120.0, 'action': 'call extruder_sim/event/polypropylene'}],
}


def _run(tmp_path, scenario: str) -> types.SimpleNamespace:
    return types.SimpleNamespace(
        scenario=types.SimpleNamespace(controller='mpc', name=scenario),
        actions_done=ACTIONS[scenario], bag_path=tmp_path / 'bag', run_dir=tmp_path, seed=0,
        figures=[], topic=lambda rel: f'/tse/{rel}')


def _report(monkeypatch, tmp_path, scenario: str, series: dict) -> dict:
    monkeypatch.setattr(clr, 'load_run_series', lambda run, topics: {
        k: v for k, v in series.items() if k in topics})
    monkeypatch.setattr(clr, 'plot_extruder_run', lambda s, path, *a, **k: path)
    return clr.closed_loop_report(_run(tmp_path, scenario))


@pytest.mark.parametrize('scenario, targets', [
    ('tm_step', ['T_m_within_0.2_in_300s', 'P_m_moves_less_than_noise', 'zero_violations']),
    ('pm_step', ['P_m_within_5_in_180s', 'zero_violations']),
    ('pp_disturbance', ['T_m_within_0.2_in_300s', 'P_m_within_5_in_300s',
                        'zero_violations'])])
def test_a_run_that_meets_every_target(monkeypatch, tmp_path, scenario, targets):
    m = _report(monkeypatch, tmp_path, scenario, _series(scenario))
    assert m['targets_met'] == {k: True for k in targets}
    assert m['violations_total'] == 0
    n = m['inputs']['N']
    assert n['missing'] == [] and n['setpoint']['changes'] > 0
    assert n['measured']['max'] > 143.0                 # the drive offset, within tolerance


def _only_failed(m: dict) -> list[str]:
    return sorted(k for k, ok in m['targets_met'].items() if not ok)


def test_tm_step_settling_not_reached(monkeypatch, tmp_path):
    s = _series('tm_step')
    t, tm = s['die/melt_temperature']
    s['die/melt_temperature'] = (t, np.where(t >= 120.0, tm - 0.5, tm))   # stops at 211.5
    m = _report(monkeypatch, tmp_path, 'tm_step', s)
    assert _only_failed(m) == ['T_m_within_0.2_in_300s']
    assert m['cv']['T_m']['settling_time_s'] == float('inf')


def test_tm_step_settling_too_late(monkeypatch, tmp_path):
    s = _series('tm_step', t_end=600.0)
    t, tm = s['die/melt_temperature']
    s['die/melt_temperature'] = (t, np.where((t >= 120.0) & (t < 430.0), tm - 0.5, tm))
    m = _report(monkeypatch, tmp_path, 'tm_step', s)
    assert _only_failed(m) == ['T_m_within_0.2_in_300s']
    assert 300.0 < m['cv']['T_m']['settling_time_s'] < 330.0      # settled, but too late


def test_tm_step_pm_moving_more_than_its_noise(monkeypatch, tmp_path):
    s = _series('tm_step')
    t, pm = s['die/melt_pressure']
    bump = 12.0 * np.exp(-((t - 200.0) / 20.0) ** 2)     # a P_m excursion after the step
    s['die/melt_pressure'] = (t, pm + bump)
    m = _report(monkeypatch, tmp_path, 'tm_step', s)
    assert _only_failed(m) == ['P_m_moves_less_than_noise']
    pm_m = m['cv']['P_m']
    assert pm_m['max_deviation_smoothed_from_setpoint'] > pm_m['noise_2sigma_raw']


def test_pm_step_settling_not_reached(monkeypatch, tmp_path):
    s = _series('pm_step')
    t, pm = s['die/melt_pressure']
    s['die/melt_pressure'] = (t, np.where(t >= 120.0, pm - 10.0, pm))     # stops at 360
    m = _report(monkeypatch, tmp_path, 'pm_step', s)
    assert _only_failed(m) == ['P_m_within_5_in_180s']


def test_pp_disturbance_recovery_too_slow(monkeypatch, tmp_path):
    s = _series('pp_disturbance')
    t, tm = s['die/melt_temperature']
    slow = np.where(t >= 120.0, -1.0 * np.exp(-(t - 120.0) / 25.0), 0.0)
    slow2 = np.where(t >= 120.0, -1.0 * np.exp(-(t - 120.0) / 200.0), 0.0)
    s['die/melt_temperature'] = (t, tm - slow + slow2)   # recovers with 200 s, not 25 s
    m = _report(monkeypatch, tmp_path, 'pp_disturbance', s)
    assert _only_failed(m) == ['T_m_within_0.2_in_300s']
    assert m['cv']['T_m']['recovery_time_s'] > 300.0


def test_a_move_too_fast_for_its_spacing_fails_zero_violations(monkeypatch, tmp_path):
    """+4 rpm 0.1 s after the previous command: the old max(dt, 1 s) rule passed it."""
    s = _series('tm_step')
    t_cmd, n_cmd = s['drive/screw_speed/command']
    i = int(np.searchsorted(t_cmd, 200.0))
    t_cmd = np.insert(t_cmd, i + 1, t_cmd[i] + 0.1)
    n_cmd = np.insert(n_cmd, i + 1, n_cmd[i] + 4.0)
    n_cmd[i + 2:] += 4.0
    s['drive/screw_speed/command'] = (t_cmd, n_cmd)
    m = _report(monkeypatch, tmp_path, 'tm_step', s)
    assert _only_failed(m) == ['zero_violations']
    n = m['inputs']['N']
    assert n['command']['rate_violations'] == 1 and n['rate_violations'] == 1
    assert n['command']['bound_violations'] == 0


def test_a_bound_exceeded_at_the_plant_fails_zero_violations(monkeypatch, tmp_path):
    """The command stays inside [2, 10] kg/h; the feeder holds and delivers 11 kg/h."""
    s = _series('tm_step')
    t, f_held = s['feeder/feed_rate/setpoint']
    hi = (t >= 300.0) & (t < 301.0)
    s['feeder/feed_rate/setpoint'] = (t, np.where(hi, 11.0, f_held))
    t_m, f_meas = s['feeder/feed_rate']
    s['feeder/feed_rate'] = (t_m, np.where(hi, 11.0, f_meas))
    m = _report(monkeypatch, tmp_path, 'tm_step', s)
    assert _only_failed(m) == ['zero_violations']
    f = m['inputs']['F']
    assert f['command']['bound_violations'] == 0
    assert f['setpoint']['bound_violations'] == f['measured']['bound_violations'] == 10
    assert f['setpoint']['rate_violations'] == 2        # up 5 kg/h and back, within 0.1 s
    assert m['violations_total'] == 22


def test_missing_actuator_streams_are_listed(monkeypatch, tmp_path):
    s = _series('pm_step')
    del s['drive/screw_speed/setpoint'], s['feeder/feed_rate']
    m = _report(monkeypatch, tmp_path, 'pm_step', s)
    assert m['inputs']['N']['missing'] == ['drive/screw_speed/setpoint']
    assert m['inputs']['F']['missing'] == ['feeder/feed_rate']
    assert m['inputs']['N']['setpoint'] is None and m['targets_met']['zero_violations']


def test_report_on_a_real_bag_counts_the_plant_side(tmp_path):
    """The same record written as a rosbag2 MCAP bag: stamps and topics as the recorder's."""
    from tse_bringup.bag_writer import BagWriter, default_typestore
    ts = default_typestore()
    f64 = 'std_msgs/msg/Float64'
    s = _series('tm_step')
    t, n_held = s['drive/screw_speed/setpoint']
    s['drive/screw_speed/setpoint'] = (t, np.where((t >= 250.0) & (t < 250.5), 171.0, n_held))
    # coarser CV samples keep the bag small; the report works on a 1 s grid
    for k in ('die/melt_temperature', 'die/melt_pressure'):
        tk, yk = s[k]
        s[k] = (tk[::5], yk[::5])
    run = _run(tmp_path, 'tm_step')
    with BagWriter(run.bag_path) as w:
        for topic, (tk, yk) in s.items():
            h = w.add_topic(run.topic(topic), f64)
            for ti, yi in zip(tk, yk):
                w.write(h, int(round((ti + 1.0) * 1e9)),
                        bytes(ts.serialize_cdr(ts.types[f64](data=float(yi)), f64)))
    m = clr.closed_loop_report(run)
    assert _only_failed(m) == ['zero_violations']
    n = m['inputs']['N']
    assert n['command']['bound_violations'] == 0 and n['setpoint']['bound_violations'] == 5
    assert run.figures and run.figures[0].is_file()
