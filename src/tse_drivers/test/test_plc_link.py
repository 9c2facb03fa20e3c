"""The PLC link against a real asyncua server on 127.0.0.1 (no ROS).

Subscription and polling, value screening, staleness, guarded writes with read-back, the
one-way (DAC-like) mode, fallback to polling, reconnect after the server went away,
Basic256Sha256 SignAndEncrypt with username/password login, the set-point read-back
published at every command cycle, and a foreign set-point (another OPC UA client) undone:
clamped into the bounds at once and ramped back, as sampled in the PLC's tag.
"""
from __future__ import annotations

import asyncio
import math
import threading
import time

import numpy as np
import pytest
from cryptography import x509

from tse_bringup.testing.ros_processes import wait_until
from tse_drivers.backoff import BackoffSettings
from tse_drivers.certs import generate_certificate
from tse_drivers.device_link import Sample
from tse_drivers.interface import DriverConfigError
from tse_drivers.opcua_security import SecuritySettings
from tse_drivers.plc_link import PlcLink, PlcLinkSettings

SPEED_CMD = 'drive/screw_speed/command'


def wait_for(predicate, timeout_s: float, what: str = 'condition') -> float:
    return wait_until(predicate, timeout_s, what=what)


class Collector:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: list[Sample] = []
        self.setpoints: list[Sample] = []
        self.logs: list[tuple[str, str]] = []

    def __call__(self, s: Sample) -> None:
        with self.lock:
            self.samples.append(s)

    def setpoint(self, s: Sample) -> None:
        with self.lock:
            self.setpoints.append(s)

    def log(self, level: str, msg: str) -> None:
        self.logs.append((level, msg))

    def of(self, topic: str) -> list[Sample]:
        with self.lock:
            return [s for s in self.samples if s.topic == topic]

    def count(self, topic: str) -> int:
        return len(self.of(topic))


@pytest.fixture
def links():
    made: list[PlcLink] = []

    def make(table, url, setpoints: bool = False, **kwargs) -> tuple[PlcLink, Collector]:
        col = Collector()
        extra = {'on_setpoint': col.setpoint} if setpoints else {}
        link = PlcLink(table, PlcLinkSettings(url=url, **kwargs), on_sample=col,
                       on_log=col.log, rng=np.random.default_rng(0), **extra)
        link.start()
        made.append(link)
        return link, col

    yield make
    for link in made:
        link.stop()


def test_subscription_delivers_every_tag_scaled_at_10_hz(shared_plc, links, tag_table):
    dev = shared_plc
    dev.values['barrel/zone2/temperature'] = 211.04      # Int16 tenths -> 211.0
    dev.values['drive/torque'] = 65.5                    # Int16 x 0.164 N*m -> 399 counts
    link, col = links(tag_table, dev.url)
    wait_for(lambda: all(col.count(t) >= 12 for t in tag_table.topics), 20, 'samples')
    snap = link.snapshot()
    assert snap['acquisition'] == 'subscription'
    assert snap['connection']['state'] == 'connected'
    assert col.of('barrel/zone2/temperature')[-1].value == pytest.approx(211.0)
    assert col.of('drive/torque')[-1].value == pytest.approx(399 * 0.164)
    assert col.of('die/melt_temperature')[-1].value == pytest.approx(225.0)
    assert col.of('die/melt_pressure')[-1].value == pytest.approx(2500.0)   # Float tag
    zone = col.of('barrel/zone2/temperature')
    times = np.array([s.source_time for s in zone])
    assert np.all(np.diff(times) > 0), 'every sample once, in source-time order'
    # Repeated values are still reported (data-change trigger includes the timestamp).
    np.testing.assert_allclose([s.value for s in zone[-10:]], 211.0, atol=1e-9)
    rate = np.median(np.diff([s.received_mono for s in zone]))
    assert rate == pytest.approx(0.1, abs=0.03)
    assert all(not c['stale'] for c in snap['channels'].values())


def test_polling_publishes_each_source_sample_once(shared_plc, links, tag_table):
    dev = shared_plc
    link, col = links(tag_table, dev.url, acquisition='poll', poll_period_s=0.05)
    wait_for(lambda: col.count('die/melt_pressure') >= 10, 20, 'polled samples')
    assert link.snapshot()['acquisition'] == 'poll'
    src = [s.source_time for s in col.of('die/melt_pressure')]
    assert len(src) == len(set(src))
    assert link.counters.get('dropped_repeated_timestamp') > 0, 'polled twice per sample'


def test_subscription_refused_falls_back_to_polling(shared_plc, links, tag_table):
    from asyncua import ua
    from asyncua.common.utils import ServiceError

    service = shared_plc.server._server.iserver.subscription_service

    async def refuse(*args, **kwargs):
        raise ServiceError(ua.StatusCodes.BadTooManySubscriptions)

    service.create_subscription = refuse               # this server refuses subscriptions
    try:
        link, col = links(tag_table, shared_plc.url)
        wait_for(lambda: col.count('die/melt_temperature') >= 5, 20, 'samples by polling')
    finally:
        del service.create_subscription                 # back to the class's method
    assert link.snapshot()['acquisition'] == 'poll (fallback)'
    assert link.counters.get('subscription_fallbacks') == 1
    assert any('falling back to polling' in m for _, m in col.logs)


#: One fault per topic, injected at once: topic -> (fault, counter of the drop).
FAULTS = {
    'die/melt_pressure': ('bad_status', 'dropped_bad_status'),
    'zone_a/melt_pressure': ('nan', 'dropped_nan'),
    'barrel/zone1/temperature': ('out_of_range', 'dropped_out_of_range'),
    'zone_b/melt_pressure': ('no_timestamp', 'dropped_no_source_timestamp'),
    'drive/torque': ('old_timestamp', 'dropped_old_timestamp'),
}


def test_bad_values_are_dropped_counted_and_the_topics_go_stale(shared_plc, links, tag_table):
    from datetime import datetime, timedelta, timezone
    dev = shared_plc
    link, col = links(tag_table, dev.url)
    wait_for(lambda: all(col.count(t) >= 3 for t in FAULTS), 20, 'first samples')
    dev.frozen.update(FAULTS)
    time.sleep(0.25)                  # let the samples already in flight arrive
    link.stale_transitions()

    async def inject():
        now = datetime.now(timezone.utc)
        for k in range(15):
            for topic, (fault, _) in FAULTS.items():
                if fault == 'bad_status':
                    await dev.server.write_raw(topic, None, 0x808C0000)
                elif fault == 'nan':
                    await dev.server.write_raw(topic, math.nan)
                elif fault == 'out_of_range':
                    await dev.server.write_value(topic, 3000.0)   # Int16 tenths: 30000
                elif fault == 'no_timestamp':    # values change: each one is notified
                    await dev.server.write_value(topic, 350.0 + k, source_time=None)
                else:
                    await dev.server.write_value(topic, 60.0 + k,
                                                 source_time=now - timedelta(seconds=10))
            await asyncio.sleep(0.1)

    before = {t: col.count(t) for t in FAULTS}
    try:
        dev.call(inject())
        wait_for(lambda: all(link.counters.get(r) >= 10 for _, r in FAULTS.values()), 5,
                 'every drop counted')
        assert {t: col.count(t) for t in FAULTS} == before, 'no bad value reaches a topic'
        snap = link.snapshot()
        for topic in FAULTS:
            assert snap['channels'][topic]['stale'], f'{topic}: no valid value for 1.5 s'
        assert not snap['channels']['die/melt_temperature']['stale']
        went, _ = link.stale_transitions()
        assert set(went) == set(FAULTS)
    finally:
        dev.frozen.difference_update(FAULTS)
    wait_for(lambda: not any(link.snapshot()['channels'][t]['stale'] for t in FAULTS), 5,
             'fresh again')
    assert set(link.stale_transitions()[1]) == set(FAULTS)


def test_command_is_ramped_bounded_and_read_back(shared_plc, links, tag_table):
    dev = shared_plc
    dev.call(dev.server.set_command(SPEED_CMD, 139.0))
    link, col = links(tag_table, dev.url)
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['output'] is not None, 20, 'sync')
    assert link.snapshot()['commands'][SPEED_CMD]['output'] == 139.0
    seen: list[tuple[float, float]] = []
    stop = threading.Event()

    def sample_device():
        while not stop.is_set():
            before = time.monotonic()
            value = dev.server.read_command(SPEED_CMD)
            seen.append((before, value, time.monotonic()))
            time.sleep(0.01)

    th = threading.Thread(target=sample_device)
    th.start()
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0:
            v = link.command(SPEED_CMD, 500.0)          # far above the 200 rpm bound
            time.sleep(0.05)
        assert v.accepted and v.target == 200.0 and 'clamped' in v.reason
    finally:
        stop.set()
        th.join()
    t0s = np.array([a for a, _, _ in seen])       # before each read
    y = np.array([b for _, b, _ in seen])
    t1s = np.array([c for _, _, c in seen])       # after each read
    assert y.max() <= 200.0
    # 10 rpm/s: about 20 rpm in 2 s (less on a loaded machine, where a late step integrates
    # at most max_step_dt_s = 0.2 s), never faster than 10 rpm/s between any two reads plus
    # one capped step (2 rpm); the time runs from before the first read to after the second,
    # so a starved sampler thread cannot fake a violation.
    still = t0s[np.nonzero(y == 139.0)[0][-1]]
    rise = y[-1] - 139.0
    assert 5.0 <= rise <= 10.0 * (t1s[-1] - still) + 2.0 + 1e-6, (rise, t1s[-1] - still)
    for i in range(0, len(y) - 1, 3):
        later = y[i + 1:] - y[i]
        assert np.all(later <= 10.0 * (t1s[i + 1:] - t0s[i]) + 2.0 + 1e-6)
    # Settle on a reachable command: the read-back then equals what was written.
    def settled() -> bool:
        link.command(SPEED_CMD, 150.0)
        c = link.snapshot()['commands'][SPEED_CMD]
        return c['last_written'] == 150.0 and c['readback'] == pytest.approx(150.0)

    wait_for(settled, 5, 'settled at 150 rpm')
    c = link.snapshot()['commands'][SPEED_CMD]
    assert not c['readback_mismatch'] and c['guard_clamped'] > 0
    assert link.counters.get('readback_mismatches') == 0


def test_one_way_mode_starts_from_the_measured_tag_and_never_reads_back(plc_device, links,
                                                                        tag_table):
    # A DAC-like path: the set-point is write-only; measured = set-point + 1 rpm.
    dev = plc_device(setpoint=139.0, write_only_commands=True,
                     values={'drive/screw_speed': 140.0})
    link, col = links(tag_table, dev.url, setpoints=True, one_way=True)
    two_way, col2 = links(tag_table, dev.url, setpoints=True)
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['last_written'] is not None, 20,
             'first write')
    c = link.snapshot()['commands'][SPEED_CMD]
    assert c['output'] == pytest.approx(140.0) and c['readback'] is None
    link.command(SPEED_CMD, 142.0)
    wait_for(lambda: abs(dev.server.read_command(SPEED_CMD) - 142.0) < 1e-9, 5, 'written')
    assert link.counters.get('readback_errors') == 0
    # A two-way link cannot read the write-only set-point: it never takes over.
    assert col2.count('die/melt_temperature') > 0
    c2 = two_way.snapshot()['commands'][SPEED_CMD]
    assert c2['state'] == 'unsynced' and c2['last_written'] is None
    # The read-back topic of a one-way path carries the last value written (from the first
    # write on: 140, the ramp, 142); a set-point that cannot be read is not published.
    wait_for(lambda: col.setpoints[-1].value == 142.0, 2, 'last write published')
    values = [s.value for s in col.setpoints]
    assert values[0] == pytest.approx(140.0) and np.all(np.diff(values) >= 0.0)
    assert {s.topic for s in col.setpoints} == {'drive/screw_speed/setpoint'}
    assert col2.setpoints == []


def test_reconnects_after_the_server_went_away_and_resyncs_without_a_step(
        shared_plc, links, tag_table):
    dev = shared_plc
    dev.call(dev.server.set_command(SPEED_CMD, 150.0))
    link, col = links(tag_table, dev.url, backoff=BackoffSettings(initial_s=0.2, max_s=1.0))
    wait_for(lambda: col.count('die/melt_temperature') >= 3, 20, 'samples')
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['output'] == 150.0, 5, 'synced')
    link.command(SPEED_CMD, 150.0)
    dev.call(dev.server.pause_network())              # listener and connections closed
    t_down = time.monotonic()
    try:
        wait_for(lambda: link.snapshot()['connection']['state'] != 'connected', 5,
                 'loss seen')
        detect_s = time.monotonic() - t_down
        time.sleep(1.0)
        assert link.snapshot()['connection']['outages'] == 1
        # Meanwhile the operator moved the set-point to 120 rpm at the PLC.
        dev.call(dev.server.set_command(SPEED_CMD, 120.0))
    finally:
        n = col.count('die/melt_temperature')
        dev.call(dev.server.resume_network())
    t_up = time.monotonic()
    seen = []
    while col.count('die/melt_temperature') <= n + 3 and time.monotonic() - t_up < 5.0:
        link.command(SPEED_CMD, 150.0)
        seen.append(dev.server.read_command(SPEED_CMD))
        time.sleep(0.01)
    reconnect_s = time.monotonic() - t_up
    for _ in range(30):
        link.command(SPEED_CMD, 150.0)
        seen.append(dev.server.read_command(SPEED_CMD))
        time.sleep(0.01)
    assert detect_s < 1.5 and reconnect_s < 5.0
    snap = link.snapshot()
    assert snap['connection']['state'] == 'connected' and snap['connection']['connects'] == 2
    assert snap['connection']['last_outage_s'] == pytest.approx(t_up - t_down, abs=1.2)
    # The guard re-synced to the device's 120 rpm and ramps from there (1 rpm per 0.1 s
    # write at 10 rpm/s), never stepping back to the 150 rpm it held before the outage.
    assert min(seen) == pytest.approx(120.0) and max(seen) < 130.0
    assert np.abs(np.diff(seen)).max() <= 2.0 + 1e-9
    assert link.snapshot()['commands'][SPEED_CMD]['guard_resyncs'] >= 1
    assert any('connection lost' in m for _, m in col.logs)


async def second_client_write(url: str, node_id: str, value: float) -> None:
    """Another OPC UA client (an HMI, a second master) writes the set-point tag."""
    from asyncua import Client, ua
    async with Client(url, timeout=5) as client:
        await client.get_node(node_id).write_value(
            ua.DataValue(ua.Variant(value, ua.VariantType.Double)))


def test_out_of_bounds_foreign_set_point_is_clamped_at_once_and_ramped_back(
        shared_plc, links, tag_table, device_sampler, rate_limited):
    """250 rpm written into the set-point tag by another client (guard [90, 200] rpm,
    10 rpm/s) while the controller commands 180 rpm: 200 within a command cycle, then 180."""
    dev = shared_plc
    node_id = str(tag_table.command(SPEED_CMD).node_id)
    dev.call(dev.server.set_command(SPEED_CMD, 180.0))
    link, col = links(tag_table, dev.url, setpoints=True)
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['last_written'] == 180.0, 20,
             'in control')
    sampler = device_sampler(lambda: dev.server.read_command(SPEED_CMD), period_s=0.005,
                             action=lambda: link.command(SPEED_CMD, 180.0))
    wait_for(lambda: sampler.last() is not None, 2, 'sampling')
    t_w0 = time.monotonic()
    dev.call(second_client_write(dev.url, node_id, 250.0))
    t_w1 = time.monotonic()
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['foreign_episodes'] == 1, 2,
             'foreign value seen')
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['foreign_value'] is None and
             sampler.last() == 180.0, 10, 'back at the command')
    sampler.stop()
    t0, y, t1 = sampler.arrays(since=t_w0)
    out = np.nonzero(y > 200.0)[0]
    assert len(out), 'the foreign 250 rpm reached the tag'
    oob_s = t1[out[-1]] - t0[out[0]]
    assert oob_s < 0.4, oob_s
    ta0, ya, ta1 = t0[out[-1] + 1:], y[out[-1] + 1:], t1[out[-1] + 1:]
    assert ya.max() <= 200.0 and ya[0] >= 200.0 - 10.0 * 0.2, 'clamped to 200 at once'
    assert np.all(np.diff(ya) <= 1e-9), 'straight back down, no overshoot'
    worst = rate_limited(ta0, ya, ta1, 10.0, 10.0 * 0.2)
    ramp_s = ta1[np.argmax(ya <= 180.0)] - ta0[0]
    assert ramp_s == pytest.approx(20.0 / 10.0, abs=1.0), ramp_s
    c = link.snapshot()['commands'][SPEED_CMD]
    assert c['last_foreign_value'] == 250.0 and c['state'] == 'remote_active'
    assert c['readback'] == 180.0 and link.counters.get('readback_mismatches') >= 1
    errors = [m for lvl, m in col.logs if lvl == 'error']
    assert len(errors) == 1 and 'holds 250 rpm' in errors[0] and 'outside the bounds' in errors[0]
    assert any('follows the bridge again' in m for _, m in col.logs)
    sp = [s.value for s in col.setpoints if s.received_mono >= t_w0]
    assert 250.0 in sp and sp[-1] == 180.0 and any(190.0 < v <= 200.0 for v in sp)
    print(f'\nOPC UA: out-of-bounds value in the tag for {oob_s * 1e3:.0f} ms (the other '
          f'client took {(t_w1 - t_w0) * 1e3:.0f} ms), 200 -> 180 rpm in {ramp_s:.2f} s, '
          f'fastest mean rate over >= 2 s {worst:.2f} rpm/s')


def test_set_point_tag_is_read_back_and_published_at_every_command_cycle(
        shared_plc, links, tag_table):
    dev = shared_plc
    dev.call(dev.server.set_command(SPEED_CMD, 143.5))
    link, col = links(tag_table, dev.url, setpoints=True, remote=False)
    wait_for(lambda: len(col.setpoints) >= 20, 20, 'set-point samples')
    sp = list(col.setpoints)
    assert {s.topic for s in sp} == {'drive/screw_speed/setpoint'}
    assert all(s.value == 143.5 for s in sp)
    rate = np.median(np.diff([s.received_mono for s in sp]))
    assert rate == pytest.approx(0.1, abs=0.03)
    dev.call(dev.server.set_command(SPEED_CMD, 121.0))    # local mode: the operator's value
    wait_for(lambda: col.setpoints[-1].value == 121.0, 2, 'new value published')
    assert link.counters.get('writes') == 0


@pytest.fixture(scope='module')
def pki(tmp_path_factory):
    d = tmp_path_factory.mktemp('pki')
    server = generate_certificate(d / 'server_cert.der', d / 'server_key.pem',
                                  'urn:tse:zsk25:virtual_plc', 'virtual_plc')
    client = generate_certificate(d / 'client_cert.der', d / 'client_key.pem',
                                  'urn:tse:plc_bridge', 'plc_bridge', key_password='s3cret')
    other = generate_certificate(d / 'other_cert.der', d / 'other_key.pem',
                                 'urn:tse:plc_bridge', 'intruder')
    return {'server': server, 'client': client, 'other': other}


def test_generated_certificate_has_the_opc_ua_fields(pki):
    cert = x509.load_der_x509_certificate(pki['client'][0].read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert 'urn:tse:plc_bridge' in san.get_values_for_type(x509.UniformResourceIdentifier)
    assert 'localhost' in san.get_values_for_type(x509.DNSName)
    ku = cert.extensions.get_extension_for_class(x509.KeyUsage).value
    assert ku.digital_signature and ku.key_encipherment and ku.data_encipherment
    assert cert.public_key().key_size == 2048
    assert (pki['client'][1].stat().st_mode & 0o777) == 0o600
    assert b'ENCRYPTED' in pki['client'][1].read_bytes()


def test_basic256sha256_sign_and_encrypt_with_username_password(plc_device, links, tag_table, pki):
    s_cert, s_key = pki['server']
    c_cert, c_key = pki['client']
    dev = plc_device(security_modes=('Sign', 'SignAndEncrypt'), certificate=str(s_cert),
                     private_key=str(s_key), users={'operator': 'extrude'},
                     trusted_client_certificates=(str(c_cert),))
    good = SecuritySettings(policy='Basic256Sha256', mode='SignAndEncrypt',
                            certificate=str(c_cert), private_key=str(c_key),
                            private_key_password='s3cret', server_certificate=str(s_cert),
                            username='operator', password='extrude')
    link, col = links(tag_table, dev.url, security=good)
    wait_for(lambda: col.count('die/melt_temperature') >= 5, 15, 'secured samples')
    assert link.snapshot()['connection']['state'] == 'connected'
    assert any('Basic256Sha256/SignAndEncrypt' in m for _, m in col.logs)
    col_sign = links(tag_table, dev.url,
                     security=SecuritySettings(**{**good.__dict__, 'mode': 'Sign'}))[1]
    bad_pw = SecuritySettings(**{**good.__dict__, 'password': 'wrong'})
    none = SecuritySettings()
    o_cert, o_key = pki['other']
    untrusted = SecuritySettings(**{**good.__dict__, 'certificate': str(o_cert),
                                    'private_key': str(o_key), 'private_key_password': ''})
    probes = [links(tag_table, dev.url, security=sec)[0] for sec in (bad_pw, none, untrusted)]
    wait_for(lambda: all(p.snapshot()['connection']['last_error'] for p in probes), 15,
             'refusals')
    wait_for(lambda: col_sign.count('die/melt_temperature') >= 3, 20, 'Sign mode samples')
    time.sleep(0.3)
    for p in probes:
        snap = p.snapshot()
        assert snap['connection']['connects'] == 0, snap['connection']
        assert snap['counters']['samples'] == 0


@pytest.mark.parametrize('kwargs, match', [
    (dict(policy='Basic256Sha256', mode='None'), "does not go with policy"),
    (dict(policy='None', mode='Sign'), "does not go with policy"),
    (dict(policy='Basic256Sha256', mode='Sign'), 'certificate is required'),
    (dict(policy='Aes128', mode='Sign'), "policy 'Aes128' not one of"),
    (dict(password='x'), 'password given without'),
])
def test_bad_security_settings(kwargs, match):
    with pytest.raises(DriverConfigError, match=match):
        SecuritySettings(**kwargs)


def test_missing_certificate_file_is_reported(tmp_path):
    s = SecuritySettings(policy='Basic256Sha256', mode='Sign',
                         certificate=str(tmp_path / 'no.der'), private_key=str(tmp_path / 'k'))
    with pytest.raises(DriverConfigError, match='security.certificate: file .* not found'):
        s.check_files()
    assert 'server_certificate not set' in s.warnings()[0]


def test_link_settings_are_validated():
    with pytest.raises(DriverConfigError, match='opc.tcp://'):
        PlcLinkSettings(url='http://127.0.0.1:4840')
    with pytest.raises(DriverConfigError, match="acquisition must be"):
        PlcLinkSettings(url='opc.tcp://127.0.0.1:4840', acquisition='push')


# -- commands on arrival (write_on_command) ---------------------------------------------------
def _after_a_cycle(col: Collector, timeout_s: float = 5.0) -> None:
    """Wait for a fresh set-point read-back: a command cycle has just run."""
    n = len(col.setpoints)
    wait_for(lambda: len(col.setpoints) > n, timeout_s, 'a command cycle')


def _tag_reader(dev):
    return lambda: dev.server.read_command(SPEED_CMD)


def _time_to_reach(read, value: float, timeout_s: float) -> float | None:
    """Seconds until ``read()`` equals ``value`` (None: not within ``timeout_s``)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if read() == pytest.approx(value, abs=1e-9):
            return time.monotonic() - t0
        time.sleep(0.002)
    return None


@pytest.mark.parametrize('on_arrival', [True, False])
def test_command_is_written_on_arrival_not_at_the_next_period(shared_plc, links, tag_table,
                                                              on_arrival):
    """command_period_s = 1 s: on arrival the write reaches the tag within 0.2 s of
    command(); with write_on_command false it waits for the next cycle (0.7 s later).

    The command comes 0.3 s after a cycle, so the guard may take the whole 0.5 rpm step at
    once (10 rpm/s over the 0.2 s max_step_dt_s); right after a step it could move less."""
    dev = shared_plc
    dev.call(dev.server.set_command(SPEED_CMD, 140.0))
    link, col = links(tag_table, dev.url, setpoints=True, command_period_s=1.0,
                      write_on_command=on_arrival)
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['output'] == 140.0, 20, 'sync')
    read = _tag_reader(dev)
    delays = []
    for target in (140.5, 141.0):                   # one rate-limited step each (0.5 rpm)
        _after_a_cycle(col)
        time.sleep(0.3)
        assert link.command(SPEED_CMD, target).accepted
        got = _time_to_reach(read, target, 2.5)
        assert got is not None, f'{target} never written'
        delays.append(got)
    if on_arrival:
        assert max(delays) < 0.2, delays
    else:
        assert min(delays) > 0.4, delays            # the next cycle, about 0.7 s later
    assert link.counters.get('readback_mismatches') == 0


def test_a_command_flood_is_coalesced_and_the_latest_value_is_written(shared_plc, links,
                                                                      tag_table):
    """200 commands in 0.2 s (1 kHz): at most one on-arrival service per
    min_command_interval_s (0.02 s), and the last command is the value in the tag."""
    dev = shared_plc
    dev.call(dev.server.set_command(SPEED_CMD, 140.0))
    link, col = links(tag_table, dev.url, setpoints=True, command_period_s=1.0)
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['output'] == 140.0, 20, 'sync')
    _after_a_cycle(col)
    w0 = link.counters.get('writes')
    r0 = len(col.setpoints)                          # one read-back per service
    t0 = time.monotonic()
    values = 140.0 + 0.001 * np.arange(1, 201)       # 1 rpm/s: inside the rate limit
    for i, v in enumerate(values):
        link.command(SPEED_CMD, float(v))
        delay = t0 + 0.001 * (i + 1) - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    t_end = time.monotonic()
    got = _time_to_reach(_tag_reader(dev), float(values[-1]), 0.5)
    assert got is not None and got < 0.1, got        # served at the next allowed instant
    # The link books the write when the response is back, a little after the tag.
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['last_written'] == values[-1], 1,
             'write acknowledged')
    span = time.monotonic() - t0
    writes = link.counters.get('writes') - w0
    services = len(col.setpoints) - r0
    allowed = span / 0.02 + 3                         # + the period's service and slack
    assert 3 <= writes <= allowed, (writes, span)
    assert services <= allowed, (services, span)
    c = link.snapshot()['commands'][SPEED_CMD]
    assert c['guard_accepted'] >= 200
    print(f'\nOPC UA flood: 200 commands in {t_end - t0:.3f} s -> {writes} writes, '
          f'{services} services; last value in the tag {got * 1e3:.0f} ms after the flood')


def test_rate_limit_holds_in_the_tag_under_a_1_khz_command_stream(
        shared_plc, links, tag_table, device_sampler, rate_limited):
    """A 1 kHz stream of a far command (500 rpm, clamped to 200): served on arrival every
    0.02 s, the tag still moves at most 10 rpm/s (plus one capped step), as sampled."""
    dev = shared_plc
    dev.call(dev.server.set_command(SPEED_CMD, 139.0))
    link, col = links(tag_table, dev.url)
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['output'] == 139.0, 20, 'sync')
    w0 = link.counters.get('writes')
    stop = threading.Event()

    def flood() -> None:
        while not stop.is_set():
            link.command(SPEED_CMD, 500.0)
            time.sleep(0.001)

    th = threading.Thread(target=flood)
    sampler = device_sampler(_tag_reader(dev), period_s=0.005)
    wait_for(lambda: sampler.last() is not None, 2, 'sampling')
    t_start = time.monotonic()
    th.start()
    try:
        time.sleep(2.5)
    finally:
        stop.set()
        th.join()
        sampler.stop()
    span = time.monotonic() - t_start
    writes = link.counters.get('writes') - w0
    t0, y, t1 = sampler.arrays()
    assert y.max() <= 200.0
    worst = rate_limited(t0, y, t1, 10.0, 10.0 * 0.2)
    assert y[-1] - 139.0 >= 10.0, 'it ramped'
    # Served on arrival (about 50 writes/s), not at the 10 Hz period only.
    assert writes > 1.5 * span / 0.1, (writes, span)
    assert writes <= span / 0.02 + span / 0.1 + 3, (writes, span)
    print(f'\nOPC UA 1 kHz stream: {writes} writes in {span:.2f} s, fastest mean rate over '
          f'>= 2 s {worst:.2f} rpm/s')


def test_a_foreign_value_just_before_a_command_is_seen_by_the_on_arrival_service(
        shared_plc, links, tag_table, device_sampler, rate_limited):
    """command_period_s = 1 s: another client writes 160 rpm into the tag, the controller's
    140 rpm command follows at once; the on-arrival read-back sees the foreign value (long
    before the next cycle) and the tag ramps back at 10 rpm/s, not stepping to 140."""
    dev = shared_plc
    node_id = str(tag_table.command(SPEED_CMD).node_id)
    dev.call(dev.server.set_command(SPEED_CMD, 140.0))
    link, col = links(tag_table, dev.url, setpoints=True, command_period_s=1.0)
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['output'] == 140.0, 20, 'sync')
    link.command(SPEED_CMD, 140.0)
    wait_for(lambda: link.snapshot()['commands'][SPEED_CMD]['last_written'] == 140.0, 3,
             'in control')
    _after_a_cycle(col)
    sampler = device_sampler(_tag_reader(dev), period_s=0.005)
    dev.call(second_client_write(dev.url, node_id, 160.0))
    t_cmd = time.monotonic()
    link.command(SPEED_CMD, 140.0)
    t_seen = t_cmd + wait_for(
        lambda: link.snapshot()['commands'][SPEED_CMD]['foreign_episodes'] == 1, 2,
        'foreign value seen')
    assert t_seen - t_cmd < 0.5, 'seen by the on-arrival service, not the next cycle'
    # Keep commanding, as a controller does, until the tag is back at 140 rpm.
    def back() -> bool:
        link.command(SPEED_CMD, 140.0)
        return sampler.last() == 140.0

    wait_for(back, 10, 'back at the command')
    sampler.stop()
    t0, y, t1 = sampler.arrays(since=t_cmd)
    assert y.max() <= 160.0 and np.all(np.diff(y) <= 1e-9), 'straight back down'
    rate_limited(t0, y, t1, 10.0, 10.0 * 0.2)
    ramp_s = t1[np.argmax(y <= 140.0)] - t0[0]
    assert ramp_s >= 20.0 / 10.0 - 0.4, ramp_s        # 20 rpm at 10 rpm/s, no step
    errors = [m for lvl, m in col.logs if lvl == 'error']
    assert len(errors) == 1 and 'holds 160 rpm' in errors[0]
