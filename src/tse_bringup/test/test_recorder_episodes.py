"""The recorder over DDS: a second publisher is not a loss, a clock going back is marked.

A real recorder process, the test process publishing from a :class:`TestNode` once the
recorder's subscriptions have matched (polled, never a fixed sleep).
"""
from __future__ import annotations

import signal

import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy

from tse_bringup.bag_reader import read_bag_series, read_bag_strings, stamp_reversals
from tse_bringup.run_validity import check_run_bag
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode, claim_domain_id

RECORDER = '/tse/recorder'
S = 1_000_000_000


@pytest.fixture
def domain():
    with claim_domain_id(70, 79) as lease:
        yield lease.domain_id


def start_recorder(domain: int, out, **params) -> NodeSubprocess:
    base = {'output_dir': str(out), 'bag_name': 'bag', 'discovery_period_s': 0.2,
            'flush_period_s': 0.2}
    base.update(params)
    return NodeSubprocess('tse_bringup.recorder_node', domain, namespace='/tse', params=base)


def reliable(depth: int = 1000) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)


def status(box: list, component: str = '') -> dict[str, str]:
    name = RECORDER + (f': {component}' if component else '')
    for arr in reversed(box):
        for st in arr.status:
            if st.name == name:
                return {kv.key: kv.value for kv in st.values} | {'_level': st.level[0],
                                                                 '_message': st.message}
    return {}


def test_second_publisher_on_a_topic_is_not_counted_as_lost(domain, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64
    topic = '/tse/drive/screw_speed/command'
    with TestNode(domain) as test, start_recorder(domain, tmp_path) as rec:
        diags = test.subscribe(DiagnosticArray, '/diagnostics')
        first = test.node.create_publisher(Float64, topic, reliable())
        test.wait_until(lambda: first.get_subscription_count() > 0, 20.0,
                        what='recorder subscribed')
        for k in range(300):                             # the controller's numbers run ahead
            first.publish(Float64(data=float(k)))
        second = test.node.create_publisher(Float64, topic, reliable())   # an operator's
        test.wait_until(lambda: second.get_subscription_count() > 0, 20.0,
                        what='second publisher matched')
        for k in range(300):
            first.publish(Float64(data=float(300 + k)))
            second.publish(Float64(data=-1.0 - k))
        test.wait_until(lambda: status(diags, 'topics').get(topic) == '900', 15.0,
                        what='every message recorded')
        st = status(diags)
        assert st['lost'] == '0', st['_message']
        rec.signal(signal.SIGINT)
        assert rec.wait(15.0) == 0, rec.output()
    t, v = read_bag_series(tmp_path / 'bag', [topic])[topic]
    assert sorted(v[v >= 0]) == list(range(600)) and (v < 0).sum() == 300


def test_clock_going_back_is_marked_in_the_bag_and_diagnostics(domain, tmp_path):
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    def at(s: float) -> Clock:
        return Clock(clock=Time(sec=int(s), nanosec=round((s % 1) * 1e9) % S))

    with TestNode(domain) as test, start_recorder(domain, tmp_path, use_sim_time=True) as rec:
        diags = test.subscribe(DiagnosticArray, '/diagnostics')
        clock = test.node.create_publisher(Clock, '/clock', reliable(10))
        pub = test.node.create_publisher(Float64, '/tse/die/melt_temperature', reliable())
        test.wait_until(lambda: pub.get_subscription_count() and
                        clock.get_subscription_count() >= 2, 20.0, what='recorder subscribed')
        for episode, steps in ((1, 300), (2, 50)):       # the simulator restarts at 0
            for k in range(1, steps + 1):
                clock.publish(at(k / 10))
                pub.publish(Float64(data=episode * 1000.0 + k))
        test.wait_until(lambda: status(diags).get('clock_jumps_back') == '1' and
                        status(diags, 'topics').get('/tse/die/melt_temperature') == '350',
                        15.0, what='the jump counted and every sample recorded')
        st = status(diags)
        assert st['_level'] == 1 and 'the clock went back 1 times' in st['_message']
        rec.signal(signal.SIGINT)
        assert rec.wait(15.0) == 0, rec.output()
    assert 'clock went back from 30.000 s to 0.100 s' in rec.output()
    bag = tmp_path / 'bag'
    stamps, texts = read_bag_strings(bag, ['/tse/recorder/clock_discontinuity'])[
        '/tse/recorder/clock_discontinuity']
    assert texts == ['clock went back from 30.000 s to 0.100 s'] and stamps[0] == S // 10
    rev = stamp_reversals(bag)['/tse/die/melt_temperature']
    assert rev.count == 1 and rev.first_index == 300
    t, v = read_bag_series(bag, ['/tse/die/melt_temperature'])['/tse/die/melt_temperature']
    assert np.sum(v > 2000) == 50                        # both episodes kept
    checks = check_run_bag(bag, '/tse', run_start_s=0.1, run_end_s=30.0,
                           topics=('die/melt_temperature',))
    assert [c.name for c in checks.failed()] == ['stamp_order']
    assert checks.as_dict()['stamp_order']['figures']['clock_discontinuities'] == 1
