"""The virtual_devices node in-process: /clock, applied commands, fault parameters, services."""
from __future__ import annotations

import importlib.resources
from pathlib import Path

import pytest
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from tse_bringup.base_node import ParamFileError
from tse_bringup.graph_description import GraphDescription
from tse_bringup.testing.ros_processes import TestNode, claim_domain_id
from tse_drivers.tag_server import free_tcp_port
from tse_sim.virtual_devices_node import _SPECS, VirtualDevicesNode


@pytest.fixture
def ros():
    with claim_domain_id(80, 89) as lease:
        with TestNode(lease.domain_id) as tn:
            yield tn


def test_node_publishes_clock_and_applied_commands_and_serves_faults(ros):
    port = free_tcp_port()
    node = VirtualDevicesNode(context=ros.context, namespace='/tse', parameter_overrides=[
        Parameter('opcua.port', value=port), Parameter('modbus.tcp_port', value=free_tcp_port()),
        Parameter('real_time_factor', value=2.0), Parameter('mirror_namespace', value='mirror')])
    ros.executor.add_node(node)
    try:
        clock = ros.subscribe(Clock, '/clock')
        speed = ros.subscribe(Float64, '/tse/virtual_devices/applied/screw_speed')
        mirror = ros.subscribe(Float64, '/mirror/feeder/feed_rate')
        ros.wait_until(lambda: len(clock) >= 20 and len(speed) >= 5 and len(mirror) >= 5, 20,
                       '/clock, applied commands and mirror')
        t = [c.clock.sec + 1e-9 * c.clock.nanosec for c in clock]
        steps = [round(b - a, 6) for a, b in zip(t, t[1:])]
        assert set(steps) == {0.1}, 'one tick of 0.1 s sim time per plant step'
        assert speed[-1].data == pytest.approx(139.0)       # held command: 140 - 1 rpm offset
        res = ros.set_parameters('/tse/virtual_devices', {'fault.modbus.mode': 'crc'})
        assert not res[0].successful and 'RTU' in res[0].reason
        res = ros.set_parameters('/tse/virtual_devices', {'fault.opcua.topics': 'die/x'})
        assert not res[0].successful and 'not PLC tags' in res[0].reason
        res = ros.set_parameters('/tse/virtual_devices', {
            'fault.opcua.mode': 'freeze', 'fault.modbus.mode': 'no_response'})
        assert all(r.successful for r in res)
        assert node.devices.plc.fault == 'freeze'
        assert node.devices.feeder.servers[0].fault == 'no_response'
        out = ros.call(Trigger, '/tse/virtual_devices/clear_faults', Trigger.Request())
        assert out.success and node.devices.plc.fault == 'none'
        assert node.devices.feeder.servers[0].fault == 'none'
        out = ros.call(Trigger, '/tse/virtual_devices/opcua/stop', Trigger.Request())
        assert out.success and not node.devices.plc.running
        n = len(clock)
        ros.spin(0.3)
        assert len(clock) > n, 'the plant keeps running without its OPC UA server'
        out = ros.call(Trigger, '/tse/virtual_devices/opcua/start', Trigger.Request())
        assert out.success and node.devices.plc.running
    finally:
        ros.executor.remove_node(node)
        node.destroy_node()


def test_bad_parameters_are_refused(ros):
    with pytest.raises(ParamFileError, match='opcua.users'):
        VirtualDevicesNode(context=ros.context,
                           parameter_overrides=[Parameter('opcua.users', value='nopassword')])
    with pytest.raises(ParamFileError, match='security_modes'):
        VirtualDevicesNode(context=ros.context, parameter_overrides=[
            Parameter('opcua.security_modes', value='None,Encrypt')])
    with pytest.raises(ValueError, match='secured endpoints need'):
        VirtualDevicesNode(context=ros.context, parameter_overrides=[
            Parameter('opcua.security_modes', value='SignAndEncrypt'),
            Parameter('opcua.port', value=free_tcp_port())])


def test_the_virtual_devices_graph_sets_declared_parameters_only():
    cfg = Path(str(importlib.resources.files('tse_drivers') / 'config'))
    g = GraphDescription.load(cfg / 'graph_virtual_devices.yaml')
    vd = next(n for n in g.nodes if n.module == 'tse_sim.virtual_devices_node')
    assert set(vd.parameters) <= {s.name for s in _SPECS}
