"""The two bridge nodes in-process (private context, loopback DDS) against in-process devices.

Topics, commands through the guard, diagnostics, live command_mode, params files, and a
foreign set-point written into each device by another client: ERROR naming it, restored at
the rate limit (sampled in the device), OK again; the read-back topics carry the device's
value.
"""
from __future__ import annotations

import importlib.resources
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.parameter import Parameter
from rclpy.qos import QoSReliabilityPolicy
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


def _command_statuses(msgs: list[DiagnosticArray], name: str) -> list:
    """Every status named ``name``, in arrival order."""
    return [st for arr in msgs for st in arr.status if st.name == name]


def _spin_commanding(ros, pub, value: float, until, timeout_s: float, what: str) -> None:
    """Publish ``value`` at 10 Hz (a live controller) while waiting for ``until()``."""
    def step() -> bool:
        pub.publish(Float64(data=value))
        ros.spin(0.1)
        return until()

    ros.wait_until(step, timeout_s, what)


def _check_foreign_episode(ros, pub, sp_topic, make_sampler, foreign, component,
                           rate_limited, *, commanded, foreign_value, rate, read_device):
    """Write ``foreign_value`` with another client; ERROR naming it, ramp back, OK again.

    Returns the time from the write to the device back at ``commanded`` with an OK status.
    """
    diags = ros.subscribe(DiagnosticArray, '/diagnostics')
    sp_msgs = ros.subscribe(Float64, sp_topic)
    _spin_commanding(ros, pub, commanded, lambda: read_device() == commanded
                     and len(sp_msgs) > 0 and sp_msgs[-1].data == commanded, 20,
                     'device and read-back topic at the command')
    info = ros.node.get_publishers_info_by_topic(sp_topic)
    assert [i.qos_profile.reliability for i in info] == [QoSReliabilityPolicy.RELIABLE]
    n_diag, n_sp = len(diags), len(sp_msgs)
    dev = make_sampler(read_device)
    t_w = time.monotonic()
    foreign(foreign_value)
    seen = []

    def level_sequence() -> list:
        seen[:] = [(s.level, s.message) for s in _command_statuses(diags[n_diag:], component)]
        return seen

    _spin_commanding(ros, pub, commanded, lambda: any(
        lvl == b'\x02' and f'foreign set-point {foreign_value:g}' in msg
        for lvl, msg in level_sequence()), 5, 'ERROR naming the foreign value')
    _spin_commanding(ros, pub, commanded, lambda: read_device() == commanded and
                     level_sequence()[-1][0] == b'\x00', 15, 'restored and OK again')
    dev.stop()
    back_s = time.monotonic() - t_w
    t0, y, t1 = dev.arrays(since=t_w)
    assert y.min() >= commanded - 1e-9 and y.max() <= foreign_value + 1e-9
    # from the highest value the sampler saw on (no step back): the foreign value itself, or
    # the guard's first step back from it when a command arrived and was served at once
    # (write on arrival: the foreign value may stay in the device for a few ms only)
    k = int(np.argmax(y))
    assert y[k] == pytest.approx(foreign_value, abs=rate * 0.2)
    rate_limited(t0[k:], y[k:], t1[k:], rate, rate * 0.2)
    levels = [lvl for lvl, _ in seen]
    first_error = levels.index(b'\x02')
    assert all(lvl == b'\x02' for lvl in levels[first_error:levels.index(b'\x00',
                                                                          first_error)])
    assert seen[-1][1] == 'remote_active'
    # The read-back topic: the device's own values, from the foreign one back to the command.
    published = [m.data for m in sp_msgs[n_sp:]]
    assert foreign_value in published and published[-1] == commanded == read_device()
    assert all(commanded - 1e-9 <= v <= foreign_value + 1e-9 for v in published)
    return back_s


def test_feeder_bridge_undoes_a_foreign_set_point_and_publishes_the_read_back(
        ros, feeder_device, device_sampler, rate_limited):
    from pymodbus.client import ModbusTcpClient
    srv = feeder_device(setpoint=10.0, actual=10.0)
    node = FeederBridgeNode(context=ros.context, namespace='/tse', cli_args=[
        '--ros-args', '--params-file', str(CONFIG / 'feeder_bridge.yaml'),
        '-p', f'port:={srv.settings.port}', '-p', 'timeout_s:=0.1'])
    ros.executor.add_node(node)
    rmap = node.rmap

    def second_master(v: float) -> None:
        client = ModbusTcpClient('127.0.0.1', port=srv.settings.port, timeout=1.0)
        try:
            assert client.connect()
            f = rmap.command.field
            assert not client.write_registers(f.address, f.encode(v), device_id=1).isError()
        finally:
            client.close()

    try:
        cmd = ros.node.create_publisher(Float64, '/tse/feeder/feed_rate/command', 10)
        back_s = _check_foreign_episode(
            ros, cmd, '/tse/feeder/feed_rate/setpoint', device_sampler,
            second_master, '/tse/feeder_bridge: command feeder/feed_rate/command',
            rate_limited, commanded=10.0, foreign_value=11.5, rate=0.5,
            read_device=lambda: srv.get_field('setpoint'))
        assert back_s == pytest.approx(1.5 / 0.5, abs=2.0)
        print(f'\nfeeder node: 11.5 -> 10 kg/h and OK again {back_s:.2f} s after the write')
    finally:
        ros.executor.remove_node(node)
        node.destroy_node()


def test_plc_bridge_undoes_a_foreign_set_point_and_publishes_the_read_back(
        ros, shared_plc, device_sampler, rate_limited):
    from asyncua import Client, ua
    dev = shared_plc
    dev.call(dev.server.set_command('drive/screw_speed/command', 150.0))
    node = PlcBridgeNode(context=ros.context, namespace='/tse', cli_args=[
        '--ros-args', '--params-file', str(CONFIG / 'plc_bridge.yaml'),
        '-p', f'url:={dev.url}'])
    ros.executor.add_node(node)
    node_id = str(node.table.command('drive/screw_speed/command').node_id)

    async def write(v: float) -> None:
        async with Client(dev.url, timeout=5) as client:
            await client.get_node(node_id).write_value(
                ua.DataValue(ua.Variant(v, ua.VariantType.Double)))

    try:
        cmd = ros.node.create_publisher(Float64, '/tse/drive/screw_speed/command', 10)
        back_s = _check_foreign_episode(
            ros, cmd, '/tse/drive/screw_speed/setpoint', device_sampler,
            lambda v: dev.call(write(v)), '/tse/plc_bridge: command drive/screw_speed/command',
            rate_limited, commanded=150.0, foreign_value=180.0, rate=10.0,
            read_device=lambda: dev.server.read_command('drive/screw_speed/command'))
        assert back_s == pytest.approx(30.0 / 10.0, abs=2.0)
        print(f'\nPLC node: 180 -> 150 rpm and OK again {back_s:.2f} s after the write')
    finally:
        ros.executor.remove_node(node)
        node.destroy_node()


def test_bridges_declare_write_on_command_and_pass_it_to_their_links(ros, shared_plc,
                                                                     feeder_device):
    srv = feeder_device()
    plc = PlcBridgeNode(context=ros.context, namespace='/tse', cli_args=[
        '--ros-args', '--params-file', str(CONFIG / 'plc_bridge.yaml'),
        '-p', f'url:={shared_plc.url}', '-p', 'write_on_command:=false',
        '-p', 'min_command_interval_s:=0.05'])
    feeder = FeederBridgeNode(context=ros.context, namespace='/tse', cli_args=[
        '--ros-args', '--params-file', str(CONFIG / 'feeder_bridge.yaml'),
        '-p', f'port:={srv.settings.port}', '-p', 'write_on_command:=false'])
    try:
        assert not plc.link.settings.write_on_command
        assert plc.link.settings.min_command_interval_s == 0.05
        assert not feeder.link.settings.write_on_command
        assert feeder.link.settings.min_command_interval_s == 0.02
        for node in (plc, feeder):
            d = node.describe_parameter('write_on_command')
            assert d.read_only and 'at once' in d.description, d.description
            d = node.describe_parameter('min_command_interval_s')
            assert d.read_only and 'coalesced' in d.description, d.description
        rng = feeder.describe_parameter('min_command_interval_s').floating_point_range[0]
        assert rng.from_value > 0.0
    finally:
        plc.destroy_node()
        feeder.destroy_node()


def test_realtime_priority_schedules_every_thread_of_the_bridge(ros, shared_plc):
    from tse_bringup.realtime import thread_policies
    from tse_bringup.testing.ros_processes import NodeSubprocess
    proc = NodeSubprocess('tse_drivers.plc_bridge_node', ros.domain_id, namespace='/tse',
                          params={'url': shared_plc.url, 'realtime_priority': 12})
    try:
        ros.wait_until(lambda: ros.node_visible('plc_bridge', '/tse'), 20.0, what='bridge up')
        # the node asks for every thread's priority once its link (I/O thread) started
        ros.wait_until(lambda: 'threads of the process' in proc.output()
                       or 'refused' in proc.output(), 10.0, what='scheduling logged')
        if 'refused' in proc.output():      # no CAP_SYS_NICE here: a warning, normal policy
            assert thread_policies(proc.pid) == {(0, 0)}, proc.output()
        else:
            assert thread_policies(proc.pid) == {(1, 12)}, proc.output()
    finally:
        proc.stop()
    assert 'Traceback' not in proc.output(), proc.output()


def test_plc_bridge_writes_a_command_on_arrival(ros, shared_plc):
    """command_period_s 1 s: a command published 0.3 s after a cycle is in the tag within
    0.25 s (the next cycle is 0.7 s away)."""
    dev = shared_plc
    topic = 'drive/screw_speed/command'
    dev.call(dev.server.set_command(topic, 140.0))
    node = PlcBridgeNode(context=ros.context, namespace='/tse', cli_args=[
        '--ros-args', '--params-file', str(CONFIG / 'plc_bridge.yaml'),
        '-p', f'url:={dev.url}', '-p', 'command_period_s:=1.0'])
    ros.executor.add_node(node)
    try:
        sp = ros.subscribe(Float64, '/tse/drive/screw_speed/setpoint')
        cmd = ros.node.create_publisher(Float64, f'/tse/{topic}', 10)
        ros.wait_until(lambda: node.link.snapshot()['commands'][topic]['output'] == 140.0, 20,
                       'sync')
        ros.wait_until(lambda: cmd.get_subscription_count() > 0, 5, 'command subscriber')
        n = len(sp)
        ros.wait_until(lambda: len(sp) > n, 3, 'a command cycle')
        ros.spin(0.3)
        t0 = time.monotonic()
        cmd.publish(Float64(data=140.5))
        ros.wait_until(lambda: dev.server.read_command(topic) == 140.5, 2, 'written')
        took = time.monotonic() - t0
        assert took < 0.25, took
    finally:
        ros.executor.remove_node(node)
        node.destroy_node()
