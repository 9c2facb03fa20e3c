#!/usr/bin/env python3
"""A stalled reader against a 50x-rate publisher: how late samples arrive after the stall.

A publisher process sends ``std_msgs/Float64`` on ``--topics`` topics at ``--rate-hz`` each
(16 x 500 Hz is the simulator at 50x: 13 measurements, two held set-points, the clock), with
the simulator's QoS (reliable, KEEP_LAST 1000). A reader process takes every message with
``take_message`` (as the recorder) and keeps each one's two DDS stamps: the writer's source
time and the reader's reception time. The bench stops the reader with SIGSTOP for
``--stall-ms`` every ``--every-s`` (a process descheduled on a loaded host, or blocked on a
disk write) and lets it go with SIGCONT.

What it reports, per profile and stall length: the DDS latency (reception - source) of all
samples, and the worst latency of a sample *sent after the reader was let go* (20 ms to
500 ms after SIGCONT). With nothing lost that one is a few ms; when the reader's shared-memory
port overflowed during the stall, the samples lost in it are repaired by reliable DDS only
after the writer's next heartbeat, and every later sample of that topic waits behind them
(in-order delivery): that latency then reaches seconds.

``--profile`` runs the shipped loopback profile (``shipped``), the same without its
``port_queue_capacity`` (``fastdds_default_port``: Fast DDS's default of 512 messages), or a
file. The bench computes no verdict; ``test/test_dds_profile.py`` holds the shipped profile to
a bound.

Usage::

    .venv/bin/python bench/bench_dds_stall.py [--profile shipped,fastdds_default_port]
        [--stall-ms 150,500] [--stalls 8] [--every-s 1.0] [--topics 16] [--rate-hz 500]
        [--results-dir docs/results]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ['StallRun', 'profile_without_port_capacity', 'profile_file', 'run_stall',
           'latency_after_stalls', 'main']

#: Samples sent this long after SIGCONT are taken as "sent after the stall" (the reader needs
#: a moment to be scheduled again).
AFTER_STALL_FROM_S = 0.02
AFTER_STALL_TO_S = 0.5
PORT_CAPACITY_RE = re.compile(r'\s*<port_queue_capacity>\d+</port_queue_capacity>\n')


@dataclass
class StallRun:
    """One run: the stall windows (wall s) and every received sample's two stamps (s)."""

    profile: str
    stall_ms: float
    published_per_topic: int
    received_per_topic: list[int]
    stalls: list[tuple[float, float]]
    source_s: np.ndarray
    received_s: np.ndarray

    def figures(self) -> dict[str, Any]:
        lat_ms = (self.received_s - self.source_s) * 1e3
        after = latency_after_stalls(self.stalls, self.source_s, self.received_s)
        return {
            'profile': self.profile, 'stall_ms': self.stall_ms, 'stalls': len(self.stalls),
            'sent': self.published_per_topic * len(self.received_per_topic),
            'received': int(sum(self.received_per_topic)),
            'latency_p50_ms': round(float(np.percentile(lat_ms, 50)), 3) if lat_ms.size else None,
            'latency_p99_ms': round(float(np.percentile(lat_ms, 99)), 3) if lat_ms.size else None,
            'latency_max_ms': round(float(lat_ms.max()), 3) if lat_ms.size else None,
            'after_stall_worst_ms': [round(x, 3) for x in after],
            'after_stall_max_ms': round(max(after), 3) if after else None,
            'stalls_with_a_late_sample': int(sum(1 for x in after if x > 50.0))}


def latency_after_stalls(stalls: list[tuple[float, float]], source_s: np.ndarray,
                         received_s: np.ndarray) -> list[float]:
    """Per stall, the worst latency (ms) of a sample sent 20-500 ms after the reader resumed.

    A stall with no such sample gives 0.
    """
    out = []
    for _, resumed in stalls:
        sel = (source_s >= resumed + AFTER_STALL_FROM_S) & (source_s <= resumed + AFTER_STALL_TO_S)
        out.append(float(((received_s[sel] - source_s[sel]) * 1e3).max()) if sel.any() else 0.0)
    return out


def profile_without_port_capacity(text: str) -> str:
    """The profile's XML with its SHM ``port_queue_capacity`` removed (Fast DDS's default)."""
    out, n = PORT_CAPACITY_RE.subn('\n', text)
    if n != 1:
        raise ValueError(f'expected one <port_queue_capacity> in the profile, found {n}')
    return out


def profile_file(name: str, scratch: Path) -> Path:
    """``shipped``, ``fastdds_default_port`` (written into ``scratch``) or a path."""
    from tse_bringup.middleware import loopback_profile_path
    shipped = loopback_profile_path()
    if name == 'shipped':
        return shipped
    if name == 'fastdds_default_port':
        path = scratch / 'fastdds_default_port.xml'
        path.write_text(profile_without_port_capacity(shipped.read_text(encoding='utf-8')),
                        encoding='utf-8')
        return path
    path = Path(name)
    if not path.is_file():
        raise FileNotFoundError(f'profile {name}: not shipped, fastdds_default_port or a file')
    return path


def _publisher(topics: int, rate_hz: float, duration_s: float) -> int:
    import rclpy
    from std_msgs.msg import Float64
    from tse_bringup.qos import MEASUREMENT_PUB_QOS
    rclpy.init()
    node = rclpy.create_node('bench_dds_stall_pub')
    pubs = [node.create_publisher(Float64, f'/bench_dds_stall/t{i}', MEASUREMENT_PUB_QOS)
            for i in range(topics)]
    deadline = time.monotonic() + 30.0
    while any(p.get_subscription_count() == 0 for p in pubs):
        if time.monotonic() > deadline:
            print('no reader matched within 30 s', file=sys.stderr, flush=True)
            return 1
        time.sleep(0.01)
    print('matched', flush=True)
    start = time.monotonic()
    k = 0
    msg = Float64(data=0.0)
    while time.monotonic() - start < duration_s:
        for p in pubs:
            p.publish(msg)
        k += 1
        wait = start + k / rate_hz - time.monotonic()
        if wait > 0:
            time.sleep(wait)
    print(json.dumps({'published_per_topic': k}), flush=True)
    sys.stdin.readline()          # keep the writers (and their repairs) until told
    node.destroy_node()
    rclpy.shutdown()
    return 0


def _reader(topics: int, out: str) -> int:
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Float64
    rclpy.init()
    node = rclpy.create_node('bench_dds_stall_reader')
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                     reliability=ReliabilityPolicy.RELIABLE)     # as the recorder
    subs = [node.create_subscription(Float64, f'/bench_dds_stall/t{i}', lambda _m: None, qos)
            for i in range(topics)]
    stamps: list[list[tuple[int, int]]] = [[] for _ in range(topics)]
    stop: list[int] = []
    signal.signal(signal.SIGTERM, lambda *_a: stop.append(1))
    print('ready', flush=True)
    while not stop:
        took = False
        for i, sub in enumerate(subs):
            while True:
                with sub.handle:
                    got = sub.handle.take_message(Float64, False)
                if got is None:
                    break
                took = True
                stamps[i].append((got[1]['source_timestamp'], got[1]['received_timestamp']))
        if not took:
            time.sleep(0.0005)
    Path(out).write_text(json.dumps(stamps), encoding='utf-8')
    node.destroy_node()
    rclpy.shutdown()
    return 0


def run_stall(profile: Path, label: str, domain_id: int, stall_ms: float, n_stalls: int,
              every_s: float = 1.0, topics: int = 16, rate_hz: float = 500.0,
              drain_s: float = 3.5) -> StallRun:
    """Publisher and reader in their own processes over ``profile``; ``n_stalls`` stalls.

    ``drain_s``: how long the writers stay up after the last sample, so that repairs that
    wait for a heartbeat (3 s by default) still arrive and are counted as late, not lost.
    """
    from tse_bringup.middleware import PROFILE_ENV, middleware_env
    env = middleware_env(domain_id=domain_id)
    env[PROFILE_ENV] = str(profile)
    duration_s = 1.0 + n_stalls * (stall_ms / 1e3 + every_s) + 0.5
    me = str(Path(__file__).resolve())
    with tempfile.TemporaryDirectory(prefix='bench_dds_stall_') as tmp:
        out = str(Path(tmp) / 'stamps.json')
        reader = subprocess.Popen([sys.executable, me, '--role', 'reader', '--topics',
                                   str(topics), '--out', out], env=env, stdout=subprocess.PIPE,
                                  text=True)
        pub = subprocess.Popen([sys.executable, me, '--role', 'publisher', '--topics',
                                str(topics), '--rate-hz', str(rate_hz), '--duration-s',
                                str(duration_s)], env=env, stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True)
        try:
            if reader.stdout.readline().strip() != 'ready':
                raise RuntimeError('reader did not start')
            if pub.stdout.readline().strip() != 'matched':
                raise RuntimeError('publisher found no reader')
            time.sleep(1.0)       # the stalls are placed on the wall clock, not a ROS event
            stalls = []
            for _ in range(n_stalls):
                stopped = time.time()
                os.kill(reader.pid, signal.SIGSTOP)
                time.sleep(stall_ms / 1e3)
                os.kill(reader.pid, signal.SIGCONT)
                stalls.append((stopped, time.time()))
                time.sleep(every_s)
            published = json.loads(pub.stdout.readline())['published_per_topic']
            time.sleep(drain_s)
            reader.send_signal(signal.SIGTERM)
            reader.wait(30.0)
            pub.stdin.write('\n')
            pub.stdin.flush()
            pub.wait(30.0)
            stamps = json.loads(Path(out).read_text(encoding='utf-8'))
        finally:
            for proc in (reader, pub):
                if proc.poll() is None:
                    os.kill(proc.pid, signal.SIGCONT)
                    proc.kill()
                    proc.wait()
    src = np.array([s for topic in stamps for s, _ in topic], dtype=float) * 1e-9
    rcv = np.array([r for topic in stamps for _, r in topic], dtype=float) * 1e-9
    return StallRun(label, stall_ms, published, [len(t) for t in stamps], stalls, src, rcv)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--profile', default='shipped,fastdds_default_port',
                   help='comma-separated: shipped, fastdds_default_port or XML files')
    p.add_argument('--stall-ms', default='150,500', help='comma-separated stall lengths (ms)')
    p.add_argument('--stalls', type=int, default=8, help='stalls per run')
    p.add_argument('--every-s', type=float, default=1.0, help='time between stalls (s)')
    p.add_argument('--topics', type=int, default=16)
    p.add_argument('--rate-hz', type=float, default=500.0, help='samples per topic per s')
    p.add_argument('--domain-id', type=int, help='ROS_DOMAIN_ID (default: a free one)')
    p.add_argument('--results-dir', default='',
                   help="write dds_stall.md/.json here (e.g. docs/results; '' = do not)")
    p.add_argument('--role', choices=('publisher', 'reader'), help=argparse.SUPPRESS)
    p.add_argument('--duration-s', type=float, help=argparse.SUPPRESS)
    p.add_argument('--out', help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.role == 'publisher':
        return _publisher(args.topics, args.rate_hz, args.duration_s)
    if args.role == 'reader':
        return _reader(args.topics, args.out)

    from tse_bringup.results_page import ResultsPage
    from tse_bringup.testing.ros_processes import claim_domain_id
    lease = claim_domain_id(1, 101) if args.domain_id is None else None
    domain = args.domain_id if lease is None else lease.domain_id
    page = ResultsPage(
        'dds_stall', 'A stalled reader against a 50x-rate publisher: latency after the stall',
        note=f'Per profile and stall length one run: {args.topics} topics x '
             f'{args.rate_hz:g} Hz of `std_msgs/Float64` (the simulator at 50x) from one '
             'process, reliable KEEP_LAST 1000 (the simulator\'s QoS); a reader process (depth '
             f'5000, `take_message`, as the recorder) stopped with SIGSTOP for the stall, '
             f'{args.stalls} times, {args.every_s:g} s apart. Latency: DDS reception stamp - '
             'source stamp. After the stall: the worst latency of a sample sent 20-500 ms after '
             'SIGCONT, per stall (the largest is shown); a few ms when nothing was lost. '
             '`fastdds_default_port`: the shipped profile without its `port_queue_capacity` '
             '(Fast DDS default 512). The bench computes no verdict.')
    header = ['profile', 'stall ms', 'sent', 'received', 'latency p50 ms', 'p99 ms', 'max ms',
              'worst after a stall ms', 'stalls with a sample > 50 ms late after it']
    rows, runs = [], []
    print('# ' + ' | '.join(header), flush=True)
    try:
        with tempfile.TemporaryDirectory(prefix='bench_dds_stall_profiles_') as scratch:
            for name in args.profile.split(','):
                path = profile_file(name, Path(scratch))
                for stall_ms in (float(x) for x in args.stall_ms.split(',')):
                    f = run_stall(path, name, domain, stall_ms, args.stalls, args.every_s,
                                  args.topics, args.rate_hz).figures()
                    row = [f['profile'], f['stall_ms'], f['sent'], f['received'],
                           f['latency_p50_ms'], f['latency_p99_ms'], f['latency_max_ms'],
                           f['after_stall_max_ms'],
                           f"{f['stalls_with_a_late_sample']} of {f['stalls']}"]
                    print('  ' + ' | '.join(str(x) for x in row), flush=True)
                    rows.append(row)
                    runs.append(f)
    finally:
        if lease is not None:
            lease.release()
    page.table(header, rows)
    if args.results_dir:
        print(f'wrote {page.write(args.results_dir, data=runs)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
