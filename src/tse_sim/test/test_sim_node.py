"""The extruder_sim node over loopback DDS: rates in sim time, commands, events, parameters,
clean SIGINT shutdown.  One node process (noise off, x20 real time) serves the whole module,
so the tests run in file order."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger

from tse_bringup.middleware import configure_middleware
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode, claim_domain_id
from tse_sim.profile import TOPICS

configure_middleware()

NS = '/tse'
FQN = '/tse/extruder_sim'
RTF = 20.0


@pytest.fixture(scope='module')
def graph():
    with claim_domain_id(40, 49) as lease:
        proc = NodeSubprocess('tse_sim.sim_node', lease.domain_id, namespace=NS,
                              params={'real_time_factor': RTF, 'noise': False, 'seed': 3})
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
    client.spin(0.3)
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


def test_sigint_stops_the_node_cleanly(graph):
    proc, _, _ = graph
    assert proc.stop(timeout_s=10.0) == 0
    out = proc.output()
    assert 'Traceback' not in out and 'stopping at sim time' in out
