"""Node tests of ``scheduler`` over loopback DDS: weights, prediction, parameter checks."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode
from tse_mpc.memberships import thesis_ch7_memberships
from tse_mpc.multimodel import GlobalModel, thesis_ch7_spec


NS = '/tse'


@pytest.fixture(scope='module')
def graph(domain):
    from std_msgs.msg import Float64, Float64MultiArray
    proc = NodeSubprocess('tse_mpc.scheduler_node', domain, namespace=NS)
    client = TestNode(domain)
    weights = client.subscribe(Float64MultiArray, f'{NS}/scheduler/weights')
    each = {n: client.subscribe(Float64, f'{NS}/scheduler/weight/{n}')
            for n in ('regime1', 'regime2', 'regime3')}
    tm = client.subscribe(Float64, f'{NS}/scheduler/tm_prediction')
    pub = client.node.create_publisher(Float64, f'{NS}/drive/screw_speed', 10)
    try:
        client.wait_until(lambda: pub.get_subscription_count() > 0
                          and client.node.count_publishers(f'{NS}/scheduler/weights') > 0,
                          20.0, what='scheduler discovered')
        yield proc, client, pub, weights, each, tm
    finally:
        client.close()
        proc.stop()


def _send(client, pub, weights, value: float, expect_new: bool = True) -> None:
    from std_msgs.msg import Float64
    n0 = len(weights)
    pub.publish(Float64(data=value))
    if expect_new:
        client.wait_until(lambda: len(weights) > n0, 10.0, what=f'weights for N={value}')


def test_weights_are_published_labelled_and_per_regime(graph) -> None:
    proc, client, pub, weights, each, tm = graph
    _send(client, pub, weights, 120.0)
    msg = weights[-1]
    assert msg.layout.dim[0].label == 'regime1,regime2,regime3'
    assert msg.layout.dim[0].size == 3
    np.testing.assert_allclose(msg.data, [0.5, 0.5, 0.0], atol=1e-12)
    client.wait_until(lambda: all(each[n] for n in each) and tm, 10.0, what='per-regime')
    assert [each[n][-1].data for n in ('regime1', 'regime2', 'regime3')] == [0.5, 0.5, 0.0]
    # first sample: global model at rest at 120 rpm (eq. 7.3 static map)
    g = GlobalModel(thesis_ch7_spec())
    assert tm[0].data == pytest.approx(g.steady_state(120.0), abs=1e-9)
    for z in (95.0, 137.0, 170.0):
        _send(client, pub, weights, z)
        np.testing.assert_allclose(weights[-1].data,
                                   thesis_ch7_memberships().weights(z), atol=1e-12)
        assert sum(weights[-1].data) == pytest.approx(1.0, abs=1e-12)


def test_prediction_follows_the_global_model(graph) -> None:
    proc, client, pub, weights, each, tm = graph
    _send(client, pub, weights, 130.0)
    n_tm = len(tm)
    for _ in range(5):
        _send(client, pub, weights, 130.0)
    client.wait_until(lambda: len(tm) >= n_tm + 5, 10.0, what='predictions')
    values = [m.data for m in tm[-6:]]
    assert all(math.isfinite(v) for v in values)
    # after the earlier samples the model moves towards the 130 rpm rest value, monotonically
    d = np.diff(values)
    assert np.all(d * np.sign(209.5 - values[0]) >= -1e-12)


def test_bad_scheduling_values_are_skipped(graph) -> None:
    proc, client, pub, weights, each, tm = graph
    _send(client, pub, weights, 140.0)
    n0 = len(weights)
    _send(client, pub, weights, float('nan'), expect_new=False)
    _send(client, pub, weights, -5.0, expect_new=False)       # below scheduling_min
    _send(client, pub, weights, 150.0)
    client.spin(0.3)
    assert len(weights) == n0 + 1                              # only the good sample
    np.testing.assert_allclose(weights[-1].data, [0.0, 0.0, 1.0])


def test_live_parameters_are_validated_with_reasons(graph) -> None:
    proc, client, pub, weights, each, tm = graph
    fqn = f'{NS}/scheduler'
    ok = client.set_parameters(fqn, {'shape': 'gaussian'})[0]
    assert ok.successful
    _send(client, pub, weights, 130.0)
    np.testing.assert_allclose(weights[-1].data,
                               thesis_ch7_memberships('gaussian').weights(130.0), atol=1e-12)
    bad = client.set_parameters(fqn, {'shape': 'bell'})[0]
    assert not bad.successful and 'not one of' in bad.reason
    bad = client.set_parameters(fqn, {'plateau_fraction': 1.5})[0]
    assert not bad.successful and 'out of range' in bad.reason
    bad = client.set_parameters(fqn, {'centres_rpm': [100.0, 120.0, 140.0]})[0]
    assert not bad.successful and 'read-only' in bad.reason
    bad = client.set_parameters(fqn, {'scheduling_min': 2000.0})[0]
    assert not bad.successful and 'scheduling_min' in bad.reason
    assert client.set_parameters(fqn, {'shape': 'triangular'})[0].successful
    _send(client, pub, weights, 125.0)
    np.testing.assert_allclose(weights[-1].data, [0.25, 0.75, 0.0], atol=1e-12)


@pytest.mark.parametrize('params, match', [
    ({'regime_names': ['a', 'b']}, '2 names for 3 centres'),
    ({'centres_rpm': [100.0, 130.0, 150.0]}, 'differ from the model file centres'),
    ({'centres_rpm': [150.0, 130.0, 110.0], 'model_file': 'none'}, 'strictly increasing'),
    ({'model_file': '/nonexistent/file.yaml'}, 'not found'),
])
def test_bad_start_configuration_exits_with_the_reason(domain, params, match) -> None:
    proc = NodeSubprocess('tse_mpc.scheduler_node', domain, namespace=NS, params=params)
    code = proc.wait(20.0)
    assert code == 2, proc.output()
    assert match in proc.output()
