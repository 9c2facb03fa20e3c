"""Closed loop through the virtual devices and the bridges, as separate ROS processes.

One graph for the module: ``virtual_devices`` (plant + OPC UA server + Modbus RTU on a socat
pty pair, mirroring the plant's own measurements under ``/tse_direct``), ``plc_bridge``,
``feeder_bridge`` (Modbus RTU over the pty), a stand-in controller (``command_source``) and
the operator station (``hmi``, logged in as a viewer over real HTTP / WebSocket).
The tests run in file order and share the graph: the one before last kills the controller,
the last one kills the virtual devices (OPC UA server, plant, feeder) and starts them again.
"""
from __future__ import annotations

import math
import signal
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from std_msgs.msg import Float64

from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode, claim_domain_id
from tse_drivers.interface import MEASUREMENT_TOPICS
from tse_drivers.registers import load_register_map
from tse_drivers.tag_server import free_tcp_port
from tse_drivers.tag_table import load_tag_table
from tse_hmi.auth import UserStore
from tse_hmi.client import HmiClient, signal_of, wait_for_update
from tse_sim.virtual_serial import PtyPair

VIEWER = ('vi', 'viewer-pass-1')


class Graph:
    """The processes of the module, the test-side node and what it collected."""

    def __init__(self) -> None:
        self.lease = claim_domain_id(80, 89)
        d = self.lease.domain_id
        self.pty = PtyPair()
        self.procs: dict[str, NodeSubprocess] = {}
        self.port = port = free_tcp_port()
        try:
            self.start_devices()
            self.procs['plc'] = NodeSubprocess(
                'tse_drivers.plc_bridge_node', d, namespace='/tse',
                params={'url': f'opc.tcp://127.0.0.1:{port}/tse/plc/'})
            self.procs['feeder'] = NodeSubprocess(
                'tse_drivers.feeder_bridge_node', d, namespace='/tse',
                params={'transport': 'rtu', 'serial_port': self.pty.bridge_end,
                        'baudrate': 38400, 'parity': 'none', 'stopbits': 2, 'timeout_s': 0.05})
            self.procs['ctl'] = NodeSubprocess(
                'tse_drivers.command_source_node', d, namespace='/tse',
                params={'rate_hz': 2.0, 'base': [140.0, 6.0], 'amplitude': [3.0, 0.2],
                        'period_s': 6.0})
            self.hmi_dir = Path(tempfile.mkdtemp(prefix='tse_hmi_bridges_'))
            UserStore(self.hmi_dir / 'users.json').add(*VIEWER, 'viewer')
            self.procs['hmi'] = NodeSubprocess('tse_hmi.hmi_node', d, params={
                'users_file': str(self.hmi_dir / 'users.json'), 'port': 0,
                'port_file': str(self.hmi_dir / 'port'),
                'audit_file': str(self.hmi_dir / 'audit.jsonl'), 'stale_after_s': 1.5})
            self.tn = TestNode(d)
        except Exception:
            self.close()
            raise
        self.bridged = {t: self.tn.subscribe(Float64, f'/tse/{t}') for t in MEASUREMENT_TOPICS}
        self.mirror = {t: self.tn.subscribe(Float64, f'/tse_direct/{t}')
                       for t in MEASUREMENT_TOPICS}
        self.applied = {k: self.tn.subscribe(Float64, f'/tse/virtual_devices/applied/{k}')
                        for k in ('screw_speed', 'feed_rate')}
        self.diags = self.tn.subscribe(DiagnosticArray, '/diagnostics')

    def start_devices(self) -> None:
        self.procs['vd'] = NodeSubprocess(
            'tse_sim.virtual_devices_node', self.lease.domain_id, namespace='/tse',
            params={'opcua.port': self.port, 'modbus.tcp_enabled': False,
                    'modbus.rtu_port': self.pty.device_end, 'modbus.baudrate': 38400,
                    'mirror_namespace': 'tse_direct', 'seed': 5})

    def status(self, node: str, component: str):
        name = f'/tse/{node}: {component}'
        for arr in reversed(self.diags):
            for s in arr.status:
                if s.name == name:
                    return s
        return None

    def value(self, node: str, component: str, key: str, default: str = '0') -> str:
        s = self.status(node, component)
        if s is None:
            return default
        return {kv.key: kv.value for kv in s.values}.get(key, default)

    def hmi_update(self, predicate, timeout_s: float, what: str) -> dict:
        """The first update of ``/tse`` the viewer's page gets that meets ``predicate``."""
        self.tn.wait_until(lambda: (self.hmi_dir / 'port').exists(), 30, 'HMI port file')
        client = HmiClient(f'http://127.0.0.1:{int((self.hmi_dir / "port").read_text())}')
        try:
            assert client.login(*VIEWER) == 200
            assert client.ws_connect('/tse') == 101
            try:
                return wait_for_update(client, lambda u: u['line'] == '/tse' and predicate(u),
                                       timeout_s)
            except TimeoutError:
                raise AssertionError(f'{what}: not on the page within {timeout_s} s') from None
        finally:
            client.close()

    def outputs(self) -> str:
        return '\n'.join(f'--- {k}\n{p.output()[-3000:]}' for k, p in self.procs.items())

    def close(self) -> None:
        for p in self.procs.values():
            p.stop(timeout_s=5.0)
        if hasattr(self, 'tn'):
            self.tn.close()
        self.pty.close()
        self.lease.release()


@pytest.fixture(scope='module')
def graph():
    g = Graph()
    try:
        g.tn.wait_until(lambda: all(len(g.bridged[t]) >= 10 for t in MEASUREMENT_TOPICS),
                        40, 'every topic through the bridges')
        yield g
    except Exception:
        print(g.outputs())
        raise
    finally:
        g.close()


def _tolerances() -> dict[str, float]:
    tol = {}
    for t in load_tag_table().tags:
        if t.data_type in ('Int16', 'UInt16', 'Int32', 'UInt32'):
            tol[t.topic] = 0.5 * abs(t.scale.scale) + 1e-9
        elif t.data_type == 'Float':
            tol[t.topic] = 5e-4            # float32 of values up to ~1000 psi
        else:
            tol[t.topic] = 1e-9
    for f in load_register_map().topic_fields:
        tol[f.topic] = 1e-5                # float32 of a few kg/h
    return tol


def test_bridges_yield_the_direct_simulators_topics(graph):
    types = dict(graph.tn.node.get_topic_names_and_types())
    for t in MEASUREMENT_TOPICS:
        assert types.get(f'/tse/{t}') == ['std_msgs/msg/Float64'], t
    n_b = {t: len(graph.bridged[t]) for t in MEASUREMENT_TOPICS}
    n_m = {t: len(graph.mirror[t]) for t in MEASUREMENT_TOPICS}
    graph.tn.spin(1.5)
    tol = _tolerances()
    for t in MEASUREMENT_TOPICS:
        mirror = np.array([m.data for m in graph.mirror[t]])
        bridged = [m.data for m in graph.bridged[t][n_b[t]:]]
        for v in bridged:
            assert np.min(np.abs(mirror - v)) <= tol[t], f'{t}: {v} not in the plant stream'
        got, sent = len(graph.bridged[t]) - n_b[t], len(graph.mirror[t]) - n_m[t]
        assert sent >= 12 and got >= 0.8 * sent, f'{t}: bridged {got} of {sent} samples'


def _diag(update: dict, name: str) -> dict:
    return next((d for d in update['diagnostics'] if d['name'] == name), {})


def _bridges_connected(u: dict) -> bool:
    return all(_diag(u, f'/tse/{b}: connection').get('message') == 'connected'
               for b in ('plc_bridge', 'feeder_bridge'))


SHOWN = ('die/melt_pressure', 'barrel/zone1/temperature', 'drive/torque', 'feeder/feed_rate')


def test_the_operator_station_shows_the_bridges_data_and_their_connection_state(graph):
    """Issue 11: on the bridged line the page shows what the bridges publish, which carries
    the PLC's encoding (float32, Int16 in 0.1 °C), not the plant's own float64 values (the
    mirror under /tse_direct), and the bridges' connection diagnostics."""
    u = graph.hmi_update(lambda u: _bridges_connected(u) and all(
        signal_of(u, t)['quality'] == 'fresh' for t in SHOWN), 30,
        'both bridges connected and their values fresh')
    assert _diag(u, '/tse/plc_bridge: connection')['level'] == 'OK'
    graph.tn.spin(0.5)                     # collect what the bridges published meanwhile
    shown = {t: signal_of(u, t)['value'] for t in SHOWN}
    for t, v in shown.items():
        assert min(abs(m.data - v) for m in graph.bridged[t]) <= 1e-9, f'{t}: {v} not bridged'
    assert float(np.float32(shown['die/melt_pressure'])) == shown['die/melt_pressure']
    assert abs(shown['barrel/zone1/temperature'] * 10 - round(
        shown['barrel/zone1/temperature'] * 10)) < 1e-6
    mirror = np.array([m.data for m in graph.mirror['die/melt_pressure']])
    assert np.min(np.abs(mirror - shown['die/melt_pressure'])) > 0.0, \
        'the float32 value of the PLC tag differs from the plant float64 value'


def test_nan_and_out_of_range_plc_values_never_reach_a_topic(graph):
    topic = 'die/melt_pressure'
    # 10 samples each; the Int16 zone cannot hold NaN and gets out-of-range values instead.
    for mode, counter, n in (('nan', 'dropped_nan', 9), ('out_of_range', 'dropped_out_of_range',
                                                         27)):
        res = graph.tn.set_parameters('/tse/virtual_devices', {
            'fault.opcua.mode': mode, 'fault.opcua.topics': f'{topic},barrel/zone1/temperature',
            'fault.opcua.count': 10})
        assert res[0].successful, res[0].reason
        graph.tn.wait_until(lambda: int(graph.value('plc_bridge', 'errors', counter)) >= n, 6,
                            f'{counter} in the diagnostics')
    values = [m.data for m in graph.bridged[topic]] + [
        m.data for m in graph.bridged['barrel/zone1/temperature']]
    assert all(math.isfinite(v) for v in values)
    assert max(m.data for m in graph.bridged[topic]) < 5000.0
    assert max(m.data for m in graph.bridged['barrel/zone1/temperature']) < 400.0


def test_modbus_rtu_faults_are_retried_counted_and_reported(graph):
    n0 = len(graph.bridged['feeder/feed_rate'])
    failed0 = graph.value('feeder_bridge', 'errors', 'failed_transactions')  # from start-up
    transport_errors = ('exception_4', 'crc_errors', 'timeouts')

    def errors_now() -> int:
        return sum(int(graph.value('feeder_bridge', 'errors', c) or 0) for c in transport_errors)

    errors0 = errors_now()
    for mode, counter in (('exception', 'exception_4'), ('crc', 'crc_errors'),
                          ('no_response', 'timeouts'), ('nan', 'dropped_nan')):
        res = graph.tn.set_parameters('/tse/virtual_devices', {
            'fault.modbus.mode': mode, 'fault.modbus.count': 2})
        assert res[0].successful, res[0].reason
        graph.tn.wait_until(lambda: int(graph.value('feeder_bridge', 'errors', counter)) >= 2,
                            6, f'{counter} in the diagnostics')
    # Two faults in a row are cured by the second retry: a transaction can only have failed if
    # the loaded machine added a real timeout of its own (each failure needs one beyond the 6).
    failed = int(graph.value('feeder_bridge', 'errors', 'failed_transactions')) - int(failed0)
    unplanned = errors_now() - errors0 - 3 * 2
    assert failed <= max(unplanned, 0), (failed, unplanned)
    feed = [m.data for m in graph.bridged['feeder/feed_rate']]
    assert len(feed) > n0 + 10 and all(math.isfinite(v) for v in feed)
    assert graph.status('feeder_bridge', 'connection').message == 'connected'


def test_killing_the_controller_trips_the_watchdogs_without_a_step(graph):
    speed, feed = graph.applied['screw_speed'], graph.applied['feed_rate']
    graph.tn.wait_until(lambda: graph.status('plc_bridge', 'command drive/screw_speed/command')
                        is not None and graph.status('plc_bridge',
                        'command drive/screw_speed/command').message == 'remote_active', 5,
                        'controller in charge')
    n0 = len(speed)
    graph.procs['ctl'].signal(signal.SIGKILL)
    t_kill = time.monotonic()
    graph.tn.wait_until(lambda: 'watchdog' in graph.status(
        'plc_bridge', 'command drive/screw_speed/command').message and 'watchdog' in
        graph.status('feeder_bridge', 'command feeder/feed_rate/command').message, 8,
        'both watchdogs')
    assert time.monotonic() - t_kill > 2.5, 'the watchdog waits its 3 s timeout'
    assert graph.status('plc_bridge', 'command drive/screw_speed/command').level == b'\x02'
    graph.tn.spin(0.5)
    n_held = len(speed)
    graph.tn.spin(0.8)
    s = np.array([m.data for m in speed[n0 - 50:]])
    f = np.array([m.data for m in feed[n0 - 50:]])
    # Plant step 0.1 s; the guard writes every 0.1 s at <= 10 rpm/s and 0.5 kg/h/s (one write
    # integrates at most 0.2 s), so a plant step sees two writes' worth, a little more when
    # the loaded machine delays a step; an actuator step (e.g. 140 -> 100 rpm) is far above.
    assert np.abs(np.diff(s)).max() <= 10.0 * 0.4 + 1e-6
    assert np.abs(np.diff(f)).max() <= 0.5 * 0.4 + 1e-6
    held_s = np.array([m.data for m in speed[n_held:]])
    held_f = np.array([m.data for m in feed[n_held:]])
    assert len(held_s) >= 5 and np.ptp(held_s) == 0.0 and np.ptp(held_f) == 0.0
    assert 137.0 - 1e-6 <= held_s[0] <= 143.0 + 1e-6
    for name in ('vd', 'plc', 'feeder'):
        assert graph.procs[name].popen.poll() is None, f'{name} died'


def _listening(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(('127.0.0.1', port)) == 0


def test_kill_and_restart_of_the_opcua_server_mid_run(graph):
    topic = graph.bridged['die/melt_temperature']
    graph.procs['vd'].signal(signal.SIGKILL)             # server, plant and feeder gone
    graph.procs['vd'].wait(5.0)
    graph.tn.wait_until(lambda: graph.status('plc_bridge', 'connection').level == b'\x02', 5,
                        'outage in the diagnostics')
    assert 'not connected' in graph.status('plc_bridge', 'connection').message
    u = graph.hmi_update(lambda u: _diag(u, '/tse/plc_bridge: connection').get('level') ==
                         'ERROR' and signal_of(u, 'die/melt_temperature')['quality'] == 'stale',
                         10, 'the outage and the stale melt temperature')
    assert 'not connected' in _diag(u, '/tse/plc_bridge: connection')['message']
    assert any(a['key'] == '/tse/plc_bridge: connection' and a['state'].startswith('unack')
               for a in u['alarms']), u['alarms']
    n = len(topic)
    graph.start_devices()                               # same port, a new process
    graph.tn.wait_until(lambda: _listening(graph.port), 30, 'server listening again')
    t_up = time.monotonic()
    graph.tn.wait_until(lambda: len(topic) > n + 3, 5, 'data within 5 s of the restart')
    reconnect_s = time.monotonic() - t_up
    assert reconnect_s < 5.0
    graph.tn.wait_until(lambda: graph.value('plc_bridge', 'connection', 'last_outage_s', '-')
                        != '-', 3, 'outage duration reported')
    assert int(graph.value('plc_bridge', 'connection', 'outages')) >= 1
    assert graph.status('plc_bridge', 'connection').message == 'connected'
    graph.tn.wait_until(lambda: graph.status('feeder_bridge', 'connection').message ==
                        'connected' and int(graph.value('feeder_bridge', 'connection',
                                                        'outages')) >= 1, 10,
                        'the feeder bridge is back too')
    for name in ('plc', 'feeder'):
        assert graph.procs[name].popen.poll() is None, f'{name} died'
    graph.hmi_update(lambda u: _bridges_connected(u) and signal_of(
        u, 'die/melt_temperature')['quality'] == 'fresh', 15, 'connected and fresh again')
    print(f'reconnect after restart: {reconnect_s:.2f} s')
