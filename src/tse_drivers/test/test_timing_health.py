"""RTU frame timing and CRC check, staleness, update rate, reconnect backoff, counters."""
from __future__ import annotations

import numpy as np
import pytest
from pymodbus.framer.rtu import FramerRTU

from tse_drivers.backoff import Backoff, BackoffSettings
from tse_drivers.bridge_stats import ConnectionHistory, Counters, LatencyWindow
from tse_drivers.interface import DriverConfigError
from tse_drivers.rtu_timing import (
    SerialLine, read_request_bytes, read_response_bytes, rtu_frame_status, write_request_bytes)
from tse_drivers.staleness import RateMeter, StalenessTracker


@pytest.mark.parametrize('baud, parity, stop, bits, char_ms, t35_ms', [
    (9600, 'E', 1, 11, 11 / 9.6, 3.5 * 11 / 9.6),     # 1.1458 ms per char, 4.01 ms gap
    (19200, 'N', 2, 11, 11 / 19.2, 3.5 * 11 / 19.2),
    (19200, 'N', 1, 10, 10 / 19.2, 3.5 * 10 / 19.2),
    (38400, 'E', 1, 11, 11 / 38.4, 1.75),              # fixed 1.75 ms above 19200 baud
    (115200, 'N', 2, 11, 11 / 115.2, 1.75),
])
def test_character_and_interframe_times(baud, parity, stop, bits, char_ms, t35_ms):
    line = SerialLine(baudrate=baud, parity=parity, stopbits=stop)
    assert line.bits_per_char == bits
    assert line.char_time_s * 1e3 == pytest.approx(char_ms)
    assert line.t3_5_s * 1e3 == pytest.approx(t35_ms)
    assert line.t1_5_s * 1e3 == pytest.approx(0.75 if baud > 19200 else 1.5 * char_ms)


def test_minimum_timeout_of_a_ten_register_read_at_9600_baud():
    line = SerialLine(baudrate=9600, parity='E')
    # request 8 bytes + response 25 bytes = 33 characters of 11 bits, plus turnaround + t3.5.
    need = line.min_timeout_s(read_request_bytes(), read_response_bytes(10), 0.02)
    assert need == pytest.approx(33 * 11 / 9600 + 0.02 + 3.5 * 11 / 9600)
    assert write_request_bytes(2) == 13


@pytest.mark.parametrize('kwargs, match', [
    (dict(baudrate=0), 'baudrate'), (dict(bytesize=7), '8 data bits'),
    (dict(parity='X'), 'parity'), (dict(stopbits=3), 'stopbits'),
])
def test_bad_serial_lines(kwargs, match):
    with pytest.raises(DriverConfigError, match=match):
        SerialLine(**kwargs)


def _frame(body: bytes) -> bytes:
    return body + FramerRTU.compute_CRC(body).to_bytes(2, 'big')


def test_rtu_frame_status():
    ok = _frame(bytes([1, 3, 4, 0, 1, 0, 2]))          # read of 2 registers: 9 bytes
    assert rtu_frame_status(ok, 9) == 'ok'
    assert rtu_frame_status(ok[:6], 9) == 'incomplete'
    bad = ok[:-1] + bytes([ok[-1] ^ 0xFF])
    assert rtu_frame_status(bad, 9) == 'crc_error'
    exc = _frame(bytes([1, 0x83, 6]))                   # exception response: 5 bytes
    assert rtu_frame_status(exc, 9) == 'ok'
    assert rtu_frame_status(exc[:-1] + b'\x00', 9) == 'crc_error'


def test_staleness_per_channel_and_transitions():
    s = StalenessTracker({'a': 1.0, 'b': 0.5}, start=0.0)
    assert s.stale_names(0.4) == []
    assert s.stale_names(0.6) == ['b']                  # never updated, grace passed
    s.mark('a', 0.5)
    s.mark('b', 0.7)
    assert s.age('a', 1.0) == pytest.approx(0.5) and s.age('b', 0.9) == pytest.approx(0.2)
    assert s.transitions(1.0) == ([], [])
    assert s.transitions(1.25) == (['b'], [])
    assert s.transitions(1.4) == ([], [])              # reported once
    assert s.transitions(1.6) == (['a'], [])
    s.mark('b', 1.7)
    assert s.transitions(1.7) == ([], ['b'])
    with pytest.raises(KeyError):
        s.mark('c', 1.0)
    with pytest.raises(DriverConfigError, match='stale timeout of a'):
        StalenessTracker({'a': 0.0}, 0.0)


def test_rate_meter_counts_a_sliding_window():
    r = RateMeter(2.0)
    r.mark_many(0.1 * k for k in range(1, 41))          # 10 Hz for 4 s
    assert r.rate_hz(4.0) == pytest.approx(10.0, abs=0.5)
    assert r.rate_hz(7.0) == 0.0


def test_backoff_schedule_without_jitter():
    b = Backoff(BackoffSettings(initial_s=0.5, factor=2.0, max_s=2.0, jitter=0.0),
                np.random.default_rng(1))
    assert [b.next_delay() for _ in range(5)] == [0.5, 1.0, 2.0, 2.0, 2.0]
    b.reset()
    assert b.next_delay() == 0.5 and b.attempts == 1
    assert b.nominal_delay(10_000) == 2.0


def test_backoff_jitter_stays_in_its_band_and_is_seeded():
    s = BackoffSettings(initial_s=1.0, factor=1.0, max_s=1.0, jitter=0.2)
    d1 = [Backoff(s, np.random.default_rng(7)).next_delay() for _ in range(1)]
    b = Backoff(s, np.random.default_rng(7))
    d = np.array([b.next_delay() for _ in range(500)])
    assert d.min() >= 0.8 and d.max() <= 1.2 and d.std() > 0.05
    assert d[0] == d1[0]


@pytest.mark.parametrize('kwargs, match', [
    (dict(initial_s=0.0), 'initial_s'), (dict(factor=0.5), 'factor'),
    (dict(initial_s=2.0, max_s=1.0), 'max_s'), (dict(jitter=1.0), 'jitter'),
])
def test_bad_backoff_settings(kwargs, match):
    with pytest.raises(DriverConfigError, match=match):
        BackoffSettings(**kwargs)


def test_connection_history_measures_outages():
    h = ConnectionHistory(0.0)
    h.set_state('connected', 1.0)
    h.set_state('backoff', 5.0, error='ConnectionError: gone')
    snap = h.snapshot(6.5)
    assert snap['outages'] == 1 and snap['current_outage_s'] == pytest.approx(1.5)
    h.set_state('connecting', 7.0)
    h.set_state('connected', 8.0)
    snap = h.snapshot(9.0)
    assert snap['connects'] == 2 and snap['last_outage_s'] == pytest.approx(3.0)
    assert snap['current_outage_s'] is None and snap['last_error'] == 'ConnectionError: gone'


def test_counters_and_latency_window():
    c = Counters(('a',))
    c.incr('a')
    c.incr('b', 3)
    assert c.snapshot() == {'a': 1, 'b': 3}
    w = LatencyWindow(size=100)
    assert w.percentile_ms(99.0) is None
    for k in range(200):
        w.add(k * 1e-3)
    assert len(w) == 100
    assert w.percentile_ms(50.0) == pytest.approx(149.5)
