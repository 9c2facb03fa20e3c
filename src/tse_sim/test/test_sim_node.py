"""The extruder_sim node over loopback DDS: rates in sim time, commands, events, parameters,
clean SIGINT shutdown.  One node process (noise off, x20 real time) serves most of the module,
so the tests run in file order; a second one (x50, a short lab) serves the material and lab
tests at the end."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from tse_bringup.lab_result import (BLEND_COMMAND_TOPIC, BLEND_TOPIC, LAB_MELT_INDEX_TOPIC,
                                    LAB_RESULT_LABEL, LAB_RESULT_TOPIC, TRUE_MELT_INDEX_TOPIC,
                                    TRUE_VISCOSITY_TOPIC, LabResult)
from tse_bringup.middleware import configure_middleware
from tse_bringup.testing.ros_processes import (NodeSubprocess, TestNode, claim_domain_id,
                                               wait_until)
from tse_sim.profile import TOPICS

configure_middleware()

NS = '/tse'
FQN = '/tse/extruder_sim'
RTF = 20.0


@pytest.fixture(scope='module')
def graph():
    with claim_domain_id(40, 49) as lease:
        # nice 2: raising it is allowed to anyone (test_nice_reaches_every_thread)
        proc = NodeSubprocess('tse_sim.sim_node', lease.domain_id, namespace=NS,
                              params={'real_time_factor': RTF, 'noise': False, 'seed': 3,
                                      'nice': 2})
        client = TestNode(lease.domain_id, name='sim_node_test')
        try:
            boxes = {t: client.subscribe(Float64, f'{NS}/{t}') for t in TOPICS}
            boxes['/clock'] = client.subscribe(Clock, '/clock')
            boxes['events'] = client.subscribe(String, f'{NS}/events')
            client.wait_until(lambda: len(boxes['die/melt_pressure']) > 5, 30.0,
                              what='die/melt_pressure samples')
            yield proc, client, boxes
        finally:
            client.close()
            proc.stop()


def test_nice_reaches_every_thread(graph):
    from tse_bringup.realtime import thread_nice_values, thread_policies
    proc, client, _ = graph
    client.wait_until(lambda: 'nice 2 for' in proc.output(), 10.0, what='nice logged')
    assert thread_nice_values(proc.pid) == {2}, proc.output()
    assert thread_policies(proc.pid) == {(0, 0)}      # the normal policy: never SCHED_FIFO


@pytest.fixture
def context():
    """A private rclpy context on a private domain, for in-process node tests."""
    import rclpy
    from rclpy.context import Context
    with claim_domain_id(40, 49) as lease:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=lease.domain_id)
        try:
            yield ctx
        finally:
            rclpy.try_shutdown(context=ctx)


def test_offset_defaults_to_the_profile_and_an_explicit_value_wins(context, tmp_path):
    from rclpy.parameter import Parameter

    from tse_sim.sim_node import SimNode
    path = tmp_path / 'half.yaml'
    path.write_text('extends: thesis_ch6\nname: half\ndrive: {speed_offset_rpm: 0.5}\n')
    for extra, expected in (([], 0.5), ([Parameter('drive.speed_offset_rpm', value=2.0)], 2.0)):
        node = SimNode(context=context,
                       parameter_overrides=[Parameter('profile', value=str(path))] + extra)
        try:
            assert node.params['drive.speed_offset_rpm'] == expected
            # Steady at the nominal point with that offset: command = 140 rpm - offset.
            assert node.plant.held_commands.screw_speed_rpm == 140.0 - expected
            assert node.plant.step().screw_speed_rpm == pytest.approx(140.0, abs=0.5)
        finally:
            node.destroy_node()


def test_wander_and_drift_switch_off_alone(context):
    from rclpy.parameter import Parameter

    from tse_sim.sim_node import SimNode
    node = SimNode(context=context, parameter_overrides=[
        Parameter('profile', value='thesis_ch7'), Parameter('noise.wander', value=False),
        Parameter('noise.drift', value=False)])
    try:
        noise = node.plant.profile.noise
        assert not noise.wander.enabled and not noise.drift.enabled
        assert noise.enabled and noise.surging.melt_temperature_std_c > 0.0
    finally:
        node.destroy_node()
    node = SimNode(context=context, parameter_overrides=[Parameter('profile', value='thesis_ch7')])
    try:
        assert node.plant.profile.noise.wander.enabled and node.plant.profile.noise.drift.enabled
    finally:
        node.destroy_node()


def test_bad_profile_or_unknown_parameter_is_a_configuration_error(context):
    from rclpy.parameter import Parameter

    from tse_bringup.base_node import ParamFileError
    from tse_sim.sim_node import SimNode
    with pytest.raises(ParamFileError, match="no such packaged profile"):
        SimNode(context=context, parameter_overrides=[Parameter('profile', value='nope')])
    with pytest.raises(ParamFileError, match=r"unknown parameter\(s\) \['bogus'\]"):
        SimNode(context=context, parameter_overrides=[Parameter('bogus', value=1.0)])


@pytest.mark.parametrize('own_participant', [False, True])
def test_a_plant_step_applies_every_waiting_command_in_order(context, own_participant):
    """Commands queued while the simulator is busy reach the plant at its next step, whether
    they come through the simulator's participant or one of their own.

    No executor spins the node: only the step itself can take them (the executor takes one
    message per wait, and a simulator behind schedule has its timer ready on every wait).
    """
    import rclpy
    from rclpy.parameter import Parameter

    from tse_bringup.qos import COMMAND_QOS
    from tse_sim.sim_node import SimNode
    node = SimNode(context=context, parameter_overrides=[
        Parameter('noise', value=False), Parameter('command_participant', value=own_participant)])
    talker = rclpy.create_node('command_burst', context=context)
    try:
        want = 'extruder_sim_commands' if own_participant else 'extruder_sim'

        def reader_names() -> set[str]:     # an endpoint can be seen before its node's name
            return {i.node_name for i in
                    talker.get_subscriptions_info_by_topic('/feeder/feed_rate/command')}
        wait_until(lambda: reader_names() == {want}, 10.0, what=f'{want} reads the commands')
        links = {kv.key: kv.value for kv in node.links_status().values}
        assert 'subscription /feeder/feed_rate/command' in links
        pub = talker.create_publisher(Float64, 'feeder/feed_rate/command', COMMAND_QOS)
        sub = node._command_subs[1]
        wait_until(lambda: pub.get_subscription_count() > 0 and sub.get_publisher_count() > 0,
                   10.0, what='command topic matched')
        sent = [10.0 + 0.01 * i for i in range(80)]      # within COMMAND_QOS depth 100
        for v in sent:
            pub.publish(Float64(data=v))
        held, taken = [], []
        on_feed = sub.callback
        sub.callback = lambda msg: (taken.append(msg.data), on_feed(msg))
        t0 = node.plant.time_s

        def stepped() -> bool:
            node._step()
            held.append(node.plant.held_commands.feed_rate_kg_h)
            return held[-1] == sent[-1]
        wait_until(stepped, 10.0, what='the last command held')
        assert taken == sent                              # none dropped, none twice
        assert np.all(np.diff(held) >= 0.0)               # never an older one after a newer
        assert node.plant.time_s > t0
    finally:
        talker.destroy_node()
        node.destroy_node()
    if own_participant:        # the helper's context goes with the node
        assert not node._command_participant.context.ok()


def _clock_s(msg: Clock) -> float:
    return msg.clock.sec + msg.clock.nanosec * 1e-9


def test_every_topic_publishes_once_per_0_1_s_of_sim_time(graph):
    _, client, boxes = graph
    client.spin(0.5)
    start = {k: len(v) for k, v in boxes.items()}
    client.spin(2.0)
    clock = [_clock_s(m) for m in boxes['/clock'][start['/clock']:]]
    assert len(clock) > 100
    np.testing.assert_allclose(np.diff(clock), 0.1, atol=1e-6)   # one step per message
    for t in TOPICS:
        n = len(boxes[t]) - start[t]
        assert abs(n - len(clock)) <= 3, t
    # Paced on wall time at about x20 (loose: the machine is shared).
    assert 8.0 < (clock[-1] - clock[0]) / 2.0 < 30.0


def test_a_speed_command_moves_n_within_the_rate_limit(graph):
    _, client, boxes = graph
    pub = client.node.create_publisher(Float64, f'{NS}/drive/screw_speed/command', 10)
    client.wait_until(lambda: pub.get_subscription_count() > 0, 10.0, what='command sub')
    n0 = len(boxes['drive/screw_speed'])
    pub.publish(Float64(data=150.0))
    client.wait_until(lambda: boxes['drive/screw_speed'][-1].data > 151.0 - 1e-6, 20.0,
                      what='N at 150 + 1 rpm offset')
    n = np.array([m.data for m in boxes['drive/screw_speed'][n0 - 1:]])
    steps = np.diff(n)
    assert np.all(steps <= 1.0 + 1e-9) and np.all(steps >= -1e-9)   # 10 rpm/s at 0.1 s
    assert np.count_nonzero(steps > 0.999) >= 5                       # the limit is reached
    client.node.destroy_publisher(pub)


def test_event_service_changes_the_output_and_is_published(graph):
    _, client, boxes = graph
    ok = client.set_parameters(FQN, {'event.die_blockage.pressure_jump_psi': 200.0,
                                     'event.die_blockage.duration_s': 0.0})
    assert all(r.successful for r in ok)
    p_before = boxes['die/melt_pressure'][-1].data
    n0 = len(boxes['die/melt_pressure'])
    res = client.call(Trigger, f'{FQN}/event/die_blockage', Trigger.Request())
    assert res.success, res.message
    assert json.loads(res.message)['detail'] == {'pressure_jump_psi': 200.0, 'duration_s': None}
    client.wait_until(lambda: boxes['die/melt_pressure'][-1].data > p_before + 150.0, 20.0,
                      what='P_m jump')
    assert max(m.data for m in boxes['die/melt_pressure'][n0:]) < p_before + 210.0
    client.wait_until(lambda: any(json.loads(m.data)['kind'] == 'die_blockage'
                                  for m in boxes['events']), 10.0, what='event on topic')
    res = client.call(Trigger, f'{FQN}/event/clear', Trigger.Request())
    assert res.success
    client.wait_until(lambda: boxes['die/melt_pressure'][-1].data < p_before + 5.0, 20.0,
                      what='P_m back after clear')


def test_a_nan_command_is_ignored_and_reported(graph):
    _, client, boxes = graph
    pub = client.node.create_publisher(Float64, f'{NS}/feeder/feed_rate/command', 10)
    client.wait_until(lambda: pub.get_subscription_count() > 0, 10.0, what='command sub')
    pub.publish(Float64(data=math.nan))
    client.wait_until(lambda: any(json.loads(m.data)['kind'] == 'bad_command'
                                  for m in boxes['events']), 10.0, what='bad_command event')
    bad = [json.loads(m.data) for m in boxes['events'] if 'bad_command' in m.data]
    assert bad[0]['detail']['field'] == 'feed_rate_kg_h'
    assert bad[0]['detail']['reason'] == 'nan'
    client.spin(0.3)
    assert boxes['feeder/feed_rate'][-1].data == pytest.approx(6.0)   # held
    client.node.destroy_publisher(pub)


def test_parameters_are_validated_with_a_reason(graph):
    _, client, _ = graph
    too_fast = client.set_parameters(FQN, {'real_time_factor': 1000.0})[0]
    assert not too_fast.successful and 'real_time_factor' in too_fast.reason
    assert '200' in too_fast.reason
    read_only = client.set_parameters(FQN, {'profile': 'thesis_ch7'})[0]
    assert not read_only.successful and 'read-only' in read_only.reason
    bad_mode = client.set_parameters(FQN, {'event.sensor_fault.mode': 'melted'})[0]
    assert not bad_mode.successful and 'not one of' in bad_mode.reason
    assert client.set_parameters(FQN, {'real_time_factor': 40.0})[0].successful
    assert client.get_parameters(FQN, ['real_time_factor', 'publish_rate_hz']) == [40.0, 10.0]
    desc = client.describe_parameters(FQN, ['real_time_factor'])[0]
    assert desc.floating_point_range[0].from_value == 1.0
    assert desc.floating_point_range[0].to_value == 200.0


def test_pause_holds_sim_time_but_keeps_topics_alive(graph):
    _, client, boxes = graph
    assert client.set_parameters(FQN, {'start_paused': True})[0].successful
    # a loaded test process may still be reading clock messages sent before the pause:
    # wait until the clock repeats a value (frozen and the backlog read), then count
    client.wait_until(lambda: len(boxes['/clock']) >= 2
                      and _clock_s(boxes['/clock'][-1]) == _clock_s(boxes['/clock'][-2]),
                      10.0, what='sim time frozen')
    n0 = len(boxes['/clock'])
    client.spin(1.6)
    held = [_clock_s(m) for m in boxes['/clock'][n0:]]
    assert 2 <= len(held) <= 6 and len(set(held)) == 1       # republished at 2 Hz, frozen
    assert client.set_parameters(FQN, {'start_paused': False})[0].successful
    client.wait_until(lambda: _clock_s(boxes['/clock'][-1]) > held[0] + 1.0, 10.0,
                      what='sim time running again')
    after = [_clock_s(m) for m in boxes['/clock'][n0:]]
    resumed = [c for c in after if c > held[0] + 1e-9]
    np.testing.assert_allclose(resumed[0], held[0] + 0.1, atol=1e-6)   # no jump


def test_a_stopped_process_reports_its_pacing_stall_on_the_events_topic(graph):
    """SIGSTOP for 0.3 s (several s of sim time): the simulator says on ``events`` how long
    its pacing stood still and what it cost in sim time, and counts it in its diagnostics."""
    import signal
    import time
    from std_msgs.msg import Float64
    proc, client, boxes = graph
    cmd = client.node.create_publisher(Float64, f'{NS}/drive/screw_speed/command', 10)
    client.wait_until(lambda: cmd.get_subscription_count() > 0, 10.0, what='sim subscribed')
    n0 = len(boxes['events'])
    proc.signal(signal.SIGSTOP)
    try:
        time.sleep(0.1)           # the stall itself, not a wait for discovery
        cmd.publish(Float64(data=141.0))   # written while the simulator cannot receive it
        time.sleep(0.2)
    finally:
        proc.signal(signal.SIGCONT)

    def stalls() -> list:
        return [e for e in (json.loads(m.data) for m in boxes['events'][n0:])
                if e['kind'] == 'pacing_stall']
    client.wait_until(lambda: any(e['detail']['wall_gap_ms'] >= 250.0 for e in stalls()),
                      10.0, what='pacing_stall event')
    big = max(stalls(), key=lambda e: e['detail']['wall_gap_ms'])
    rtf = client.get_parameters(FQN, ['real_time_factor'])[0]    # another case may set it
    assert big['detail']['sim_behind_s'] == pytest.approx(
        rtf * (big['detail']['wall_gap_ms'] / 1e3 - 0.1 / rtf), rel=1e-3)
    assert big['time_s'] > 0.0
    assert big['detail']['steal_ms'] is None or big['detail']['steal_ms'] >= 0.0
    assert big['category'] == 'timing'          # an operator station counts, not lists, them
    # the command's time went into transport: its process stored it only after SIGCONT
    client.wait_until(lambda: any(json.loads(m.data)['kind'] == 'late_command'
                                  for m in boxes['events'][n0:]), 10.0, what='late_command')
    late_records = [json.loads(m.data) for m in boxes['events'][n0:]
                    if json.loads(m.data)['kind'] == 'late_command']
    assert {r['category'] for r in late_records} == {'timing'}
    late = [r['detail'] for r in late_records]
    assert late[0]['topic'] == f'{NS}/drive/screw_speed/command'
    assert late[0]['transport_ms'] >= 150.0 and late[0]['queue_ms'] < late[0]['transport_ms']


def test_sigint_stops_the_node_cleanly(graph):
    proc, _, _ = graph
    assert proc.stop(timeout_s=10.0) == 0
    out = proc.output()
    assert 'Traceback' not in out and 'stopping at sim time' in out


# --------------------------------------------------------------------------- material and lab

# No lab error here (the pure tests check it): the result is then the window's log mean.
LAB = {'lab.interval_s': 0.0, 'lab.delay_s': 8.0, 'lab.container_s': 3.0,
       'lab.repeatability_pct': 0.0, 'lab.viscosity_repeatability_pct': 0.0}


def test_the_packaged_params_file_declares_only_known_keys(context):
    import importlib.resources

    from tse_sim.sim_node import SimNode
    path = importlib.resources.files('tse_sim').joinpath('config/sim_node.params.yaml')
    node = SimNode(context=context, cli_args=['--ros-args', '--params-file', str(path)])
    try:
        given = set(node._parameter_overrides)       # every key of the file, all declared
        assert {'lab.interval_s', 'lab.delay_s', 'lab.container_s',
                'lab.repeatability_pct'} <= given
        assert given <= set(node.params)
        assert node.params['lab.interval_s'] == 1800.0 and node.params['lab.delay_s'] == 1200.0
        assert node.params['lab.container_s'] == 50.0
        assert node.params['lab.repeatability_pct'] == 3.0
        assert node.lab is not None and node.lab.sigma_melt_index == pytest.approx(0.015)
    finally:
        node.destroy_node()


def test_without_a_material_section_there_is_no_blend_input_and_no_lab(context, tmp_path):
    from rclpy.parameter import Parameter

    from tse_sim.sim_node import SimNode
    path = tmp_path / 'pure.yaml'
    path.write_text('extends: thesis_ch6\nname: pure\nmaterial: null\n')
    node = SimNode(context=context, parameter_overrides=[Parameter('profile', value=str(path))])
    try:
        assert node.lab is None and node.plant.material is None
        topics = {s.topic_name for s in node.subscriptions}
        assert not any(t.endswith(BLEND_COMMAND_TOPIC) for t in topics)
        assert not any(p.topic_name.endswith(TRUE_MELT_INDEX_TOPIC) for p in node.publishers)
        assert 'blend_fraction' not in {kv.key for kv in node.diagnostics()[0].values}
    finally:
        node.destroy_node()


def test_a_lab_interval_shorter_than_a_container_is_a_configuration_error(context):
    from rclpy.parameter import Parameter

    from tse_bringup.base_node import ParamFileError
    from tse_sim.sim_node import SimNode
    with pytest.raises(ParamFileError, match='lab.interval_s=10.0 must be 0'):
        SimNode(context=context, parameter_overrides=[
            Parameter('lab.interval_s', value=10.0), Parameter('lab.container_s', value=50.0)])


@pytest.fixture(scope='module')
def material_graph():
    with claim_domain_id(40, 49) as lease:
        # the commands through a participant of their own (the first process: the node's)
        proc = NodeSubprocess('tse_sim.sim_node', lease.domain_id, namespace=NS,
                              params={'real_time_factor': 50.0, 'noise': False, 'seed': 3,
                                      'command_participant': True, **LAB})
        client = TestNode(lease.domain_id, name='sim_node_material_test')
        try:
            boxes = {t: client.subscribe(Float64, f'{NS}/{t}') for t in (
                BLEND_TOPIC, TRUE_MELT_INDEX_TOPIC, TRUE_VISCOSITY_TOPIC, LAB_MELT_INDEX_TOPIC,
                'feeder/feed_rate')}
            boxes['lab'] = client.subscribe(Float64MultiArray, f'{NS}/{LAB_RESULT_TOPIC}')
            boxes['/clock'] = client.subscribe(Clock, '/clock')
            boxes['events'] = client.subscribe(String, f'{NS}/events')
            client.wait_until(lambda: len(boxes[TRUE_MELT_INDEX_TOPIC]) > 2, 30.0,
                              what='true melt index samples')
            yield proc, client, boxes
        finally:
            client.close()
            proc.stop()


def _snapshot(client, boxes) -> float:
    """Pause the node and let every topic drain; return the sim time it paused at.

    Topics arrive at the client with their own lags (one queue each), so times are only
    compared on a paused node: then the k-th true-MI message from the end is at sim second
    floor(t_pause) - k (published at each whole second, none while paused)."""
    assert client.set_parameters(FQN, {'start_paused': True})[0].successful
    client.spin(1.0)
    return _clock_s(boxes['/clock'][-1])


def _resume(client) -> None:
    assert client.set_parameters(FQN, {'start_paused': False})[0].successful


def _truth_times(t_pause: float, n: int) -> np.ndarray:
    return math.floor(t_pause + 1e-6) - np.arange(n)[::-1]


def test_a_blend_command_moves_the_fed_blend_then_the_true_melt_index(material_graph):
    _, client, boxes = material_graph
    t0 = _snapshot(client, boxes)
    n0 = len(boxes[TRUE_MELT_INDEX_TOPIC])
    assert boxes[BLEND_TOPIC][-1].data == 1.0
    assert boxes[TRUE_MELT_INDEX_TOPIC][-1].data == pytest.approx(4.9)
    assert boxes[TRUE_VISCOSITY_TOPIC][-1].data == pytest.approx(899.7, abs=0.1)
    pub = client.node.create_publisher(Float64, f'{NS}/{BLEND_COMMAND_TOPIC}', 10)
    client.wait_until(lambda: pub.get_subscription_count() > 0, 10.0, what='blend sub')
    _resume(client)
    pub.publish(Float64(data=0.3))
    client.wait_until(lambda: boxes[BLEND_TOPIC][-1].data < 0.301, 30.0, what='fed blend 0.3')
    client.wait_until(lambda: boxes[TRUE_MELT_INDEX_TOPIC][-1].data < 4.0, 60.0,
                      what='true MI falling')
    t1 = _snapshot(client, boxes)
    mi = np.array([m.data for m in boxes[TRUE_MELT_INDEX_TOPIC]])
    times = _truth_times(t1, len(mi))
    # 1 Hz of sim time: one message per whole second between the two snapshots.
    assert len(mi) - n0 == math.floor(t1 + 1e-6) - math.floor(t0 + 1e-6)
    assert np.all(np.diff(mi[n0:]) <= 1e-12)
    # The die sees the new blend after the transport delay (30 s at 6 kg/h).
    assert times[np.argmax(mi < 4.9)] - t0 >= 30.0
    assert boxes[TRUE_VISCOSITY_TOPIC][-1].data > 1000.0   # more HDPE2, more viscous
    assert boxes['feeder/feed_rate'][-1].data == pytest.approx(6.0)
    client.node.destroy_publisher(pub)
    _resume(client)


def test_a_lab_sample_on_demand_comes_back_with_its_window(material_graph):
    from tse_bringup.qos import LATCHED_QOS
    _, client, boxes = material_graph
    n_lab = len(boxes['lab'])
    res = client.call(Trigger, f'{FQN}/lab/sample', Trigger.Request())
    assert res.success, res.message
    sample = json.loads(res.message)
    assert sample['sample_end_s'] - sample['sample_start_s'] == pytest.approx(3.0)
    assert sample['ready_s'] - sample['sample_end_s'] == pytest.approx(8.0)
    client.wait_until(lambda: len(boxes['lab']) > n_lab, 60.0, what='lab result')
    client.wait_until(lambda: _clock_s(boxes['/clock'][-1]) > sample['ready_s'] + 1.5, 20.0,
                      what='the truth after the ready time')
    t_pause = _snapshot(client, boxes)
    msg = boxes['lab'][n_lab]
    assert msg.layout.dim[0].label == LAB_RESULT_LABEL and msg.layout.dim[0].size == 4
    result = LabResult.from_array(msg.data)
    assert result.sample_start_s == pytest.approx(sample['sample_start_s'], abs=1e-9)
    assert result.sample_end_s == pytest.approx(sample['sample_end_s'], abs=1e-9)
    # The window starts at the sim time of the call: a step time the node published.
    assert any(abs(_clock_s(m) - result.sample_start_s) < 1e-6 for m in boxes['/clock'])
    # Published at the ready time (the node's own event stamps), stamped with its window.
    events = [json.loads(m.data) for m in boxes['events']]
    done = [e for e in events if e['kind'] == 'lab_result'
            and e['detail']['sample_start_s'] == result.sample_start_s]
    assert len(done) == 1
    assert sample['ready_s'] - 1e-6 <= done[0]['time_s'] <= sample['ready_s'] + 0.1 + 1e-6
    assert any(e['kind'] == 'lab_sample' and e['detail']['on_demand'] for e in events)
    # The die MI is still falling after the blend step: the result lies within the truth of
    # its window (whole seconds around it), above the truth when it arrived.
    mi = np.array([m.data for m in boxes[TRUE_MELT_INDEX_TOPIC]])
    times = _truth_times(t_pause, len(mi))
    around = mi[(times >= math.floor(result.sample_start_s))
                & (times <= math.ceil(result.sample_end_s))]
    assert len(around) >= 3 and around.max() - around.min() > 1e-3
    assert around.min() <= result.melt_index_g_10min <= around.max()
    assert mi[times >= sample['ready_s']][0] < around.min()
    assert result.viscosity_pa_s > 900.0
    assert boxes[LAB_MELT_INDEX_TOPIC][-1].data == result.melt_index_g_10min
    # Latched: a late subscriber still gets the result.
    late: list = []
    client.node.create_subscription(Float64MultiArray, f'{NS}/{LAB_RESULT_TOPIC}', late.append,
                                    LATCHED_QOS)
    client.wait_until(lambda: late, 10.0, what='latched lab result')
    assert list(late[-1].data) == list(msg.data)
    _resume(client)


def test_lab_parameters_are_declared_read_only(material_graph):
    _, client, _ = material_graph
    assert client.get_parameters(FQN, ['lab.delay_s', 'lab.interval_s']) == [8.0, 0.0]
    refused = client.set_parameters(FQN, {'lab.delay_s': 100.0})[0]
    assert not refused.successful and 'read-only' in refused.reason
    desc = client.describe_parameters(FQN, ['lab.repeatability_pct'])[0]
    assert desc.read_only and desc.floating_point_range[0].to_value == 50.0
    assert '2-sigma' in desc.description


def test_the_command_participant_holds_the_readers_and_stops_cleanly(material_graph):
    """The blend command above went through the helper node ``extruder_sim_commands`` (its
    own participant); the simulator reports its readers in its links and stops cleanly."""
    from diagnostic_msgs.msg import DiagnosticArray
    proc, client, _ = material_graph
    topic = f'{NS}/{BLEND_COMMAND_TOPIC}'
    client.wait_until(lambda: {i.node_name for i in client.node.get_subscriptions_info_by_topic(
        topic)} == {'extruder_sim_commands'}, 10.0, what='the helper node reads the blend')
    diags = client.subscribe(DiagnosticArray, '/diagnostics')

    def links() -> dict:
        for msg in diags:
            for st in msg.status:
                if st.name == f'{FQN}: links':
                    return {kv.key: kv.value for kv in st.values}
        return {}
    client.wait_until(lambda: links(), 10.0, what='links status')
    assert f'subscription {topic}' in links()
    assert f'subscription {NS}/drive/screw_speed/command' in links()
    assert proc.stop(timeout_s=10.0) == 0
    assert 'Traceback' not in proc.output()
