"""Node tests of ``ewma_filter`` over loopback DDS: recursion, NaN hold, live alpha, reset."""
from __future__ import annotations

import pytest

from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode

NS = '/tse'
RAW, OUT = f'{NS}/die/melt_pressure', f'{NS}/die/melt_pressure/filtered'
TEMP, TEMP_OUT = f'{NS}/die/melt_temperature', f'{NS}/die/melt_temperature/filtered'


@pytest.fixture(scope='module')
def rig(domain):
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64
    proc = NodeSubprocess('tse_mpc.ewma_filter_node', domain, namespace=NS, params={
        'channels': ['die/melt_pressure', 'die/melt_temperature'], 'alpha': [0.5, 1.0],
        'stale_timeout_s': 0.5})
    client = TestNode(domain)
    out = client.subscribe(Float64, OUT)
    temp_out = client.subscribe(Float64, TEMP_OUT)
    diags = client.subscribe(DiagnosticArray, '/diagnostics')
    pubs = {RAW: client.node.create_publisher(Float64, RAW, 10),
            TEMP: client.node.create_publisher(Float64, TEMP, 10)}
    try:
        # both directions matched: a graph-level publisher count does not mean that this
        # client's reader has matched the node's writer (the first output was lost so once)
        readers = [sub for sub in client.node.subscriptions if sub.topic_name in (OUT, TEMP_OUT)]
        assert len(readers) == 2
        client.wait_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                          and all(r.get_publisher_count() > 0 for r in readers), 40.0,
                          what='ewma_filter discovered')
        yield proc, client, pubs, out, temp_out, diags
    finally:
        client.close()
        proc.stop()


def _send(client, pub, box, value, expect=True):
    from std_msgs.msg import Float64
    n0 = len(box)
    pub.publish(Float64(data=value))
    if expect:
        client.wait_until(lambda: len(box) > n0, 10.0, what=f'filtered output of {value}')
        return box[-1].data
    client.spin(0.3)
    assert len(box) == n0, 'a rejected sample must not be published'
    return None


def test_initialises_then_filters(rig):
    proc, client, pubs, out, temp_out, diags = rig
    assert _send(client, pubs[RAW], out, 350.0) == 350.0           # first sample: y_f = y_r
    assert _send(client, pubs[RAW], out, 360.0) == pytest.approx(355.0)
    assert _send(client, pubs[RAW], out, 360.0) == pytest.approx(357.5)
    assert _send(client, pubs[TEMP], temp_out, 211.3) == 211.3     # alpha 1: pass through
    assert _send(client, pubs[TEMP], temp_out, 212.0) == 212.0


def test_nan_is_held_without_poisoning_and_flagged(rig):
    proc, client, pubs, out, temp_out, diags = rig
    before = _send(client, pubs[RAW], out, 357.5)
    _send(client, pubs[RAW], out, float('nan'), expect=False)
    after = _send(client, pubs[RAW], out, 357.5)
    assert after == pytest.approx(0.5 * 357.5 + 0.5 * before)

    def flagged():
        for arr in diags[-5:]:
            for st in arr.status:
                if st.name.endswith('die/melt_pressure'):
                    values = {kv.key: kv.value for kv in st.values}
                    if 'input not finite' in values.get('last_rejection', ''):
                        return True
        return False
    client.wait_until(flagged, 10.0, what='rejection in diagnostics')


def test_stale_channel_is_reported(rig):
    proc, client, pubs, out, temp_out, diags = rig
    n0 = len(diags)

    def stale():
        for arr in diags[n0:]:
            for st in arr.status:
                if st.name.endswith('die/melt_temperature') and st.message.startswith('stale'):
                    return st.level == bytes([1])
        return False
    client.wait_until(stale, 10.0, what='stale WARN for an idle channel')


def test_read_only_channels_are_refused_with_a_reason(rig):
    proc, client, pubs, out, temp_out, diags = rig
    bad = client.set_parameters(f'{NS}/ewma_filter', {'channels': ['x']})[0]
    assert not bad.successful and 'read-only' in bad.reason
    bad = client.set_parameters(f'{NS}/ewma_filter', {'sample_time_s': -1.0})[0]
    assert not bad.successful and 'out of range' in bad.reason


def test_alpha_changes_live_and_bad_values_are_rejected(rig):
    proc, client, pubs, out, temp_out, diags = rig
    fqn = f'{NS}/ewma_filter'
    res = client.set_parameters(fqn, {'alpha': [0.25, 1.0]})[0]
    assert res.successful, res.reason
    prev = _send(client, pubs[RAW], out, 400.0)
    assert _send(client, pubs[RAW], out, 400.0) == pytest.approx(0.25 * 400.0 + 0.75 * prev)
    bad = client.set_parameters(fqn, {'alpha': [1.5, 1.0]})[0]
    assert not bad.successful and 'must be in (0, 1]' in bad.reason
    bad = client.set_parameters(fqn, {'alpha': [0.5]})[0]
    assert not bad.successful and '1 values for 2 channels' in bad.reason
    # tau_f overrides alpha: alpha = 0.1 / (0.9 + 0.1) = 0.1
    assert client.set_parameters(fqn, {'tau_f_s': [0.9, 0.0]})[0].successful
    prev = _send(client, pubs[RAW], out, 300.0)
    assert _send(client, pubs[RAW], out, 300.0) == pytest.approx(0.1 * 300.0 + 0.9 * prev)


def test_reset_service_reinitialises(rig):
    from std_srvs.srv import Trigger
    proc, client, pubs, out, temp_out, diags = rig
    _send(client, pubs[RAW], out, 320.0)
    res = client.call(Trigger, f'{NS}/ewma_filter/reset', Trigger.Request())
    assert res.success
    assert _send(client, pubs[RAW], out, 500.0) == 500.0
