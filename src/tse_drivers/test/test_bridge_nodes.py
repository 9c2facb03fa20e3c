"""The two bridge nodes in-process (private context, loopback DDS) against in-process devices.

Topics, commands through the guard, diagnostics, live command_mode, params files.
"""
from __future__ import annotations

import importlib.resources
import time
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from std_msgs.msg import Float64

from tse_bringup.base_node import ParamFileError
from tse_bringup.testing.ros_processes import TestNode, claim_domain_id
from tse_drivers.feeder_bridge_node import FeederBridgeNode
from tse_drivers.plc_bridge_node import PlcBridgeNode

CONFIG = Path(str(importlib.resources.files('tse_drivers') / 'config'))


@pytest.fixture
def ros():
    with claim_domain_id(80, 89) as lease:
        with TestNode(lease.domain_id) as tn:
            yield tn


def _statuses(msgs: list[DiagnosticArray], node: str) -> dict[str, object]:
    """Latest status per component of ``node``."""
    out = {}
    for arr in msgs:
        for s in arr.status:
            if s.name.startswith(node):
                out[s.name[len(node):].lstrip(': ') or 'node'] = s
    return out


def _values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_plc_bridge_publishes_takes_commands_and_reports(ros, shared_plc):
    dev = shared_plc
    dev.call(dev.server.set_command('drive/screw_speed/command', 139.0))
    node = PlcBridgeNode(context=ros.context, namespace='/tse', cli_args=[
        '--ros-args', '--params-file', str(CONFIG / 'plc_bridge.yaml'),
        '-p', f'url:={dev.url}'])
    ros.executor.add_node(node)
    try:
        temps = ros.subscribe(Float64, '/tse/die/melt_temperature')
        zone = ros.subscribe(Float64, '/tse/barrel/zone4/temperature')
        diags = ros.subscribe(DiagnosticArray, '/diagnostics')
        cmd = ros.node.create_publisher(Float64, '/tse/drive/screw_speed/command', 10)
        ros.wait_until(lambda: len(temps) >= 10 and len(zone) >= 10, 20, 'topics')
        assert temps[-1].data == pytest.approx(225.0)
        assert zone[-1].data == pytest.approx(200.0)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            cmd.publish(Float64(data=145.0))
            ros.spin(0.1)
        ros.wait_until(lambda: dev.server.read_command('drive/screw_speed/command') == 145.0,
                       3, 'command applied')
        def reported() -> bool:
            c = _statuses(diags[-3:], '/tse/plc_bridge').get('command drive/screw_speed/command')
            return c is not None and _values(c)['readback'] == '145'

        ros.wait_until(reported, 4, 'read-back in the diagnostics')
        st = _statuses(diags[-3:], '/tse/plc_bridge')
        assert st['connection'].level == b'\x00' and st['connection'].message == 'connected'
        assert _values(st['connection'])['acquisition'] == 'subscription'
        assert st['channels'].level == b'\x00'
        assert float(_values(st['channels'])['die/melt_temperature.rate_hz']) > 5.0
        assert st['command drive/screw_speed/command'].message == 'remote_active'
        assert 'bridge_latency_p99_ms' in _values(st['errors'])
        # Local mode: nothing more is written.
        res = ros.set_parameters('/tse/plc_bridge', {'command_mode': 'local'})
        assert res[0].successful
        for _ in range(5):
            cmd.publish(Float64(data=160.0))
            ros.spin(0.1)
        assert dev.server.read_command('drive/screw_speed/command') == 145.0
        res = ros.set_parameters('/tse/plc_bridge', {'url': 'opc.tcp://elsewhere:4840/'})
        assert not res[0].successful and 'read-only' in res[0].reason
    finally:
        ros.executor.remove_node(node)
        node.destroy_node()


def test_feeder_bridge_publishes_takes_commands_and_reports(ros, feeder_device):
    srv = feeder_device(setpoint=6.0, actual=6.1)
    srv.set_field('alarms', {'interlock': True})
    node = FeederBridgeNode(context=ros.context, namespace='/tse', cli_args=[
        '--ros-args', '--params-file', str(CONFIG / 'feeder_bridge.yaml'),
        '-p', f'port:={srv.settings.port}', '-p', 'timeout_s:=0.1'])
    ros.executor.add_node(node)
    try:
        feed = ros.subscribe(Float64, '/tse/feeder/feed_rate')
        diags = ros.subscribe(DiagnosticArray, '/diagnostics')
        cmd = ros.node.create_publisher(Float64, '/tse/feeder/feed_rate/command', 10)
        ros.wait_until(lambda: len(feed) >= 5, 20, 'feed rate')
        assert feed[-1].data == pytest.approx(6.1, rel=1e-6)
        for _ in range(8):
            cmd.publish(Float64(data=float('nan')))            # rejected, logged once
            ros.spin(0.05)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.0:
            cmd.publish(Float64(data=6.2))
            ros.spin(0.1)
        ros.wait_until(lambda: abs(srv.get_field('setpoint') - 6.2) < 1e-6, 3, 'set-point')
        ros.wait_until(lambda: 'device' in _statuses(diags[-2:], '/tse/feeder_bridge')
                       and _values(_statuses(diags[-2:], '/tse/feeder_bridge')[
                           'command feeder/feed_rate/command'])['guard_rejected'] == '8', 4,
                       'diagnostics')
        st = _statuses(diags[-3:], '/tse/feeder_bridge')
        assert st['connection'].message == 'connected'
        assert st['device'].level == b'\x02' and 'interlock' in st['device'].message
        assert _values(st['command feeder/feed_rate/command'])['guard_rejected'] == '8'
    finally:
        ros.executor.remove_node(node)
        node.destroy_node()


def test_unknown_params_file_key_and_bad_values_are_refused(ros, tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**:\n  ros__parameters:\n    transport: tcp\n    baud_rate: 9600\n')
    with pytest.raises(ParamFileError, match=r"unknown parameter\(s\) \['baud_rate'\]"):
        FeederBridgeNode(context=ros.context, cli_args=['--ros-args', '--params-file',
                                                        str(bad)])
    with pytest.raises(ParamFileError, match='parity'):
        FeederBridgeNode(context=ros.context,
                         parameter_overrides=[Parameter('parity', value='X')])
    with pytest.raises(ValueError, match='security.mode'):
        PlcBridgeNode(context=ros.context, parameter_overrides=[
            Parameter('security.policy', value='Basic256Sha256')])
    with pytest.raises(ValueError, match='missing.yaml not found'):
        PlcBridgeNode(context=ros.context, parameter_overrides=[
            Parameter('tag_table', value=str(tmp_path / 'missing.yaml'))])
