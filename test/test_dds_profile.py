"""The shipped Fast DDS profile keeps a stalled reader's samples: nothing waits for repair.

A reader process stopped for 300 ms while 16 topics arrive at 500 Hz each (the simulator at
50x) has 2400 samples queued for it. In Fast DDS's default shared-memory port (512 messages)
most are lost; reliable DDS repairs them after a writer heartbeat and delivers every later
sample of the topic behind them, so samples sent well after the stall arrive hundreds of ms
to seconds late. The shipped port (16384) holds them. Both profiles are run, so the bound is
shown to fail where the port is too small. Real processes over real DDS
(``bench/bench_dds_stall.py``'s core).
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / 'bench' / 'bench_dds_stall.py'
STALL_MS = 300.0
STALLS = 5
#: A sample sent 20-500 ms after the reader resumed arrives within this (ms): the reader's
#: own catching up on a loaded host, far below a heartbeat repair.
AFTER_STALL_BOUND_MS = 200.0

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def bench():
    spec = importlib.util.spec_from_file_location('bench_dds_stall', BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules['bench_dds_stall'] = mod
    spec.loader.exec_module(mod)
    yield mod
    sys.modules.pop('bench_dds_stall', None)


def test_profile_without_the_port_setting_is_the_shipped_one_minus_that_line(bench):
    from tse_bringup.middleware import loopback_profile_path
    shipped = loopback_profile_path().read_text(encoding='utf-8')
    default = bench.profile_without_port_capacity(shipped)
    assert '<port_queue_capacity>16384</port_queue_capacity>' in shipped
    assert 'port_queue_capacity>' not in default.split('-->', 1)[1]
    assert default.count('\n') == shipped.count('\n') - 1
    with pytest.raises(ValueError, match='found 0'):
        bench.profile_without_port_capacity(default)


def test_a_stalled_reader_gets_later_samples_on_time_with_the_shipped_port(bench, domain_id,
                                                                            tmp_path):
    shipped = bench.run_stall(bench.profile_file('shipped', tmp_path), 'shipped', domain_id,
                              STALL_MS, STALLS).figures()
    assert shipped['received'] == shipped['sent'], shipped
    assert shipped['after_stall_max_ms'] < AFTER_STALL_BOUND_MS, shipped
    small = bench.run_stall(bench.profile_file('fastdds_default_port', tmp_path),
                            'fastdds_default_port', domain_id, STALL_MS, STALLS).figures()
    # the same check on the default port: samples lost in the stall, repaired late (or never)
    assert (small['after_stall_max_ms'] > AFTER_STALL_BOUND_MS
            or small['received'] < small['sent']), small


def test_latency_after_stalls_takes_only_samples_sent_after_the_resume(bench):
    import numpy as np
    stalls = [(10.0, 10.3), (20.0, 20.3)]
    src = np.array([10.1, 10.31, 10.4, 20.35, 21.0])
    rcv = np.array([10.3, 10.311, 10.9, 20.351, 21.5])
    # 10.1 was sent during the stall, 10.31 too soon after it, 21.0 too late: not counted
    assert bench.latency_after_stalls(stalls, src, rcv) == pytest.approx([500.0, 1.0])
    assert bench.latency_after_stalls([(30.0, 30.1)], src, rcv) == [0.0]
