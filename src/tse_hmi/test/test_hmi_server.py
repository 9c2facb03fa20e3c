"""The HMI node over loopback DDS with a real HTTP / WebSocket client.

The ``line`` fixture (conftest) runs the simulator, the MPC and the HMI as separate processes.
Every write goes through the real server: session cookie, CSRF token, role, validation, then
the MPC's own ``~/enable`` and ``set_parameters`` services.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String

from tse_bringup.middleware import middleware_env
from tse_bringup.testing.ros_processes import NodeSubprocess, claim_domain_id, wait_until
from tse_hmi.audit import AuditLog
from tse_hmi.client import HmiClient, controller_of, signal_of, wait_for_update

SP = 'setpoint.melt_temperature'


@pytest.fixture
def op(ready_line, users):
    c = HmiClient(ready_line.url)
    assert c.login('op', users['op'][0]) == 200
    yield c
    c.close()


def mpc_param(line, name):
    return line.test.get_parameters('/tse/mpc', [name])[0]


def set_mode(client, auto: bool):
    status, body = client.action({'action': 'mode', 'line': '/tse', 'controller': 'mpc',
                                  'auto': auto})
    return status, body


def _self_signed(tmp_path):
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, 'tse-hmi-test')])
    now = datetime.datetime.now(datetime.timezone.utc)
    cert = (x509.CertificateBuilder().subject_name(name).issuer_name(name)
            .public_key(key.public_key()).serial_number(x509.random_serial_number())
            .not_valid_before(now - datetime.timedelta(minutes=5))
            .not_valid_after(now + datetime.timedelta(days=1))
            .add_extension(x509.SubjectAlternativeName(
                [x509.IPAddress(ipaddress.ip_address('127.0.0.1'))]), critical=False)
            .sign(key, hashes.SHA256()))
    cert_path, key_path = tmp_path / 'cert.pem', tmp_path / 'key.pem'
    cert_path.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    key_path.write_bytes(key.private_bytes(serialization.Encoding.PEM,
                                           serialization.PrivateFormat.PKCS8,
                                           serialization.NoEncryption()))
    return cert_path, key_path


def test_start_refusals_and_tls(tmp_path, users_file, users):
    """No users file: exit 2 with the reason. With TLS the station answers over HTTPS and
    its session cookie is Secure; ``tse hmi`` starts the same station.
    """
    import ssl
    cert, key = _self_signed(tmp_path)
    with claim_domain_id(90, 101) as lease:
        d = lease.domain_id
        none = NodeSubprocess('tse_hmi.hmi_node', d, params={'port': 0})
        tls = NodeSubprocess('tse_hmi.hmi_node', d, params={
            'port': 0, 'users_file': str(users_file), 'tls_cert': str(cert),
            'tls_key': str(key), 'port_file': str(tmp_path / 'port'),
            'audit_file': str(tmp_path / 'audit.jsonl')})
        cli_port = tmp_path / 'cli_port'
        cli = subprocess.Popen(
            [str(Path(sys.executable).with_name('tse')), 'hmi', '--users-file', str(users_file),
             '--port', '0', '--port-file', str(cli_port), '--audit-file',
             str(tmp_path / 'cli_audit.jsonl')], env=middleware_env(None, domain_id=d),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            start_new_session=True)
        try:
            assert none.wait(30.0) == 2
            assert 'users_file is required' in none.output()
            wait_until(lambda: (tmp_path / 'port').exists() or tls.popen.poll() is not None,
                       30.0, what='TLS station port')
            assert tls.popen.poll() is None, tls.output()
            url = f'https://127.0.0.1:{int((tmp_path / "port").read_text())}'
            c = HmiClient(url)
            ctx = ssl.create_default_context(cafile=str(cert))
            status, body, headers = c._run(_get_tls(c, url + '/api/session', ctx))
            assert status == 401
            status, body, headers = c._run(_post_tls(c, url + '/api/login', ctx, users))
            assert status == 200 and 'Secure' in headers['Set-Cookie']
            c.close()
            # `tse hmi` (tse.commands plugin) serves the same station and stops cleanly
            wait_until(lambda: cli_port.exists() or cli.poll() is not None, 30.0,
                       what='tse hmi port file')
            assert cli.poll() is None, cli.communicate()[0]
            plain = HmiClient(f'http://127.0.0.1:{int(cli_port.read_text())}')
            assert plain.login('vi', users['vi'][0]) == 200
            plain.close()
            os.killpg(cli.pid, signal.SIGINT)
            assert cli.wait(20.0) == 0
        finally:
            tls.stop()
            if cli.poll() is None:
                os.killpg(cli.pid, signal.SIGKILL)
                cli.wait(5.0)


async def _get_tls(c, url, ctx):
    async with c.http.get(url, ssl=ctx) as r:
        return r.status, await r.text(), dict(r.headers)


async def _post_tls(c, url, ctx, users):
    origin = url.rsplit('/api', 1)[0]
    async with c.http.post(url, ssl=ctx, json={'user': 'op', 'password': users['op'][0]},
                           headers={'Origin': origin}) as r:
        return r.status, await r.text(), dict(r.headers)


def test_login_cookie_and_live_overview(ready_line, users):
    c = HmiClient(ready_line.url)
    try:
        assert c.get_json('/api/session')[0] == 401
        assert c.login('op', 'wrong-password') == 401
        assert c.login('op', users['op'][0]) == 200
        cookie = c.last_set_cookie
        assert 'HttpOnly' in cookie and 'SameSite=Strict' in cookie, cookie
        status, body = c.get_json('/api/session')
        assert status == 200 and body['role'] == 'operator'
        assert c.ws_connect('/tse') == 101
        first = wait_for_update(c, lambda u: signal_of(u, 'die/melt_temperature')['quality']
                                == 'fresh')
        tm = signal_of(first, 'die/melt_temperature')
        assert tm['unit'] == 'degC' and 150 < tm['value'] < 300 and tm['age'] < 1.5
        assert signal_of(first, 'drive/torque')['unit'] == 'N·m'
        topics = {s['topic'] for s in first['signals']}
        assert {'barrel/zone5/temperature', 'die/melt_pressure/filtered',
                'feeder/feed_rate/setpoint', 'drive/screw_speed/command'} <= topics
        # live at about 10 Hz: the next updates carry newer sim time
        t0, n, start = first['t'], 0, time.monotonic()
        while n < 10:
            u = c.ws_recv()
            n += 1
        assert u['t'] > t0
        assert 0.5 < (time.monotonic() - start) < 3.0
        names = {d['name'] for d in u['diagnostics']}
        assert '/tse/mpc' in names and '/tse/extruder_sim' in names
        assert '/tse' in c.get_json('/api/lines')[1]['lines']
        # the page and its vendored uPlot come from the node, with a strict CSP
        status, html, headers = c.request('GET', '/', origin=None)
        assert status == 200 and "default-src 'self'" in headers['Content-Security-Policy']
        assert 'http://' not in html and 'https://' not in html
        status, js, _ = c.request('GET', '/static/vendor/uplot/uPlot.iife.min.js', origin=None)
        assert status == 200 and 'uPlot (v1.6.32)' in js
    finally:
        c.close()


def test_websocket_origin_and_login_required(ready_line, users):
    anon = HmiClient(ready_line.url)
    assert anon.ws_connect('/tse') == 401
    anon.close()
    c = HmiClient(ready_line.url)
    assert c.login('vi', users['vi'][0]) == 200
    assert c.ws_connect('/tse', origin='http://evil.example') == 403
    assert c.ws_connect('/tse', origin=None) == 403
    assert c.ws_connect('/tse') == 101
    c.close()


def test_manual_auto_and_back(op, ready_line):
    status, body = set_mode(op, True)
    assert status == 200 and body['ok'], body
    assert 'AUTO' in body['message']
    assert op.ws_connect('/tse') == 101
    u = wait_for_update(op, lambda u: controller_of(u)['mode'] == 'auto')
    assert controller_of(u)['last_answer'].startswith('accepted')
    status, body = set_mode(op, False)
    assert status == 200 and body['message'] == 'MANUAL'
    wait_for_update(op, lambda u: controller_of(u)['mode'] == 'manual')


def test_setpoint_read_back_and_rejection_reason(op, ready_line):
    status, body = op.action({'action': 'setpoint', 'line': '/tse', 'controller': 'mpc',
                              'name': SP, 'value': 212.5})
    assert status == 200 and body['ok'], body
    assert mpc_param(ready_line, SP) == 212.5
    status, body = op.action({'action': 'setpoint', 'line': '/tse', 'controller': 'mpc',
                              'name': SP, 'value': 400.0})
    assert status == 409 and not body['ok']
    assert 'mpc refused' in body['message'] and 'out of range' in body['message']
    assert 'Max: 350.0' in body['message']
    assert mpc_param(ready_line, SP) == 212.5
    op.action({'action': 'setpoint', 'line': '/tse', 'controller': 'mpc', 'name': SP,
               'value': 211.0})


def test_viewer_write_refused_and_nothing_changes(ready_line, users):
    before = mpc_param(ready_line, SP)
    c = HmiClient(ready_line.url)
    assert c.login('vi', users['vi'][0]) == 200
    status, body = c.action({'action': 'setpoint', 'line': '/tse', 'controller': 'mpc',
                             'name': SP, 'value': before + 1.0})
    assert status == 403 and 'viewer' in body['message']
    status, _ = c.action({'action': 'mode', 'line': '/tse', 'controller': 'mpc',
                          'auto': True})
    assert status == 403
    c.close()
    assert mpc_param(ready_line, SP) == before


def test_engineer_only_tuning(op, ready_line, users):
    status, body = op.action({'action': 'tune', 'line': '/tse', 'controller': 'mpc',
                              'name': 'weights.melt_temperature', 'value': 4.0})
    assert status == 403
    eng = HmiClient(ready_line.url)
    assert eng.login('eng', users['eng'][0]) == 200
    status, body = eng.action({'action': 'tune', 'line': '/tse', 'controller': 'mpc',
                               'name': 'weights.melt_temperature', 'value': 4.0})
    assert status == 200, body
    assert mpc_param(ready_line, 'weights.melt_temperature') == 4.0
    eng.action({'action': 'tune', 'line': '/tse', 'controller': 'mpc',
                'name': 'weights.melt_temperature', 'value': 3.0})
    eng.close()


def test_csrf_and_origin_required_on_writes(op, ready_line):
    before = mpc_param(ready_line, SP)
    payload = {'action': 'setpoint', 'line': '/tse', 'controller': 'mpc', 'name': SP,
               'value': before + 1.0}
    status, body = op.action(payload, csrf=False)
    assert status == 403 and 'CSRF' in body['message']
    status, body = op.action(payload, csrf='forged-token')
    assert status == 403
    status, body, _ = op.request('POST', '/api/action', data=json.dumps(payload),
                                 headers={'X-CSRF-Token': op.csrf,
                                          'Content-Type': 'application/json'},
                                 origin='http://evil.example')
    assert status == 403 and 'cross-origin' in body['message']
    assert mpc_param(ready_line, SP) == before


@pytest.mark.parametrize('raw, status, text', [
    ('{"action": "setpoint", "line": "/tse"', 400, 'malformed JSON'),
    ('[1, 2]', 400, 'JSON object'),
    ('{"action": "launch"}', 400, 'unknown action'),
    ('{"action": "manual", "line": "/tse", "topic": "drive/torque", "value": 1}', 404,
     'unknown topic'),
    ('{"action": "setpoint", "line": "/tse", "controller": "mpc", "name": "ts_s", '
     '"value": 2}', 404, 'unknown parameter'),
    ('{"action": "setpoint", "line": "/tse", "controller": "mpc", "name": '
     '"setpoint.melt_temperature", "value": 1e300}', 400, 'sane range'),
    ('{"action": "setpoint", "line": "/tse", "controller": "mpc", "name": '
     '"setpoint.melt_temperature", "value": NaN}', 400, 'NaN'),
    ('{"action": "setpoint", "line": "/tse", "controller": "mpc", "name": '
     '"setpoint.melt_temperature", "value": "212"}', 400, 'must be a number'),
    ('{"action": "setpoint", "line": "/nowhere", "controller": "mpc", "name": '
     '"setpoint.melt_temperature", "value": 212}', 404, 'unknown line'),
    ('{"action": "setpoint", "line": "/tse", "controller": "nmpc_controller", "name": '
     '"setpoint.melt_temperature", "value": 212}', 404, 'not running'),
    ('{"action": "mode", "line": "/tse", "controller": "mpc", "auto": true, "x": 1}', 400,
     'unknown field'),
])
def test_bad_input_is_refused_with_a_reason(op, ready_line, raw, status, text):
    before = mpc_param(ready_line, SP)
    got, body = op.action(raw=raw)
    assert got == status, body
    assert text in body['message'], body
    assert mpc_param(ready_line, SP) == before


def test_manual_values_only_in_manual_and_inside_bounds(op, ready_line):
    commands = ready_line.test.subscribe(Float64, '/tse/drive/screw_speed/command')
    set_mode(op, False)
    status, body = op.action({'action': 'manual', 'line': '/tse',
                              'topic': 'drive/screw_speed/command', 'value': 200.0})
    assert status == 409 and 'outside the controller\'s bounds [110, 170]' in body['message']
    status, body = op.action({'action': 'manual', 'line': '/tse',
                              'topic': 'drive/screw_speed/command', 'value': 141.5})
    assert status == 200, body
    ready_line.test.wait_until(lambda: any(m.data == 141.5 for m in commands), 10.0,
                               'manual command on the topic')
    assert not any(m.data == 200.0 for m in commands)
    status, body = set_mode(op, True)
    assert status == 200, body
    assert op.ws_connect('/tse') == 101
    wait_for_update(op, lambda u: controller_of(u)['mode'] == 'auto')
    status, body = op.action({'action': 'manual', 'line': '/tse',
                              'topic': 'drive/screw_speed/command', 'value': 140.0})
    assert status == 409 and 'only in MANUAL' in body['message']
    set_mode(op, False)
    op.action({'action': 'manual', 'line': '/tse', 'topic': 'drive/screw_speed/command',
               'value': 140.0})


def test_writes_are_rate_limited(ready_line, users):
    c = HmiClient(ready_line.url)
    assert c.login('op2', users['op2'][0]) == 200
    # twice the burst, as fast as the client goes: the refill during the loop
    # (writes_per_s per wall second) cannot make up the rest
    rate, burst = ready_line.test.get_parameters('/hmi', ['writes_per_s', 'write_burst'])
    n = int(2 * burst)
    t0 = time.monotonic()
    codes = [c.action({'action': 'ack', 'key': 'no such alarm'})[0] for _ in range(n)]
    took = time.monotonic() - t0
    c.close()
    assert took * rate < burst, f'{n} writes took {took:.1f} s: too slow to test'
    assert 429 in codes and codes[0] == 409, codes


def test_every_write_is_audited_to_file_and_events(op, ready_line):
    events = ready_line.test.subscribe(String, '/tse/events')
    op.action({'action': 'setpoint', 'line': '/tse', 'controller': 'mpc', 'name': SP,
               'value': 400.0})
    ready_line.test.wait_until(lambda: any('operator_action' in m.data for m in events), 10.0,
                               'audit record on events')
    rec = next(json.loads(m.data) for m in events if 'operator_action' in m.data)
    assert rec['user'] == 'op' and rec['target'] == 'mpc/' + SP
    assert rec['accepted'] is False and 'out of range' in rec['reason']
    assert rec['new'] == 400.0 and rec['old'] == 211.0
    records = AuditLog.read(ready_line.audit)
    assert any(r['action'] == 'setpoint' and r['accepted'] and r['new'] == 212.5
               for r in records)
    assert any(r['action'] == 'setpoint' and r['role'] == 'viewer' and not r['accepted']
               for r in records)
    assert any(r['action'] == 'login' and not r['accepted'] for r in records)


def test_simulator_timing_reports_are_counted_not_listed(op, ready_line):
    """Records of category timing (the simulator's pacing_stall / late_command) are counted
    per kind with the last one's detail; the event list keeps what an operator acts on, even
    after more timing records than the list holds. Kinds of this test's own (the line's
    simulator reports real stalls under load, and these must not be counted into them)."""
    test = ready_line.test
    tag = uuid.uuid4().hex[:8]
    stall, late = f'test_stall_{tag}', f'test_late_{tag}'
    pub = test.node.create_publisher(String, '/tse/events', 100)
    try:
        test.wait_until(lambda: any(i.node_name == 'hmi' for i in
                                    test.node.get_subscriptions_info_by_topic('/tse/events')),
                        10.0, 'the HMI reading /tse/events')
        test.wait_until(lambda: pub.get_subscription_count() >= 1, 10.0, 'matched')
        fault = {'time_s': 12.5, 'kind': f'drive_fault_{tag}', 'detail': {'mode': 'trip'}}
        pub.publish(String(data=json.dumps(fault)))
        for i in range(60):
            kind = stall if i % 6 else late
            pub.publish(String(data=json.dumps({'time_s': 13.0 + i, 'kind': kind,
                                                'detail': {'i': i}, 'category': 'timing'})))
            time.sleep(0.005)
        assert op.ws_connect('/tse') == 101
        seen: list = []

        def counted(u):
            t = {e['kind']: e for e in u.get('timing_events', [])}
            seen[:] = [{k: t[k].get('count') for k in (stall, late) if k in t}]
            return t.get(stall, {}).get('count') == 50 and t.get(late, {}).get('count') == 10
        try:
            u = wait_for_update(op, counted, 20.0)
        except TimeoutError:
            raise AssertionError(f'counts last pushed: {seen}') from None
        timing = {e['kind']: e for e in u['timing_events']}
        assert timing[stall]['last_time_s'] == 72.0
        assert timing[stall]['last_detail'] == {'i': 59}
        assert timing[late]['last_detail'] == {'i': 54}
        assert not [e for e in u['events'] if e.get('category') == 'timing']
        assert [e for e in u['events'] if e.get('kind') == fault['kind']] == [
            {**fault, '_received': pytest.approx(time.time(), abs=60.0)}]
    finally:
        test.node.destroy_publisher(pub)


def test_second_line_and_stale_line(op, ready_line):
    pub = ready_line.test.node.create_publisher(Float64, '/line2/tse/die/melt_temperature', 10)
    deadline = time.monotonic() + 20.0
    while '/line2/tse' not in op.get_json('/api/lines')[1]['lines']:
        pub.publish(Float64(data=211.0))
        ready_line.test.spin(0.1)
        assert time.monotonic() < deadline, 'second line not discovered'
    weights = ready_line.test.node.create_publisher(Float64MultiArray,
                                                    '/line2/tse/scheduler/weights', 10)
    msg = Float64MultiArray(data=[0.25, 0.75, 0.0])
    msg.layout.dim = [MultiArrayDimension(label='regime1,regime2,regime3', size=3, stride=3)]
    assert op.ws_connect('/line2/tse') == 101

    def with_weights(u):
        pub.publish(Float64(data=211.0))
        weights.publish(msg)
        return u['line'] == '/line2/tse' and u['weights']['values'] == [0.25, 0.75, 0.0]
    u = wait_for_update(op, with_weights)
    assert u['weights']['labels'] == ['regime1', 'regime2', 'regime3']
    assert u['frame']['values']['h.1'] == 0.75
    assert '/tse' in u['lines'] and '/line2/tse' in u['lines']
    pub.publish(Float64(data=float('nan')))
    ready_line.test.spin(0.2)
    u = wait_for_update(op, lambda u: signal_of(u, 'die/melt_temperature')['quality'] == 'nan')
    # silence: the line goes stale and refuses plant writes
    u = wait_for_update(op, lambda u: signal_of(u, 'die/melt_temperature')['quality']
                        == 'stale', 10.0)
    status, body = op.action({'action': 'manual', 'line': '/line2/tse',
                              'topic': 'drive/screw_speed/command', 'value': 140.0})
    assert status == 409 and 'is stale' in body['message'] and 'nothing sent' in body['message']
    key = '/line2/tse: signal die/melt_temperature'
    u = wait_for_update(op, lambda u: any(a['key'] == key for a in u['alarms']))
    alarm = next(a for a in u['alarms'] if a['key'] == key)
    assert alarm['state'] == 'unack_active' and alarm['severity'] == 'ERROR'
    status, body = op.action({'action': 'ack', 'key': key})
    assert status == 200 and 'unack_active -> ack_active' in body['message'], body
    u = wait_for_update(op, lambda u: any(a['key'] == key and a['state'] == 'ack_active'
                                          and a['acked_by'] == 'op' for a in u['alarms']))
    status, body = op.action({'action': 'ack', 'key': 'no such alarm'})
    assert status == 409 and 'unknown alarm' in body['message']
    ready_line.test.node.destroy_publisher(pub)
    ready_line.test.node.destroy_publisher(weights)


def test_history_and_csv(op, ready_line):
    status, body = op.get_json('/api/history?line=/tse&span=30&period=1')
    assert status == 200 and len(body['t']) >= 3
    dt = [b - a for a, b in zip(body['t'], body['t'][1:])]
    assert min(dt) >= 0.99
    assert any(v is not None and math.isfinite(v)
               for v in body['series']['die/melt_temperature'])
    status, text, headers = op.request('GET', '/api/trend.csv?line=/tse&span=30', origin=None)
    assert status == 200 and headers['Content-Type'].startswith('text/csv')
    header = text.splitlines()[0].split(',')
    assert header[0] == 'time_s' and 'die/melt_temperature' in header
    assert op.get_json('/api/history?line=/tse&span=nan')[0] == 400
    # a zoomed chart's range: only its rows
    times = [float(r.split(',')[0]) for r in text.splitlines()[1:]]
    t0, t1 = times[len(times) // 4], times[len(times) // 2]
    status, zoomed, _ = op.request(
        'GET', f'/api/trend.csv?line=/tse&span=30&from={t0}&to={t1}', origin=None)
    rows = [float(r.split(',')[0]) for r in zoomed.splitlines()[1:]]
    assert status == 200 and rows and t0 - 1e-3 <= min(rows) and max(rows) <= t1 + 1e-3
    assert len(rows) < len(times)
    for query in ('&from=5', '&from=a&to=3', '&from=3&to=2', '&from=nan&to=2'):
        status, text, _ = op.request('GET', '/api/trend.csv?line=/tse&span=30' + query,
                                     origin=None)
        assert status == 400 and 'from' in text, (query, text)


def test_excitation_progress_sequence_and_abort(op, ready_line, tmp_path):
    from tse_ident import excitation_design as xd
    seq = xd.steps([141.0, 139.0], 100.0, unit='rpm', channel='drive/screw_speed/command')
    path = tmp_path / 'seq.json'
    path.write_text(seq.to_json())
    ns = '/line3/tse'
    tm = ready_line.test.node.create_publisher(Float64, ns + '/die/melt_temperature', 10)
    # the drive of line 3: the excitation starts only once its command topic has a receiver
    drive = ready_line.test.node.create_subscription(
        Float64, ns + '/drive/screw_speed/command', lambda _m: None, 10)
    exc = NodeSubprocess('tse_ident.excitation_node', ready_line.domain, namespace=ns,
                         params={'sequence_files': [str(path)], 'period_s': 0.1})
    rec = None
    try:
        deadline = time.monotonic() + 30.0
        while ns not in op.get_json('/api/lines')[1]['lines']:
            tm.publish(Float64(data=211.0))
            ready_line.test.spin(0.1)
            assert time.monotonic() < deadline, 'line3 not discovered'
        assert op.ws_connect(ns) == 101

        def playing(u):
            tm.publish(Float64(data=211.0))
            e = u['excitation']
            return u['line'] == ns and e.get('progress', 0) > 0 and isinstance(
                e.get('metadata'), dict) and e['metadata'].get('state') == 'playing'
        u = wait_for_update(op, playing, 30.0)
        assert 0 < u['excitation']['progress'] < 1
        assert 'channels' in u['excitation']['metadata']
        status, body = op.action({'action': 'abort_excitation', 'line': ns})
        assert status == 200 and 'nominal' in body['message'], body
        assert exc.wait(30.0) == 3
        status, body = op.action({'action': 'record', 'line': ns, 'start': True})
        assert status == 409 and 'no ~/start service' in body['message']
        rec = NodeSubprocess('tse_bringup.recorder_node', ready_line.domain, namespace=ns,
                             params={'autostart': False, 'output_dir': str(tmp_path / 'bags')})
        ready_line.test.wait_until(
            lambda: ready_line.test.node.count_services(ns + '/recorder/start') > 0, 30.0,
            what='recorder start service')
        status, body = op.action({'action': 'record', 'line': ns, 'start': True})
        assert status == 200 and body['message'].startswith('recording to '), (
            body, rec.output()[-3000:])
        status, body = op.action({'action': 'record', 'line': ns, 'start': True})
        assert status == 409 and 'already recording' in body['message'], body
        status, body = op.action({'action': 'record', 'line': ns, 'start': False})
        assert status == 200 and body['message'].startswith('closed bag '), body
        assert len(list((tmp_path / 'bags').iterdir())) == 1
    finally:
        exc.stop()
        if rec is not None:
            rec.stop()
        ready_line.test.node.destroy_subscription(drive)
        ready_line.test.node.destroy_publisher(tm)


def test_a_lost_recorder_reply_is_sent_once_more_and_read_as_the_state_reached(op, ready_line):
    """A recorder whose first ``~/start`` reply never comes (a real DDS server that keeps it).

    The HMI sends the start again after half its ``service_timeout_s`` (5 s); the second
    reply, "already recording to ...", tells it the first start took effect.
    """
    import threading

    import rclpy
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.task import Future
    from std_srvs.srv import Trigger
    ns = '/line4/tse'
    requests: list[float] = []

    async def start(_req, res):
        requests.append(time.monotonic())
        if len(requests) == 1:
            await Future()           # never done: this request is never answered
        res.success, res.message = False, 'already recording to /bags/line4_a'
        return res

    fake = rclpy.create_node('recorder', namespace=ns, context=ready_line.test.node.context)
    # reentrant: the kept first request must not hold the group against the second
    fake.create_service(Trigger, '~/start', start, callback_group=ReentrantCallbackGroup())
    tm = fake.create_publisher(Float64, ns + '/die/melt_temperature', 10)
    executor = SingleThreadedExecutor(context=fake.context)
    executor.add_node(fake)
    spinning = threading.Event()
    spinning.set()

    def spin():
        while spinning.is_set():
            tm.publish(Float64(data=211.0))
            executor.spin_once(timeout_sec=0.05)
    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    try:
        wait_until(lambda: ns in op.get_json('/api/lines')[1]['lines'], 30.0,
                   what='line4 discovered')
        t0 = time.monotonic()
        status, body = op.action({'action': 'record', 'line': ns, 'start': True})
        took = time.monotonic() - t0
        assert status == 200, (body, requests)
        assert body['message'].startswith('recording to /bags/line4_a ')
        assert 'first reply was lost' in body['message']
        assert len(requests) == 2 and 2.0 < requests[1] - requests[0] < 4.0, requests
        assert took < 5.5, took
    finally:
        spinning.clear()
        thread.join(5.0)
        executor.shutdown()
        fake.destroy_node()


def test_a_line_with_its_own_clock_is_stamped_with_it_on_sim_time(op, ready_line):
    """The station on sim time follows /clock; a line started with its own clock
    (``tse up --private-clock``: ``<ns>/clock``) gets its frames on that clock, not on
    another line's sim time."""
    from rosgraph_msgs.msg import Clock

    ns = '/line5/tse'
    node = ready_line.test.node
    clock = node.create_publisher(Clock, ns + '/clock', 10)
    tm = node.create_publisher(Float64, ns + '/die/melt_temperature', 10)
    t_line = [50000.0]

    def tick() -> None:
        t_line[0] += 0.1
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = int(t_line[0]), int((t_line[0] % 1.0) * 1e9)
        clock.publish(msg)
        tm.publish(Float64(data=211.0))
        ready_line.test.spin(0.05)
    try:
        deadline = time.monotonic() + 30.0
        while ns not in op.get_json('/api/lines')[1]['lines']:
            tick()
            assert time.monotonic() < deadline, 'line5 not discovered'
        assert op.ws_connect(ns) == 101
        u = None
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:
            tick()
            u = op.ws_recv(5.0)
            if u['line'] == ns and abs(u['t'] - t_line[0]) < 2.0:
                break
        assert u is not None and u['line'] == ns and abs(u['t'] - t_line[0]) < 2.0, (
            u and u['t'], t_line[0])
        # and it moves with that clock: 10 s of the line's time later
        t0 = u['t']
        for _ in range(100):
            t_line[0] += 0.1
        tick()
        u = wait_for_update(op, lambda m: m['line'] == ns and m['t'] > t0 + 9.0, 10.0)
        assert u['t'] <= t_line[0] + 1e-6
        status, hist = op.get_json(f'/api/history?line={ns}&span=3600')
        assert status == 200 and min(hist['t']) >= 50000.0, hist['t'][:3]
    finally:
        node.destroy_publisher(clock)
        node.destroy_publisher(tm)


# -- the melt-index controller (docs/quality.md) ----------------------------------------------
QC = 'quality_controller'
MI_SP = 'setpoint.melt_index'


def qc_param(line, name):
    return line.test.get_parameters('/tse/' + QC, [name])[0]


def qc_action(client, **fields):
    return client.action({'line': '/tse', **fields})


def test_quality_controller_on_the_line_and_its_signals(op, quality_line):
    assert op.ws_connect('/tse') == 101
    u = wait_for_update(op, lambda u: controller_of(u, QC)['status'] != ''
                        and signal_of(u, 'quality/melt_index/setpoint')['quality'] == 'fresh')
    qc = controller_of(u, QC)
    assert qc['kind'] == 'quality' and controller_of(u)['kind'] == 'melt'
    assert qc['params']['blend.rate_per_s'] == 0.02 and qc['params']['blend.max'] == 1.0
    assert qc['params']['grade_change.planned'] is True
    assert u['active_controller'] == 'mpc'      # the MI loop does not take the T_m/P_m trends
    blend = signal_of(u, 'feeder/blend')
    assert 0.0 <= blend['value'] <= 1.0 and blend['unit'] == ''
    assert signal_of(u, 'quality/melt_index/setpoint')['unit'] == 'g/10 min'
    assert signal_of(u, 'quality/true_melt_index')['quality'] in ('fresh', 'stale')
    assert u['frame']['values']['blend.max'] == 1.0
    assert u['frame']['values']['quality/melt_index/setpoint'] == pytest.approx(
        qc['params'][MI_SP])


def test_quality_setpoint_read_back_unreachable_and_viewer(op, quality_line, users):
    status, body = qc_action(op, action='setpoint', controller=QC, name=MI_SP, value=3.21)
    assert status == 200 and body['ok'], body
    assert qc_param(quality_line, MI_SP) == 3.21
    status, body = qc_action(op, action='setpoint', controller=QC, name=MI_SP, value=8.0)
    assert status == 409 and body['message'].startswith(f'{QC} refused: '), body
    assert 'setpoint.melt_index' in body['message'] and '4.9' in body['message'], body
    assert qc_param(quality_line, MI_SP) == 3.21
    vi = HmiClient(quality_line.url)
    assert vi.login('vi', users['vi'][0]) == 200
    for fields in ({'action': 'setpoint', 'controller': QC, 'name': MI_SP, 'value': 2.5},
                   {'action': 'mode', 'controller': QC, 'auto': True},
                   {'action': 'manual', 'topic': 'feeder/blend/command', 'value': 0.4}):
        status, body = qc_action(vi, **fields)
        assert status == 403 and 'viewer' in body['message'], body
    vi.close()
    assert qc_param(quality_line, MI_SP) == 3.21
    records = AuditLog.read(quality_line.audit)
    target = f'{QC}/{MI_SP}'
    assert any(r['target'] == target and r['accepted'] and r['new'] == 3.21 for r in records)
    assert any(r['target'] == target and not r['accepted'] and r['new'] == 8.0
               and 'refused' in r['reason'] for r in records)
    assert any(r['target'] == target and r['role'] == 'viewer' and not r['accepted']
               for r in records)


def test_quality_mode_refusal_and_manual_blend(op, quality_line, users):
    commands = quality_line.test.subscribe(Float64, '/tse/feeder/blend/command')
    blend = quality_line.test.subscribe(Float64, '/tse/feeder/blend')
    for value, why in (('NaN', 'NaN and infinity are refused'),
                       ('1.5', "outside the actuator's range [0, 1]: nothing sent")):
        status, body = op.action(raw='{"action": "manual", "line": "/tse", "topic": '
                                 f'"feeder/blend/command", "value": {value}}}')
        assert status == 400 and why in body['message'], body
    status, body = qc_action(op, action='manual', topic='feeder/blend/command', value=0.35)
    assert status == 200 and body['ok'], body
    quality_line.test.wait_until(lambda: any(m.data == 0.35 for m in commands), 10.0,
                                 'manual blend on the topic')
    assert all(m.data == 0.35 for m in commands), [m.data for m in commands]
    # the feeders take the blend over in sim time: wait until the measured blend is below the
    # bound set next, or AUTO would (rightly) start from a blend inside it
    quality_line.test.wait_until(lambda: bool(blend) and blend[-1].data < 0.45, 60.0,
                                 'measured blend below 0.45')
    # bounds that exclude the measured blend: the node refuses AUTO with its reason
    eng = HmiClient(quality_line.url)
    assert eng.login('eng', users['eng'][0]) == 200
    status, body = qc_action(eng, action='tune', controller=QC, name='blend.min', value=0.5)
    assert status == 200, body
    try:
        status, body = qc_action(op, action='manual', topic='feeder/blend/command', value=0.4)
        assert status == 409 and "controller's bounds [0.5, 1]" in body['message'], body
        status, body = qc_action(op, action='mode', controller=QC, auto=True)
        assert status == 409 and 'outside the bounds [0.5, 1]' in body['message'], body
        assert op.ws_connect('/tse') == 101
        u = wait_for_update(op, lambda u: controller_of(u, QC)['last_answer'].startswith(
            'refused'))
        assert controller_of(u, QC)['mode'] == 'manual'
    finally:
        qc_action(eng, action='tune', controller=QC, name='blend.min', value=0.0)
        eng.close()
    status, body = qc_action(op, action='mode', controller=QC, auto=True)
    assert status == 200 and 'AUTO from the measured blend' in body['message'], body
    status, body = qc_action(op, action='manual', topic='feeder/blend/command', value=0.31)
    assert status == 409 and 'only in MANUAL' in body['message'], body
    status, body = qc_action(op, action='mode', controller=QC, auto=False)
    assert status == 200 and body['message'] == 'MANUAL', body
    assert not any(m.data in (0.4, 1.5, 0.31) for m in commands)


def test_grade_change_switch_is_an_engineers_boolean_set_on_the_node(op, quality_line, users):
    """grade_change.planned: true / false only, engineer only, through the node's own
    set_parameters (read back from it), every attempt audited."""
    name = 'grade_change.planned'
    assert qc_param(quality_line, name) is True
    status, body = qc_action(op, action='tune', controller=QC, name=name, value=False)
    assert status == 403 and 'operator may not tune' in body['message'], body
    eng = HmiClient(quality_line.url)
    assert eng.login('eng', users['eng'][0]) == 200
    try:
        for bad in (0, 'false', 1.0):
            status, body = qc_action(eng, action='tune', controller=QC, name=name, value=bad)
            assert status == 400 and 'is a switch: value must be true or false' in \
                body['message'], body
        assert qc_param(quality_line, name) is True
        status, body = qc_action(eng, action='tune', controller=QC, name=name, value=False)
        assert status == 200 and body['message'] == f'{name} = false', body
        assert body['old'] is True and body['new'] is False
        assert qc_param(quality_line, name) is False
        assert eng.ws_connect('/tse') == 101
        wait_for_update(eng, lambda u: controller_of(u, QC)['params'][name] is False)
    finally:
        status, body = qc_action(eng, action='tune', controller=QC, name=name, value=True)
        eng.close()
    assert status == 200 and qc_param(quality_line, name) is True
    records = [r for r in AuditLog.read(quality_line.audit) if r['target'] == f'{QC}/{name}'
               or f'"{name}"' in str(r.get('new'))]
    assert any(r['accepted'] and r['new'] is False and r['old'] is True and r['role'] ==
               'engineer' for r in records), records
    assert any(not r['accepted'] and r['role'] == 'operator' for r in records)
    assert any(not r['accepted'] and 'is a switch' in r['reason'] for r in records)


def test_quality_resets_answer_with_the_nodes_message(op, quality_line, users):
    """quality_controller/reset (operator) and soft_sensor/reset_bias (engineer): the node's
    own answer, roles, audit."""
    status, body = qc_action(op, action='reset_controller', controller=QC)
    assert status == 200 and body['message'] == (
        'quality_controller/reset: error memory and following timer cleared'), body
    assert op.ws_connect('/tse') == 101
    wait_for_update(op, lambda u: controller_of(u, QC)['last_answer'] ==
                    'reset: accepted: error memory and following timer cleared')
    vi = HmiClient(quality_line.url)
    assert vi.login('vi', users['vi'][0]) == 200
    status, body = qc_action(vi, action='reset_controller', controller=QC)
    vi.close()
    assert status == 403 and 'viewer may not reset_controller' in body['message'], body
    status, body = qc_action(op, action='reset_bias')
    assert status == 403 and 'operator may not reset_bias' in body['message'], body
    soft = NodeSubprocess('tse_mpc.soft_sensor_node', quality_line.domain, namespace='/tse',
                          params={'use_sim_time': True})
    eng = HmiClient(quality_line.url)
    assert eng.login('eng', users['eng'][0]) == 200
    try:
        # the node takes 4-12 s to start on a loaded machine: press once the station sees it
        # (its diagnostics), as an operator would
        assert eng.ws_connect('/tse') == 101
        wait_for_update(eng, lambda u: '/tse/soft_sensor' in
                        {d['name'] for d in u['diagnostics']}, 60.0)
        status, body = qc_action(eng, action='reset_bias')
        assert status == 200 and body['message'].startswith('soft_sensor/reset_bias: bias ') \
            and body['message'].endswith(' -> 0 (ln units)'), body
    finally:
        eng.close()
        soft.stop()
    records = AuditLog.read(quality_line.audit)
    assert any(r['action'] == 'reset_controller' and r['accepted'] and r['target'] ==
               f'{QC}/reset' and 'cleared' in r['reason'] for r in records)
    assert any(r['action'] == 'reset_bias' and r['accepted'] and r['role'] == 'engineer'
               and r['target'] == 'soft_sensor/reset_bias' and r['new'] == 0.0
               for r in records)
    assert any(r['action'] == 'reset_bias' and not r['accepted'] and r['role'] == 'operator'
               for r in records)


def publish_lab_result(test, data: list[float]):
    """Publish one ``quality/lab/result`` on /tse as the lab does (latched); returns the
    publisher (destroy it when done)."""
    from tse_bringup.lab_result import LAB_RESULT_LABEL
    from tse_bringup.qos import LATCHED_QOS
    pub = test.node.create_publisher(Float64MultiArray, '/tse/quality/lab/result', LATCHED_QOS)
    msg = Float64MultiArray(data=[float(x) for x in data])
    msg.layout.dim.append(MultiArrayDimension(label=LAB_RESULT_LABEL, size=4, stride=4))
    pub.publish(msg)
    return pub


def test_lab_result_at_its_sample_time_in_push_and_history(op, quality_line):
    """The HMI runs on sim time: a lab result's window middle is its frame time; it is pushed
    and served with /api/history (so it survives a reload), not placed at its arrival."""
    assert op.ws_connect('/tse') == 101
    # the station's trend starts where it first saw the line (later than sim time 0 on a
    # slow start): the sample must lie on it
    status, before = op.get_json('/api/history?line=/tse&span=300&period=1')
    assert status == 200 and before['t'], before
    now = wait_for_update(op, lambda u: u['frame']['t'] > before['t'][0] + 60.0)['frame']['t']
    start, end = now - 50.0, now - 40.0
    pub = publish_lab_result(quality_line.test, [start, end, 2.468, 1234.0])
    try:
        def pushed(u):
            return [p for p in u.get('lab_points', []) if p['sample_start_s'] == start]
        u = wait_for_update(op, lambda u: bool(pushed(u)))
        point = pushed(u)[0]
        assert point['t'] == pytest.approx(now - 45.0) and point['mi'] == 2.468
        assert point['viscosity'] == 1234.0 and point['sample_end_s'] == end
        status, hist = op.get_json('/api/history?line=/tse&span=300&period=1')
        assert status == 200
        mine = [p for p in hist['lab_points'] if p['sample_start_s'] == start]
        assert mine == [point], hist['lab_points']
        assert hist['t'][0] <= point['t'] <= hist['t'][-1] and point['t'] < u['frame']['t'] - 40
        # a window that starts after the sample leaves it out
        status, short = op.get_json('/api/history?line=/tse&span=20&period=1')
        assert not [p for p in short['lab_points'] if p['sample_start_s'] == start]
    finally:
        quality_line.test.node.destroy_publisher(pub)


def test_lab_result_on_a_station_off_sim_time_is_read_off_the_line_clock(
        op, quality_line, users, users_file, tmp_path):
    """A station on system time (no --sim-time) next to a simulated line at 10x real time:
    the frames are Unix seconds, the lab stamps sim seconds. The point goes where the line's
    clock read the sample's middle (the recorded clock pairs), some 2 s of wall time back
    for 20 s of sim time, not 20 s back (an offset) and not at sim seconds (no conversion);
    a sample from before the station started is not placed at all."""
    port_file = tmp_path / 'port'
    hmi = NodeSubprocess('tse_hmi.hmi_node', quality_line.domain, params={
        'users_file': str(users_file), 'port': 0, 'port_file': str(port_file),
        'audit_file': str(tmp_path / 'audit.jsonl'), 'use_sim_time': False})
    pubs = []
    try:
        wait_until(lambda: port_file.exists() or hmi.popen.poll() is not None, 30.0,
                   what='HMI port file')
        assert hmi.popen.poll() is None, hmi.output()
        wall = HmiClient(f'http://127.0.0.1:{int(port_file.read_text())}')
        assert wall.login('op', users['op'][0]) == 200
        assert wall.ws_connect('/tse') == 101
        first = wait_for_update(wall, lambda u: signal_of(u, 'die/melt_temperature')[
            'quality'] == 'fresh', 40.0)['frame']['t']
        assert abs(first - time.time()) < 60.0          # Unix seconds, not sim seconds
        wait_for_update(wall, lambda u: u['frame']['t'] > first + 6.0, 30.0)
        assert op.ws_connect('/tse') == 101
        sim_now = wait_for_update(op, lambda u: True)['frame']['t']
        t_wall = wait_for_update(wall, lambda u: True)['frame']['t']
        pubs.append(publish_lab_result(quality_line.test, [sim_now - 25.0, sim_now - 15.0,
                                                           2.222, 900.0]))
        pubs.append(publish_lab_result(quality_line.test, [1.0, 2.0, 3.333, 900.0]))

        def mine(u, mi):
            return [p for p in u.get('lab_points', []) if p['mi'] == mi]
        u = wait_for_update(wall, lambda u: bool(mine(u, 2.222)))
        point = mine(u, 2.222)[0]
        assert t_wall - 15.0 < point['t'] < t_wall, (point, t_wall)
        status, hist = wall.get_json('/api/history?line=/tse&span=300&period=0')
        assert status == 200 and mine(hist, 2.222) == [point]
        assert hist['t'][0] <= point['t'] <= hist['t'][-1]
        # the early sample is judged when it arrives (its publisher is discovered on its
        # own): wait for the station's answer, then it must be on neither list
        wait_until(lambda: 'of sample [1, 2] s lies outside the recorded clock: not placed '
                   'on the trend' in hmi.output(), 30.0, what='the unplaced lab result warning')
        status, hist = wall.get_json('/api/history?line=/tse&span=300&period=0')
        u = wait_for_update(wall, lambda u: True)
        assert not mine(hist, 3.333) and not mine(u, 3.333)
        wall.close()
    finally:
        for pub in pubs:
            quality_line.test.node.destroy_publisher(pub)
        hmi.stop()
