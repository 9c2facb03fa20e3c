"""Run checks on real rosbag2 bags: a whole record passes, each way of breaking it fails.

Every bag is written with the project's :class:`BagWriter` the way the recorder writes a
scenario run (Float64 measurements at 10 Hz of sim time, the controller's ``mpc/status``,
the simulator's diagnostics with its published counter); the broken ones reproduce the loaded
``tm_step --rtf 50`` run of issue 15.
"""
from __future__ import annotations

import struct

import numpy as np
import pytest

from tse_bringup.bag_reader import stamp_reversals
from tse_bringup.bag_writer import BagWriter, default_typestore, encode_string
from tse_bringup.run_validity import (MEASUREMENT_TOPICS, check_run_bag, controller_steps_check,
                                      published_vs_recorded_check, recorder_end_check,
                                      sampling_check, sim_final_from_log, stamp_order_check)

S = 1_000_000_000
NS = '/tse'
F64 = 'std_msgs/msg/Float64'


def f64(v: float) -> bytes:
    return b'\x00\x01\x00\x00' + struct.pack('<d', v)


def diag(published: int, sim_s: float, name: str = '/tse/extruder_sim',
         values: dict[str, str] | None = None) -> bytes:
    ts = default_typestore()
    T = ts.types
    values = values or {'published_measurements': str(published), 'sim_time_s': f'{sim_s:.1f}'}
    kv = [T['diagnostic_msgs/msg/KeyValue'](key=k, value=v) for k, v in values.items()]
    st = T['diagnostic_msgs/msg/DiagnosticStatus'](level=0, name=name, message='running',
                                                    hardware_id='/tse', values=kv)
    hdr = T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=0, nanosec=0),
                                   frame_id='')
    msg = T['diagnostic_msgs/msg/DiagnosticArray'](header=hdr, status=[st])
    return bytes(ts.serialize_cdr(msg, 'diagnostic_msgs/msg/DiagnosticArray'))


def write_run(path, *, end_s=100.0, bag_end_s=None, drop_every=0, burst_from_s=None,
              step_times=None, counter_extra=0, restart_at_s=None, topics=MEASUREMENT_TOPICS,
              storage='mcap', recorder_lost=None):
    """A scenario bag: 10 Hz measurements from 0.1 s to ``bag_end_s``, 1 Hz MPC status.

    ``drop_every``: leave every n-th sample out (the counter still counts it);
    ``burst_from_s``: every sample after it carries that stamp; ``step_times``: the MPC's
    steps; ``counter_extra``: published beyond what the bag holds; ``restart_at_s``: a second
    episode from sim time 0.1 s written after the first (a restarted simulator);
    ``recorder_lost``: the recorder's lost counter of T_m in its diagnostics (None: none).
    """
    bag_end_s = end_s if bag_end_s is None else bag_end_s
    w = BagWriter(path, storage=storage, fsync=False).open()
    handles = {t: w.add_topic(f'{NS}/{t}', F64) for t in topics}
    status = w.add_topic(f'{NS}/mpc/status', 'std_msgs/msg/String')
    diags = w.add_topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray')
    steps = np.arange(1.0, end_s + 0.5, 1.0) if step_times is None else np.asarray(step_times)
    n_steps = int(round(bag_end_s * 10))
    published = 0
    for k in range(1, n_steps + 1):
        t = k / 10
        stamp = round(t * S)
        if burst_from_s is not None and t > burst_from_s:
            stamp = round(burst_from_s * S)
        for h in handles.values():
            published += 1
            if drop_every and k % drop_every == 0:
                continue
            w.write(h, stamp, f64(t))
        for s in steps[(steps > t - 0.05) & (steps <= t + 0.05)]:
            w.write(status, round(s * S), encode_string('ok'))
        if k % 10 == 0:
            w.write(diags, stamp, diag(published + counter_extra, t))
            if recorder_lost is not None:
                w.write(diags, stamp, diag(0, t, '/tse/recorder: topics', {
                    f'{NS}/die/melt_temperature': str(k),
                    f'lost {NS}/die/melt_temperature': str(recorder_lost)}))
    if restart_at_s is not None:
        for k in range(1, int(restart_at_s * 10) + 1):
            for h in handles.values():
                w.write(h, round(k / 10 * S), f64(-k))
    w.close()
    return path


def checks_of(path, **kw):
    kw.setdefault('run_start_s', 0.1)
    kw.setdefault('run_end_s', 100.0)
    return check_run_bag(path, NS, controller='mpc', controller_period_s=1.0,
                         real_time_factor=50.0, **kw)


def test_measurement_topics_are_the_simulators():
    from tse_sim.profile import TOPICS       # the order measurement_topics() publishes in
    assert MEASUREMENT_TOPICS == tuple(TOPICS)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_a_whole_run_is_valid(tmp_path, storage):
    checks = checks_of(write_run(tmp_path / 'bag', storage=storage), sim_final=(100.4, 13000))
    assert checks.valid, [c.describe() for c in checks.failed()]
    d = checks.as_dict()
    assert d['controller_steps']['figures']['steps'] == 100
    assert d['controller_steps']['figures']['largest_gap_s'] == pytest.approx(1.0)
    assert d[f'sampling {NS}/die/melt_temperature']['figures']['samples'] == 1000
    assert d['published_vs_recorded']['figures']['missing'] == 0
    assert d['recorder_end']['passed'] and d['stamp_order']['passed']
    assert d['recorder_lost']['passed'] is None          # no recorder counters in this bag


def test_recorder_counted_loss_fails_the_run(tmp_path):
    assert checks_of(write_run(tmp_path / 'ok', recorder_lost=0)).valid
    checks = checks_of(write_run(tmp_path / 'lost', recorder_lost=12))
    assert [c.name for c in checks.failed()] == ['recorder_lost']
    assert checks.as_dict()['recorder_lost']['figures'] == {
        'lost': 12, 'topics': {f'{NS}/die/melt_temperature': 12}}


def test_the_loaded_run_of_issue_15_is_invalid_on_every_count(tmp_path):
    # 2 % of the measurements lost, the bag ending 26 s early, the last samples sharing one
    # stamp, the MPC stepping 82 % of the time with an 18.3 s hole
    rng = np.random.default_rng(15)
    steps = np.sort(rng.choice(np.arange(1.0, 101.0), size=82, replace=False))
    steps = steps[(steps < 40.0) | (steps > 58.3)]
    path = write_run(tmp_path / 'bag', bag_end_s=97.4, drop_every=50, burst_from_s=95.0,
                     step_times=steps, counter_extra=0)
    checks = checks_of(path, run_end_s=100.0, sim_final=(110.6, 14300))
    failed = {c.name for c in checks.failed()}
    assert not checks.valid
    assert {'controller_steps', 'published_vs_recorded', 'recorder_end',
            f'sampling {NS}/die/melt_temperature'} <= failed
    d = checks.as_dict()
    assert d['controller_steps']['figures']['largest_gap_s'] >= 18.3
    s = d[f'sampling {NS}/die/melt_temperature']['figures']
    assert s['longest_same_stamp'] == 24 and s['samples_in_bursts'] >= 24
    # 2 % dropped; the burst's stamp puts some late samples before the last counter's stamp
    assert d['published_vs_recorded']['figures']['missing_percent'] > 1.0


def test_controller_steps_check_counts_gaps_and_holds():
    t = np.arange(1.0, 101.0)
    ok = controller_steps_check(t, 0.0, 100.0, 1.0, ['ok'] * 100)
    assert ok.passed and ok.figures['holds'] == 0
    few = controller_steps_check(t[::2], 0.0, 100.0, 1.0)          # every other step
    assert not few.passed and few.figures['ratio'] == 0.5
    hole = np.concatenate((np.arange(1.0, 50.0), np.arange(53.0, 101.0)))
    c = controller_steps_check(hole, 0.0, 100.0, 1.0, ['hold_measurement'] * hole.size)
    assert not c.passed and c.figures['largest_gap_s'] == 4.0 and c.figures['holds'] == 97
    died = controller_steps_check(np.arange(1.0, 96.0), 0.0, 100.0, 1.0)   # 95 of 100
    assert not died.passed and died.figures['largest_gap_s'] == 5.0
    with pytest.raises(ValueError, match='period_s'):
        controller_steps_check(t, 0.0, 100.0, 0.0)


def test_sampling_check_finds_loss_gaps_and_bursts():
    t = np.arange(1, 1001) * S // 10
    assert sampling_check('x', t, 0.1, 100.0).passed
    assert not sampling_check('x', np.delete(t, np.arange(0, 1000, 50)), 0.1, 100.0).passed
    gap = np.delete(t, np.arange(400, 404))                         # 0.5 s hole
    c = sampling_check('x', gap, 0.1, 100.0)
    assert not c.passed and c.figures['largest_gap_s'] == pytest.approx(0.5)
    burst = t.copy()
    burst[-204:] = burst[-204]
    c = sampling_check('x', burst, 0.1, 100.0)
    assert not c.passed and c.figures['longest_same_stamp'] == 204
    held = np.concatenate(([t[0]], t))           # the held sample shares the first stamp
    assert sampling_check('x', held, 0.1, 100.0).passed


def test_counter_end_and_order_checks():
    assert published_vs_recorded_check(13000, 13000 - 26, 13).passed
    c = published_vs_recorded_check(13000, 12740, 13)
    assert not c.passed and c.figures['missing'] == 260
    assert published_vs_recorded_check(None, 100, 13).passed is None
    assert recorder_end_check(900.1, 900.0, 901.0, 50.0).passed
    c = recorder_end_check(874.0, 900.0, 910.6, 50.0)
    assert not c.passed and c.figures['short_of_run_end_s'] == 26.0
    assert not recorder_end_check(899.5, 900.0, 940.0, 50.0).passed   # 40 s > 25 s allowance
    assert not recorder_end_check(None, 900.0).passed
    assert stamp_order_check({}, 0).passed
    assert not stamp_order_check({}, 1).passed


def test_two_episodes_in_one_bag_fail_stamp_order_and_the_reader_says_where(tmp_path):
    path = write_run(tmp_path / 'bag', end_s=30.0, restart_at_s=5.0)
    rev = stamp_reversals(path, [f'{NS}/die/melt_temperature'])
    r = rev[f'{NS}/die/melt_temperature']
    assert r.count == 1 and r.first_index == 300 and r.largest_back_s == pytest.approx(29.9)
    assert 'from 30.000 s to 0.100 s' in r.describe()
    checks = checks_of(path, run_end_s=30.0)
    assert not checks.as_dict()['stamp_order']['passed']
    assert stamp_reversals(write_run(tmp_path / 'ok', end_s=5.0)) == {}


def test_recorder_discontinuity_record_fails_the_run(tmp_path):
    def bag(name, marked):
        w = BagWriter(tmp_path / name, fsync=False).open()
        h = w.add_topic(f'{NS}/die/melt_temperature', F64)
        m = w.add_topic(f'{NS}/recorder/clock_discontinuity', 'std_msgs/msg/String')
        for k in range(1, 101):
            w.write(h, k * S // 10, f64(k))
        if marked:
            w.write(m, 5 * S, encode_string('clock went back from 9.000 s to 5.000 s'))
        w.close()
        return check_run_bag(tmp_path / name, NS, run_start_s=0.1, run_end_s=10.0,
                             topics=('die/melt_temperature',))

    assert bag('clean', False).valid
    c = bag('marked', True)
    assert c.as_dict()['stamp_order']['figures']['clock_discontinuities'] == 1
    assert [x.name for x in c.failed()] == ['stamp_order']


def test_sim_final_from_log(tmp_path):
    log = tmp_path / 'graph.log'
    log.write_text('[recorder] closed\n[extruder_sim] stopping at sim time 910.6 s; published '
                   'measurements 118378; counters {}\n')
    assert sim_final_from_log(log) == (910.6, 118378)
    assert sim_final_from_log(tmp_path / 'none.log') is None


def test_command_delivery_measures_how_late_the_plant_held_each_command():
    from tse_bringup.run_validity import DELIVERY_LIMIT_S, command_delivery_check
    held_t = np.round(np.arange(1, 201) * 0.1, 1)            # one read-back per plant step
    cmd_t = np.array([1.0, 2.0, 2.02, 5.0, 5.0, 9.0])
    cmd_v = np.array([141.0, 142.0, 142.5, 143.0, 143.0, 144.0])

    def held_after(delays):
        v = np.full(held_t.size, 140.0)
        for t, x, d in zip(cmd_t, cmd_v, delays):
            v[held_t >= t + d - 1e-9] = x
        return v
    # applied at the next step; 142.0 overtaken within its step; 143.0 sent twice
    ok = command_delivery_check('drive/screw_speed', cmd_t, cmd_v, held_t,
                                held_after([0.1, 0.1, 0.08, 0.1, 0.1, 0.1]))
    assert ok.passed, ok.describe()
    assert ok.figures['coalesced'] == 1 and ok.figures['unmatched'] == 0
    assert ok.figures['held_changes'] == 4 and ok.figures['delay_max_s'] == pytest.approx(0.1)
    # the last command reached the plant 3 s late: the run did not test the loop it claims
    late = command_delivery_check('drive/screw_speed', cmd_t, cmd_v, held_t,
                                  held_after([0.1, 0.1, 0.08, 0.1, 0.1, 3.0]))
    assert late.passed is False and late.figures['late'] == 1
    assert late.figures['delay_max_s'] == pytest.approx(3.0) and 3.0 > DELIVERY_LIMIT_S
    # a clamp of the plant explains a held value no command had
    clamped = held_after([0.1, 0.1, 0.08, 0.1, 0.1, 0.1])
    clamped[held_t >= 9.1] = 300.0
    c = command_delivery_check('drive/screw_speed', cmd_t, cmd_v, held_t, clamped)
    assert c.figures['unmatched'] == 1 and c.figures['coalesced'] == 2
    # nothing commanded: nothing to deliver
    none = command_delivery_check('feeder/feed_rate', [], [], held_t, np.full(held_t.size, 6.0))
    assert none.passed is True


def test_a_backlogged_simulator_fails_command_delivery_in_the_bag(tmp_path):
    def bag(delay_s, path):
        w = BagWriter(path, fsync=False).open()
        cmd = w.add_topic(f'{NS}/drive/screw_speed/command', F64)
        held = w.add_topic(f'{NS}/drive/screw_speed/setpoint', F64)
        value = 140.0
        for k in range(1, 1001):
            t = k / 10
            if k % 40 == 0:                               # a command every 4 s
                w.write(cmd, round(t * S), f64(140.0 + k / 40))
            sent = (k - round(delay_s * 10)) // 40 * 40
            if sent >= 40:
                value = 140.0 + sent / 40
            w.write(held, round(t * S), f64(value))
        w.close()
        return path
    for delay, ok in ((0.1, True), (12.0, False)):
        checks = check_run_bag(bag(delay, tmp_path / f'd{delay}'), NS, has_simulator=True)
        d = checks.as_dict()['command_delivery drive/screw_speed']
        assert d['passed'] is ok, d
        assert d['figures']['delay_max_s'] == pytest.approx(delay)


def test_late_commands_are_told_apart_by_the_simulators_pacing_stalls(tmp_path):
    """A late command that waited across a ``pacing_stall`` of the simulator is counted as
    such; one without a stall is not; the stall events come from the bag's events topic."""
    import json
    w = BagWriter(tmp_path / 'b', fsync=False).open()
    cmd = w.add_topic(f'{NS}/drive/screw_speed/command', F64)
    held = w.add_topic(f'{NS}/drive/screw_speed/setpoint', F64)
    events = w.add_topic(f'{NS}/events', 'std_msgs/msg/String')
    # commands at 4 s and 8 s, both held 1.5 s late; the simulator stalled at 4.0 s only
    plan = {4.0: (141.0, 5.5), 8.0: (142.0, 9.5)}
    for t_cmd, (v, _) in plan.items():
        w.write(cmd, round(t_cmd * S), f64(v))
    w.write(events, round(4.0 * S), encode_string(json.dumps(
        {'time_s': 4.0, 'kind': 'pacing_stall',
         'detail': {'wall_gap_ms': 31.0, 'sim_behind_s': 1.4, 'steal_ms': 20.0}})))
    w.write(events, round(6.0 * S), encode_string('not json'))   # a broken record: no stall
    w.write(events, round(9.5 * S), encode_string(json.dumps(
        {'time_s': 9.5, 'kind': 'late_command',
         'detail': {'topic': f'{NS}/drive/screw_speed/command', 'transport_ms': 29.0,
                    'queue_ms': 1.0, 'sim_late_s': 1.5}})))
    w.write(events, round(9.6 * S), encode_string(json.dumps(      # another actuator's
        {'time_s': 9.6, 'kind': 'late_command',
         'detail': {'topic': f'{NS}/feeder/feed_rate/command', 'transport_ms': 1.0,
                    'queue_ms': 40.0, 'sim_late_s': 2.0}})))
    value = 140.0
    for k in range(1, 121):
        t = k / 10
        for v, t_held in plan.values():
            if abs(t - t_held) < 1e-9:
                value = v
        w.write(held, round(t * S), f64(value))
    w.close()
    d = check_run_bag(tmp_path / 'b', NS, has_simulator=True).as_dict()[
        'command_delivery drive/screw_speed']
    assert d['passed'] is False and d['figures']['late'] == 2
    assert d['figures']['simulator_stalls'] == 1
    assert d['figures']['largest_stall_ms'] == pytest.approx(31.0)
    assert d['figures']['late_across_a_stall'] == 1
    assert d['figures']['reported_late'] == 1 and d['figures']['late_mostly_in_transport'] == 1
    assert d['figures']['largest_transport_ms'] == pytest.approx(29.0)
    assert d['figures']['largest_queue_ms'] == pytest.approx(1.0)
    # without an events topic nothing is claimed either way
    from tse_bringup.run_validity import command_delivery_check
    t = np.round(np.arange(1, 121) * 0.1, 1)
    c = command_delivery_check('drive/screw_speed', np.array([4.0]), np.array([141.0]), t,
                               np.where(t >= 5.5, 141.0, 140.0))
    assert 'late_across_a_stall' not in c.figures and c.figures['late'] == 1
    assert 'reported_late' not in c.figures
