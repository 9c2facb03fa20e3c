"""TseNode over DDS: declared parameters (describe, set, reject with reason), diagnostics,
params-file validation, clean SIGINT/SIGTERM shutdown."""
from __future__ import annotations

import signal
import subprocess
import sys

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterType

from tse_bringup.middleware import middleware_env
from tse_bringup.testing.ros_processes import NodeSubprocess

MODULE = 'tse_bringup.testing.publisher_node'


@pytest.fixture
def publisher(domain_id):
    proc = NodeSubprocess(MODULE, domain_id, name='pub', namespace='/tse',
                          params={'topics': ['a'], 'rate_hz': 10.0})
    yield proc
    proc.stop()


def test_describe_set_and_reject_with_reason(publisher, test_node):
    test_node.wait_until(lambda: test_node.node_visible('pub', '/tse'), 20.0, what='node')
    desc = test_node.describe_parameters('/tse/pub', ['rate_hz', 'count'])
    assert desc[0].read_only and desc[0].type == ParameterType.PARAMETER_DOUBLE
    assert desc[0].floating_point_range[0].from_value == pytest.approx(0.1)
    assert '[Hz]' in desc[0].description
    assert desc[1].integer_range[0].to_value == 10_000_000

    ok = test_node.set_parameters('/tse/pub', {'count': 5})
    assert ok[0].successful
    assert test_node.get_parameters('/tse/pub', ['count']) == [5]

    read_only = test_node.set_parameters('/tse/pub', {'rate_hz': 5.0})
    assert not read_only[0].successful and 'read-only' in read_only[0].reason
    out_of_range = test_node.set_parameters('/tse/pub', {'count': -3})
    assert not out_of_range[0].successful
    assert 'count' in out_of_range[0].reason
    wrong_type = test_node.set_parameters('/tse/pub', {'count': 'many'})
    assert not wrong_type[0].successful
    assert test_node.get_parameters('/tse/pub', ['count']) == [5]


def test_diagnostics_published_about_once_a_second(publisher, test_node):
    box = test_node.subscribe(DiagnosticArray, '/diagnostics')
    test_node.wait_until(lambda: any(s.name == '/tse/pub' for m in box for s in m.status),
                         20.0, what='diagnostics of /tse/pub')
    n0 = len(box)
    test_node.spin(2.5)
    assert 1 <= len(box) - n0 <= 4
    status = next(s for m in box for s in m.status if s.name == '/tse/pub')
    assert status.hardware_id == '/tse'
    assert {kv.key for kv in status.values} == {'sent'}


@pytest.mark.parametrize('content, needle', [
    ('pub:\n  ros__parameters:\n    bogus_key: 1\n', "unknown parameter(s) ['bogus_key']"),
    ('pub:\n  ros__parameters:\n    rate_hz: 50000.0\n', 'rate_hz'),
    ('pub:\n  ros__parameters:\n    count: [1,\n', 'params file'),
])
def test_bad_params_file_fails_fast_naming_the_key(tmp_path, domain_id, content, needle):
    path = tmp_path / 'p.yaml'
    path.write_text(content)
    res = subprocess.run(
        [sys.executable, '-m', MODULE, '--ros-args', '-r', '__node:=pub', '--params-file',
         str(path)], env=middleware_env(domain_id=domain_id), capture_output=True, text=True,
        timeout=30)
    assert res.returncode == 2, res.stderr
    assert needle in res.stderr


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_clean_shutdown_on_signal(publisher, test_node, sig):
    test_node.wait_until(lambda: test_node.node_visible('pub', '/tse'), 20.0, what='node')
    publisher.signal(sig)
    assert publisher.wait(10.0) == 0, publisher.output()
