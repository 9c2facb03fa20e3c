"""An integer typed for a double parameter starts the node (``--set``, params file, ``-p``)."""
from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from std_msgs.msg import Float64

from tse_bringup.middleware import middleware_env
from tse_bringup.testing.ros_processes import NodeSubprocess

GRAPH = Path(__file__).parent / 'graphs' / 'two_publishers.yaml'
PUBLISHER = 'tse_bringup.testing.publisher_node'


def test_tse_up_set_an_integer_for_a_double_parameter(domain_id):
    proc = subprocess.Popen(
        [sys.executable, '-m', 'tse_bringup.cli', 'up', str(GRAPH), '--no-sim-time',
         '--set', 'pub_a.rate_hz=20', '--set', 'pub_b.rate_hz=25'],
        env=middleware_env(domain_id=domain_id), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)
    seen = []
    try:
        for line in proc.stdout:     # before: "node pub_a exited with code 2" (type error)
            seen.append(line)
            if 'ready in' in line or 'exited with code' in line:
                break
        proc.send_signal(signal.SIGTERM)
        rest, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert any('ready in' in s for s in seen), ''.join(seen) + rest
    assert proc.returncode == 0, ''.join(seen) + rest


@pytest.mark.parametrize('how', ['params_file', 'ros_arg'])
def test_integer_for_a_double_parameter_in_a_params_file_or_ros_arg(domain_id, test_node,
                                                                    tmp_path, how):
    values = {'topics': ['coerced/value'], 'rate_hz': 50}
    kwargs: dict = {}
    if how == 'params_file':
        path = tmp_path / 'pub.params.yaml'
        path.write_text(yaml.safe_dump({'/**': {'ros__parameters': values}}))
        kwargs['params_file'] = path
    else:
        kwargs['params'] = values
    got = test_node.subscribe(Float64, '/tse/coerced/value')
    with NodeSubprocess(PUBLISHER, domain_id, name='pub', namespace='/tse', **kwargs) as node:
        test_node.wait_until(lambda: len(got) >= 3 or node.popen.poll() is not None, 30.0,
                             what='messages or an exit')
        assert node.popen.poll() is None, node.output()   # before: exit 2, type error
        assert test_node.get_parameters('/tse/pub', ['rate_hz']) == [50.0]


@pytest.mark.parametrize('alpha', [[1, 1], [1, 0.5]], ids=['int_list', 'mixed_list'])
def test_integers_in_a_double_array_parameter(domain_id, test_node, alpha):
    from tse_bringup.graph_description import GraphDescription
    from tse_bringup.launcher import GraphLauncher
    graph = GraphDescription.from_dict({'graph': 'ewma_only', 'nodes': [{
        'name': 'ewma_filter', 'module': 'tse_mpc.ewma_filter_node',
        'parameters': {'channels': ['a/value', 'b/value'], 'alpha': alpha}}]})
    lines: list[str] = []
    with GraphLauncher(graph, domain_id=domain_id, log_sink=lines.append) as launcher:
        launcher.wait_ready(30.0)   # before: exit 2 (int list) or a params-file parse error
        got = test_node.get_parameters('/tse/ewma_filter', ['alpha'])
    assert list(got[0]) == [float(a) for a in alpha], '\n'.join(lines)
