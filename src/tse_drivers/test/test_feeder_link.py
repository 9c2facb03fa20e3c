"""The feeder link against a real pymodbus server: Modbus TCP and RTU over a socat pty pair.

Read cycle, guarded set-point writes with read-back, exception responses, CRC errors,
missing responses and NaN values (injected in the server), reconnect after repeated
failures, local mode, the RTU timeout check against the baud rate, and foreign set-points
(a second Modbus master, the feeder's own panel) undone: clamped into the bounds at once and
ramped back within the rate limit, as sampled in the device's register.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tse_bringup.testing.ros_processes import wait_until
from tse_drivers.backoff import BackoffSettings
from tse_drivers.feeder_link import FeederLink, FeederLinkSettings
from tse_drivers.interface import DriverConfigError
from tse_drivers.register_server import RegisterServerSettings
from tse_drivers.rtu_timing import SerialLine
from tse_drivers.tag_server import free_tcp_port

FEED_CMD = 'feeder/feed_rate/command'
FEED = 'feeder/feed_rate'


def wait_for(predicate, timeout_s: float, what: str = 'condition') -> float:
    return wait_until(predicate, timeout_s, what=what)


class Collector:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples = []
        self.setpoints = []
        self.logs = []

    def __call__(self, s) -> None:
        with self.lock:
            self.samples.append(s)

    def setpoint(self, s) -> None:
        with self.lock:
            self.setpoints.append(s)

    def log(self, level: str, msg: str) -> None:
        self.logs.append((level, msg))

    def values(self) -> list[float]:
        with self.lock:
            return [s.value for s in self.samples]


@pytest.fixture
def links():
    made = []

    def make(rmap, setpoints: bool = False, **kwargs):
        col = Collector()
        kwargs.setdefault('timeout_s', 0.1)
        kwargs.setdefault('backoff', BackoffSettings(initial_s=0.1, max_s=0.5))
        extra = {'on_setpoint': col.setpoint} if setpoints else {}
        link = FeederLink(rmap, FeederLinkSettings(**kwargs), on_sample=col, on_log=col.log,
                          rng=np.random.default_rng(0), **extra)
        link.start()
        made.append(link)
        return link, col

    yield make
    for link in made:
        link.stop()


@pytest.fixture
def pty_pair():
    """Two linked ptys made by socat (the virtual RS-232 cable), killed afterwards."""
    exe = shutil.which('socat')
    if exe is None:
        pytest.fail('socat is required (apt-get install socat)')
    d = Path(tempfile.mkdtemp(prefix='tse_pty_test_'))
    a, b = str(d / 'device'), str(d / 'bridge')
    proc = subprocess.Popen([exe, f'pty,raw,echo=0,link={a}', f'pty,raw,echo=0,link={b}'],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        wait_for(lambda: os.path.exists(a) and os.path.exists(b), 5, 'socat ptys')
        yield a, b
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait(timeout=5)
        shutil.rmtree(d, ignore_errors=True)


def test_tcp_reads_decodes_and_writes_the_set_point_within_limits(feeder_device, links,
                                                                  register_map):
    srv = feeder_device(setpoint=6.0, actual=5.95)
    link, col = links(register_map, port=srv.settings.port)
    wait_for(lambda: len(col.values()) >= 10, 20, 'samples')
    assert col.values()[-1] == pytest.approx(5.95, rel=1e-6)      # float32 in CDAB order
    snap = link.snapshot()
    assert snap['connection']['state'] == 'connected'
    assert snap['bits']['status']['running'] and snap['bits']['status']['remote']
    assert snap['command']['output'] == pytest.approx(6.0) and snap['command']['state'] in (
        'remote_waiting', 'remote_active')
    trace = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 1.6:
        v = link.command(FEED_CMD, 50.0)                   # above the 12 kg/h bound
        trace.append((time.monotonic(), srv.get_field('setpoint')))
        time.sleep(0.02)
    assert v.target == 12.0 and 'clamped' in v.reason
    t = np.array([a for a, _ in trace])
    y = np.array([b for _, b in trace])
    # At most 0.5 kg/h per s between any two samples, plus one capped step (0.2 s).
    assert 0.3 <= y[-1] - 6.0 <= 0.5 * (t[-1] - t[0]) + 0.1 + 1e-6
    for i in range(len(y) - 1):
        assert np.all(y[i + 1:] - y[i] <= 0.5 * (t[i + 1:] - t[i]) + 0.1 + 1e-5)
    snap = link.snapshot()
    assert not snap['command']['readback_mismatch']
    assert snap['counters']['writes'] >= 10
    rate = np.median(np.diff([s.received_mono for s in col.samples]))
    assert rate == pytest.approx(0.1, abs=0.03)


def test_tcp_faults_are_retried_counted_and_never_published(feeder_device, links, register_map):
    srv = feeder_device()
    # Generous retries and timeout: on a loaded 2-core machine a real late response may come
    # on top of the injected faults, and must be cured by a retry as well.
    link, col = links(register_map, port=srv.settings.port, retries=4, timeout_s=0.3)
    wait_for(lambda: len(col.values()) >= 3, 20, 'samples')
    srv.set_fault('exception', count=2, exception_code=6)      # device busy, twice
    wait_for(lambda: link.counters.get('exception_6') == 2, 5, 'busy responses')
    srv.set_fault('no_response', count=2)
    wait_for(lambda: link.counters.get('timeouts') >= 2, 5, 'timeouts')
    assert link.counters.get('failed_transactions') == 0, 'each cured by a retry'
    assert link.counters.get('retries') >= 4
    srv.set_fault('exception', count=1, exception_code=2)      # illegal address: permanent
    wait_for(lambda: link.counters.get('exception_2') == 1, 3, 'illegal address')
    srv.set_field('actual_feed_rate', 30.0)                   # beyond the 25 kg/h range
    wait_for(lambda: link.counters.get('dropped_out_of_range') >= 3, 3, 'out of range dropped')
    srv.set_field('actual_feed_rate', 6.0)
    n = len(col.values())
    srv.set_fault('nan', count=3)
    wait_for(lambda: link.counters.get('dropped_nan') >= 3, 3, 'NaN dropped')
    wait_for(lambda: len(col.values()) > n + 3, 3, 'values again')
    assert all(np.isfinite(col.values())) and max(col.values()) <= 25.0
    assert link.snapshot()['connection']['connects'] == 1


def test_requests_are_spaced_by_the_configured_idle_time(feeder_device, links, register_map):
    srv = feeder_device()
    arrivals = []
    srv.on_request = lambda fc, address, count, is_write: arrivals.append(time.monotonic())
    link, col = links(register_map, port=srv.settings.port, request_spacing_s=0.04)
    link.command(FEED_CMD, 7.0)    # a write per cycle besides the read: two transactions
    wait_for(lambda: len(arrivals) >= 20, 20, 'requests')
    gaps = np.diff(arrivals[2:])
    assert gaps.min() >= 0.04 - 0.005
    assert link.counters.get('writes') >= 3


def test_no_response_for_long_reconnects_and_recovers(feeder_device, links, register_map):
    srv = feeder_device()
    link, col = links(register_map, port=srv.settings.port, retries=0,
                      reconnect_after_failures=3)
    wait_for(lambda: len(col.values()) >= 3, 20, 'samples')
    srv.set_fault('no_response')                               # until cleared
    wait_for(lambda: link.snapshot()['connection']['outages'] == 1, 5, 'outage')
    assert link.snapshot()['connection']['state'] != 'connected'
    n = len(col.values())
    time.sleep(0.5)
    assert len(col.values()) == n
    srv.set_fault('none')
    wait_for(lambda: link.snapshot()['connection']['connects'] == 2, 5, 'reconnected')
    wait_for(lambda: len(col.values()) > n, 3, 'data again')
    assert any('connection lost' in m for _, m in col.logs)
    went, back = link.stale_transitions()
    assert FEED in back or not link.snapshot()['channels'][FEED]['stale']


def test_operator_change_at_the_feeder_is_followed_and_local_mode_writes_nothing(
        feeder_device, links, register_map):
    srv = feeder_device(setpoint=6.0)
    link, col = links(register_map, port=srv.settings.port)
    wait_for(lambda: link.snapshot()['command']['output'] is not None, 20, 'sync')
    link.command(FEED_CMD, 6.0)
    wait_for(lambda: link.snapshot()['command']['last_written'] is not None, 3, 'write')
    srv.set_field('setpoint', 8.0)                             # changed at the feeder's panel
    wait_for(lambda: link.counters.get('readback_mismatches') >= 1, 3, 'mismatch seen')
    for _ in range(5):
        link.command(FEED_CMD, 6.0)
        time.sleep(0.1)
    # The guard followed 8.0 and ramps back down at 0.5 kg/h/s instead of jumping to 6.
    assert 7.4 <= srv.get_field('setpoint') <= 8.0
    link.set_remote(False)
    writes = link.counters.get('writes')
    srv.set_field('setpoint', 7.0)
    time.sleep(0.4)
    assert link.counters.get('writes') == writes
    assert link.snapshot()['command']['state'] == 'local'
    assert link.snapshot()['command']['output'] == pytest.approx(7.0)
    link.set_remote(True)
    link.command(FEED_CMD, 7.5)
    time.sleep(0.35)
    assert 7.0 < srv.get_field('setpoint') <= 7.2


def test_rtu_over_a_pty_pair_with_crc_errors(feeder_device, links, register_map, pty_pair):
    dev_end, bridge_end = pty_pair
    line = SerialLine(baudrate=115200, parity='N', stopbits=2)
    srv = feeder_device(RegisterServerSettings(transport='rtu', serial_port=dev_end,
                                               baudrate=115200, parity='N', stopbits=2),
                        actual=6.2)
    link, col = links(register_map, transport='rtu', serial_port=bridge_end, line=line,
                      timeout_s=0.05)
    wait_for(lambda: len(col.values()) >= 5, 20, 'RTU samples')
    assert col.values()[-1] == pytest.approx(6.2, rel=1e-6)
    assert link.settings.spacing_s == pytest.approx(1.75e-3)
    srv.set_fault('crc', count=2)
    wait_for(lambda: link.counters.get('crc_errors') == 2, 3, 'CRC errors')
    assert link.counters.get('timeouts') == 0, 'a bad CRC is counted as such'
    assert link.counters.get('failed_transactions') == 0
    link.command(FEED_CMD, 6.3)
    wait_for(lambda: srv.get_field('setpoint') == pytest.approx(6.3, abs=1e-6), 3, 'RTU write')


def test_rtu_timeout_must_cover_the_frames_at_the_baud_rate(register_map):
    slow = SerialLine(baudrate=1200, parity='E')
    with pytest.raises(DriverConfigError, match='shorter than the .* ms the frames need at 1200'):
        FeederLink(register_map, FeederLinkSettings(transport='rtu', serial_port='/dev/null',
                                                    line=slow, timeout_s=0.1),
                   on_sample=lambda s: None)
    FeederLink(register_map, FeederLinkSettings(transport='rtu', serial_port='/dev/null',
                                                line=slow, timeout_s=0.4),
               on_sample=lambda s: None)


@pytest.mark.parametrize('kwargs, match', [
    (dict(transport='udp'), 'transport must be'), (dict(transport='rtu'), 'needs serial_port'),
    (dict(retries=-1), 'retries'), (dict(timeout_s=0.0), 'timeout_s must be > 0'),
    (dict(port=0), 'port must be in'), (dict(reconnect_after_failures=0), 'reconnect_after'),
])
def test_bad_link_settings(kwargs, match):
    with pytest.raises(DriverConfigError, match=match):
        FeederLinkSettings(**kwargs)


def test_nothing_listening_is_retried_with_backoff(links, register_map):
    link, col = links(register_map, port=free_tcp_port())
    wait_for(lambda: link.counters.get('reconnect_attempts') >= 3, 5, 'retries')
    snap = link.snapshot()
    assert snap['connection']['connects'] == 0 and snap['connection']['state'] != 'connected'
    assert sum(1 for lvl, m in col.logs if 'cannot connect' in m) == 1, 'logged once'


def second_master_write(port: int, register_map, value: float) -> None:
    """A raw Modbus TCP write of the set-point register by another client (an HMI)."""
    from pymodbus.client import ModbusTcpClient
    f = register_map.field('setpoint')
    client = ModbusTcpClient('127.0.0.1', port=port, timeout=1.0)
    try:
        assert client.connect()
        rr = client.write_registers(f.address, f.encode(value), device_id=register_map.device_id)
        assert not rr.isError(), rr
    finally:
        client.close()


@pytest.mark.parametrize('transport', ['tcp', 'rtu'])
def test_out_of_bounds_foreign_set_point_is_clamped_at_once_and_ramped_back(
        transport, feeder_device, links, register_map, request, device_sampler, rate_limited):
    """25 kg/h written into the set-point register (guard [1, 12] kg/h, 0.5 kg/h/s) while the
    controller commands 10 kg/h: the register is at 12 within a poll and ramps to 10."""
    if transport == 'tcp':
        srv = feeder_device(setpoint=10.0)
        link, col = links(register_map, setpoints=True, port=srv.settings.port)

        def foreign(v: float) -> None:
            second_master_write(srv.settings.port, register_map, v)
    else:
        dev_end, bridge_end = request.getfixturevalue('pty_pair')
        srv = feeder_device(RegisterServerSettings(transport='rtu', serial_port=dev_end,
                                                   baudrate=115200, parity='N', stopbits=2),
                            setpoint=10.0)
        link, col = links(register_map, setpoints=True, transport='rtu',
                          serial_port=bridge_end, timeout_s=0.05,
                          line=SerialLine(baudrate=115200, parity='N', stopbits=2))

        def foreign(v: float) -> None:
            srv.set_field('setpoint', v)     # the feeder's own panel (one master per RTU line)
    wait_for(lambda: link.snapshot()['command']['last_written'] == 10.0, 20, 'in control')
    sampler = device_sampler(lambda: srv.get_field('setpoint'), period_s=0.005,
                             action=lambda: link.command(FEED_CMD, 10.0))
    wait_for(lambda: sampler.last() is not None, 2, 'sampling')
    t_w0 = time.monotonic()
    foreign(25.0)
    t_w1 = time.monotonic()
    wait_for(lambda: link.snapshot()['command']['foreign_value'] is not None
             or link.snapshot()['command']['foreign_episodes'] == 1, 2, 'foreign value seen')
    wait_for(lambda: link.snapshot()['command']['foreign_value'] is None and
             sampler.last() == 10.0, 12, 'back at the command')
    sampler.stop()
    t0, y, t1 = sampler.arrays(since=t_w0)
    out = np.nonzero(y > 12.0)[0]
    # The out-of-bounds value stays at most about one poll (0.1 s) plus a transaction.
    oob_s = (t1[out[-1]] - t_w0) if len(out) else 0.0
    assert oob_s < 0.4, oob_s
    # A read begun before the foreign write returned may still see the old 10 kg/h.
    first = max(out[-1] + 1 if len(out) else 0, int(np.searchsorted(t0, t_w1)))
    after = slice(first, None)
    ta0, ya, ta1 = t0[after], y[after], t1[after]
    assert ya.max() <= 12.0 and ya[0] >= 12.0 - 0.5 * 0.2 - 1e-6, 'clamped to 12 at once'
    assert np.all(np.diff(ya) <= 1e-6), 'straight back down, no overshoot'
    worst = rate_limited(ta0, ya, ta1, 0.5, 0.5 * 0.2)
    ramp_s = ta1[np.argmax(ya <= 10.0)] - ta0[0]
    assert ramp_s == pytest.approx(2.0 / 0.5, abs=1.0), ramp_s
    c = link.snapshot()['command']
    assert c['foreign_episodes'] == 1 and c['last_foreign_value'] == 25.0
    assert c['state'] == 'remote_active' and c['readback'] == 10.0
    assert link.counters.get('readback_mismatches') >= 1
    errors = [m for lvl, m in col.logs if lvl == 'error']
    assert len(errors) == 1 and 'holds 25 kg/h' in errors[0] and 'outside the bounds' in errors[0]
    assert any('follows the bridge again' in m for _, m in col.logs)
    # The read-back topic carried the device's values: 25 (if polled), 12, the ramp, 10.
    sp = [s.value for s in col.setpoints if s.received_mono >= t_w0]
    assert sp[-1] == 10.0 and max(sp) <= 25.0 and any(11.0 < v <= 12.0 for v in sp)
    print(f'\n{transport}: out-of-bounds value in the register for {oob_s * 1e3:.0f} ms '
          f'(write took {(t_w1 - t_w0) * 1e3:.0f} ms), 12 -> 10 kg/h in {ramp_s:.2f} s, '
          f'fastest mean rate over >= 2 s {worst:.3f} kg/h/s')


def test_set_point_read_back_is_published_at_every_poll(feeder_device, links, register_map):
    srv = feeder_device(setpoint=7.25)
    link, col = links(register_map, setpoints=True, port=srv.settings.port)
    wait_for(lambda: len(col.setpoints) >= 20, 20, 'set-point samples')
    sp = list(col.setpoints)
    assert {s.topic for s in sp} == {'feeder/feed_rate/setpoint'}
    assert all(s.value == 7.25 for s in sp)
    rate = np.median(np.diff([s.received_mono for s in sp]))
    assert rate == pytest.approx(0.1, abs=0.03)


# -- commands on arrival (write_on_command) ---------------------------------------------------
RTU_LINE = SerialLine(baudrate=115200, parity='N', stopbits=2)


def _feeder_on(transport: str, feeder_device, links, register_map, request, setpoint: float,
               **kwargs):
    """A feeder and a link over TCP, or RTU over a socat pty pair (115200 baud)."""
    if transport == 'tcp':
        srv = feeder_device(setpoint=setpoint)
        link, col = links(register_map, setpoints=True, port=srv.settings.port, **kwargs)
    else:
        dev_end, bridge_end = request.getfixturevalue('pty_pair')
        srv = feeder_device(RegisterServerSettings(transport='rtu', serial_port=dev_end,
                                                   baudrate=115200, parity='N', stopbits=2),
                            setpoint=setpoint)
        link, col = links(register_map, setpoints=True, transport='rtu',
                          serial_port=bridge_end, timeout_s=0.05, line=RTU_LINE, **kwargs)
    return srv, link, col


def _after_a_poll(col: Collector, timeout_s: float = 5.0) -> None:
    """Wait for a fresh set-point read-back: a poll cycle has just run."""
    with col.lock:
        n = len(col.setpoints)
    wait_for(lambda: len(col.setpoints) > n, timeout_s, 'a poll cycle')


def _time_to_reach(read, value: float, timeout_s: float) -> float | None:
    """Seconds until ``read()`` is ``value`` (float32 register) (None: not within timeout)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if abs(read() - value) < 1e-5:
            return time.monotonic() - t0
        time.sleep(0.002)
    return None


@pytest.mark.parametrize('on_arrival', [True, False])
def test_command_is_written_on_arrival_not_in_the_next_poll(feeder_device, links,
                                                            register_map, on_arrival):
    """poll_period_s = 1 s: on arrival the set-point register holds the command within
    0.2 s of command(); with write_on_command false it waits for the next poll (0.7 s)."""
    srv = feeder_device(setpoint=6.0)
    link, col = links(register_map, setpoints=True, port=srv.settings.port,
                      poll_period_s=1.0, write_on_command=on_arrival)
    wait_for(lambda: link.snapshot()['command']['output'] == pytest.approx(6.0), 20, 'sync')
    delays = []
    for target in (6.05, 6.1):      # one step each (0.5 kg/h/s over max_step_dt_s 0.2 s)
        _after_a_poll(col)
        time.sleep(0.3)
        assert link.command(FEED_CMD, target).accepted
        got = _time_to_reach(lambda: srv.get_field('setpoint'), target, 2.5)
        assert got is not None, f'{target} never written'
        delays.append(got)
    if on_arrival:
        assert max(delays) < 0.2, delays
    else:
        assert min(delays) > 0.4, delays
    assert link.counters.get('readback_mismatches') == 0


@pytest.mark.parametrize('transport', ['tcp', 'rtu'])
def test_a_command_flood_is_coalesced_and_the_latest_value_is_written(
        transport, feeder_device, links, register_map, request):
    """200 commands in 0.2 s: at most one on-arrival service (set-point read + write) per
    min_command_interval_s, one request at a time on the line (no CRC error on RTU), and
    the last command is the value in the register."""
    srv, link, col = _feeder_on(transport, feeder_device, links, register_map, request, 6.0,
                                poll_period_s=1.0)
    wait_for(lambda: link.snapshot()['command']['output'] == pytest.approx(6.0), 20, 'sync')
    _after_a_poll(col)
    c0 = link.counters.snapshot()
    t0 = time.monotonic()
    values = 6.0 + 0.0001 * np.arange(1, 201)       # 0.1 kg/h/s: inside the rate limit
    for i, v in enumerate(values):
        link.command(FEED_CMD, float(v))
        delay = t0 + 0.001 * (i + 1) - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    t_end = time.monotonic()
    got = _time_to_reach(lambda: srv.get_field('setpoint'), float(values[-1]), 0.5)
    assert got is not None and got < 0.1, got
    # The link books the write when the response is back, a little after the register.
    wait_for(lambda: link.snapshot()['command']['last_written'] == pytest.approx(values[-1]),
             1, 'write acknowledged')
    span = time.monotonic() - t0
    c1 = link.counters.snapshot()
    writes = c1['writes'] - c0['writes']
    transactions = c1['transactions'] - c0['transactions']
    allowed = span / 0.02 + 3                        # + the poll's write and slack
    assert 3 <= writes <= allowed, (writes, span)
    # Per service one read and one write; a poll (at most one here) reads its blocks too.
    assert transactions <= 2 * allowed + len(link.blocks) + 2 * (c1['retries'] - c0['retries'])
    assert c1.get('crc_errors', 0) == c0.get('crc_errors', 0)
    assert c1.get('failed_transactions', 0) == c0.get('failed_transactions', 0)
    print(f'\n{transport} flood: 200 commands in {t_end - t0:.3f} s -> {writes} writes, '
          f'{transactions} transactions; last value in the register {got * 1e3:.0f} ms after')


def test_rate_limit_holds_in_the_register_under_a_1_khz_command_stream(
        feeder_device, links, register_map, device_sampler, rate_limited):
    """A 1 kHz stream of a far command (50 kg/h, clamped to 12): served on arrival, the
    register still moves at most 0.5 kg/h/s (plus one capped step), as sampled."""
    srv = feeder_device(setpoint=6.0)
    link, col = links(register_map, port=srv.settings.port)
    wait_for(lambda: link.snapshot()['command']['output'] == pytest.approx(6.0), 20, 'sync')
    w0 = link.counters.get('writes')
    stop = threading.Event()

    def flood() -> None:
        while not stop.is_set():
            link.command(FEED_CMD, 50.0)
            time.sleep(0.001)

    th = threading.Thread(target=flood)
    sampler = device_sampler(lambda: srv.get_field('setpoint'), period_s=0.005)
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
    assert y.max() <= 12.0
    worst = rate_limited(t0, y, t1, 0.5, 0.5 * 0.2)
    assert y[-1] - 6.0 >= 0.5, 'it ramped'
    assert writes > 1.5 * span / 0.1, (writes, span)
    assert writes <= span / 0.02 + span / 0.1 + 3, (writes, span)
    print(f'\nModbus 1 kHz stream: {writes} writes in {span:.2f} s, fastest mean rate over '
          f'>= 2 s {worst:.3f} kg/h/s')


def test_a_foreign_value_just_before_a_command_is_seen_by_the_on_arrival_service(
        feeder_device, links, register_map, device_sampler, rate_limited):
    """poll_period_s = 1 s: a second master writes 8 kg/h, the controller's 6 kg/h command
    follows at once; the on-arrival read of the set-point register sees the foreign value
    (long before the next poll) and the register ramps back at 0.5 kg/h/s, no step."""
    srv = feeder_device(setpoint=6.0)
    link, col = links(register_map, setpoints=True, port=srv.settings.port,
                      poll_period_s=1.0)
    wait_for(lambda: link.snapshot()['command']['output'] == pytest.approx(6.0), 20, 'sync')
    link.command(FEED_CMD, 6.0)
    wait_for(lambda: link.snapshot()['command']['last_written'] == pytest.approx(6.0), 3,
             'in control')
    _after_a_poll(col)
    sampler = device_sampler(lambda: srv.get_field('setpoint'), period_s=0.005)
    second_master_write(srv.settings.port, register_map, 8.0)
    t_cmd = time.monotonic()
    link.command(FEED_CMD, 6.0)
    seen_s = wait_for(lambda: link.snapshot()['command']['foreign_episodes'] == 1, 2,
                      'foreign value seen')
    assert seen_s < 0.5, 'seen by the on-arrival service, not the next poll'

    def back() -> bool:
        link.command(FEED_CMD, 6.0)
        return sampler.last() == pytest.approx(6.0)

    wait_for(back, 12, 'back at the command')
    sampler.stop()
    t0, y, t1 = sampler.arrays(since=t_cmd)
    assert y.max() <= 8.0 + 1e-6 and np.all(np.diff(y) <= 1e-6), 'straight back down'
    rate_limited(t0, y, t1, 0.5, 0.5 * 0.2)
    ramp_s = t1[np.argmax(y <= 6.0 + 1e-6)] - t0[0]
    assert ramp_s >= 2.0 / 0.5 - 0.4, ramp_s          # 2 kg/h at 0.5 kg/h/s, no step
    errors = [m for lvl, m in col.logs if lvl == 'error']
    assert len(errors) == 1 and 'holds 8 kg/h' in errors[0]
