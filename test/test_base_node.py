"""TseNode over DDS: declared parameters (describe, set, reject with reason), diagnostics,
params-file validation, clean SIGINT/SIGTERM shutdown; in process: read-only list parameters
(empty or overridden)."""
from __future__ import annotations

import signal
import subprocess
import sys

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter

from tse_bringup.base_node import ParamFileError, ParamSpec, TseNode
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


def test_links_status_follows_the_matched_subscriptions(publisher, test_node):
    """``/tse/pub: links`` counts the subscriptions its publisher of /tse/a has matched: one
    while the test node subscribes, none after it unsubscribes."""
    from std_msgs.msg import Float64
    box = test_node.subscribe(DiagnosticArray, '/diagnostics')

    def matched() -> str | None:
        for m in reversed(box):
            for s in m.status:
                if s.name == '/tse/pub: links':
                    assert s.level == bytes([0])
                    return {kv.key: kv.value for kv in s.values}.get('publisher /tse/a')
        return None

    test_node.wait_until(lambda: matched() == '0', 20.0, what='links with no subscriber')
    sub = test_node.node.create_subscription(Float64, '/tse/a', lambda m: None, 10)
    test_node.wait_until(lambda: matched() == '1', 20.0, what='links with one subscriber')
    test_node.node.destroy_subscription(sub)
    test_node.wait_until(lambda: matched() == '0', 20.0, what='links after unsubscribing')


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


# -- read-only list parameters, in process (rclpy's test_node.py style) -----------------------
EMPTY_LISTS = [
    ParamSpec('names', [], 'read-only string list', read_only=True, item_type=str),
    ParamSpec('gains', [], 'read-only double list', read_only=True, item_type=float),
    ParamSpec('tags', ['a'], 'read-only string list, not empty by default', read_only=True),
    ParamSpec('free', [], 'writable string list', item_type=str),
]
TYPES = {'names': Parameter.Type.STRING_ARRAY, 'gains': Parameter.Type.DOUBLE_ARRAY,
         'tags': Parameter.Type.STRING_ARRAY, 'free': Parameter.Type.STRING_ARRAY}


def _list_node(context, **kwargs) -> TseNode:
    return TseNode('lists', param_specs=EMPTY_LISTS, context=context, **kwargs)


@pytest.mark.parametrize('how, expected', [
    ('defaults', {'names': [], 'gains': [], 'tags': ['a'], 'free': []}),
    ('parameter_overrides', {'names': ['x', 'y'], 'gains': [1.0, 2.5], 'tags': [], 'free': []}),
    ('cli_args', {'names': ['x'], 'gains': [1.0, 2.0], 'tags': [], 'free': []}),
    ('cli_args_empty', {'names': [], 'gains': [], 'tags': ['b'], 'free': []}),
    ('params_file', {'names': ['p'], 'gains': [], 'tags': [], 'free': ['q']}),
])
def test_read_only_list_parameters_empty_or_overridden(test_node, tmp_path, how, expected):
    kwargs: dict = {}
    if how == 'parameter_overrides':
        kwargs['parameter_overrides'] = [
            Parameter('names', Parameter.Type.STRING_ARRAY, ['x', 'y']),
            Parameter('gains', Parameter.Type.DOUBLE_ARRAY, [1.0, 2.5]),
            Parameter('tags', Parameter.Type.STRING_ARRAY, [])]
    elif how == 'cli_args':     # an integer list for a double list is taken as doubles
        kwargs['cli_args'] = ['--ros-args', '-p', "names:=['x']", '-p', 'gains:=[1, 2]',
                              '-p', 'tags:=[]']
    elif how == 'cli_args_empty':   # rcl hands an empty list in untyped (NOT_SET)
        kwargs['cli_args'] = ['--ros-args', '-p', 'names:=[]', '-p', 'gains:=[]', '-p',
                              "tags:=['b']", '-p', 'free:=[]']
    elif how == 'params_file':
        path = tmp_path / 'lists.yaml'
        path.write_text("lists:\n  ros__parameters:\n    names: ['p']\n    gains: []\n"
                        "    tags: []\n    free: ['q']\n")
        kwargs['cli_args'] = ['--ros-args', '--params-file', str(path)]
    node = _list_node(test_node.context, **kwargs)
    try:
        for name, value in expected.items():
            param = node.get_parameter(name)
            assert (param.type_, list(param.value)) == (TYPES[name], value), name
            assert node.params[name] == value
            desc = node.describe_parameter(name)
            assert desc.type == TYPES[name].value
            assert desc.read_only is (name != 'free')
        for name in ('names', 'gains', 'tags'):
            res = node.set_parameters([Parameter(name, TYPES[name],
                                                 [1.0] if name == 'gains' else ['z'])])[0]
            assert not res.successful and 'read-only' in res.reason, (name, res.reason)
            assert list(node.get_parameter(name).value) == expected[name]
        assert node.set_parameters([Parameter('free', Parameter.Type.STRING_ARRAY,
                                              ['z'])])[0].successful
        assert node.params['free'] == ['z']
    finally:
        node.destroy_node()


def test_a_wrong_typed_list_override_is_refused_naming_the_parameter(test_node):
    with pytest.raises(ParamFileError, match='parameter gains'):
        _list_node(test_node.context, cli_args=['--ros-args', '-p', "gains:=['x']"])
