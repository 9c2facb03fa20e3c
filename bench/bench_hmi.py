#!/usr/bin/env python3
"""Operator station bench: sensor -> screen latency, HMI node CPU and RSS, page JS heap.

A bench-side publisher sends ``--signals`` catalogue topics at 10 Hz (die/melt_temperature
carries a sequence number in its value); the HMI node runs as its own process; ``--clients``
headless Chromium tabs (each its own browser context, so its own session and WebSocket) show
the Overview (trend window 1 min, kept up to date in the background). Each tab records
``Date.now()`` when it has written a new T_m into the table; latency = that time - the
publication time (same machine clock). The JS heap baseline is taken after the warm-up, when
the trend window is full; memory that grows beyond it is a leak.

Targets: latency p99 < 200 ms at 10 Hz with 3 clients; node CPU < 15 % of one core with 3
clients and 20 signals at 10 Hz; over ``--duration 3600`` the page's JS heap (after a forced
GC, over the DevTools protocol) grows < 20 %.

    .venv/bin/python bench/bench_hmi.py --duration 180 [--results-dir DIR]

With ``--results-dir docs/results`` it also writes ``hmi.md`` and ``hmi.json`` there
(:mod:`tse_bringup.results_page`).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _cpu_s(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _rss_mib(pid: int) -> float:
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--duration', type=float, default=120.0, help='measured seconds (soak: 3600)')
    ap.add_argument('--clients', type=int, default=3)
    ap.add_argument('--signals', type=int, default=20)
    ap.add_argument('--rate', type=float, default=10.0, help='publication rate, Hz')
    ap.add_argument('--warmup', type=float, default=65.0,
                    help='seconds before measuring: the pages\' 1-min trend window fills, so '
                    'the JS heap baseline holds a full window')
    ap.add_argument('--results-dir', default='',
                    help="write hmi.md/.json here (e.g. docs/results; '' = do not)")
    args = ap.parse_args()
    from tse_bringup.results_page import ResultsPage
    rpage = ResultsPage(
        'hmi', 'Operator station: sensor -> screen latency, HMI node CPU and memory',
        note=f'One run: {args.signals} catalogue signals published at {args.rate:g} Hz by the '
             f'bench (die/melt_temperature carries a sequence number), the HMI node in its own '
             f'process, {args.clients} headless Chromium tabs (own contexts and WebSockets) on '
             f'the Overview with a 1-min trend window; {args.warmup:g} s warm-up, then '
             f'{args.duration:g} s measured. Latency = time the tab wrote the new T_m into the '
             'table - publication time (same clock). CPU: HMI node user+system time over the '
             'measured window, % of one core. JS heap of the first tab after a forced GC, at '
             'the start and end of the measured window. Targets: latency p99 < 200 ms at 10 Hz '
             'with 3 clients; node CPU < 15 % of one core with 3 clients and 20 signals at '
             '10 Hz; JS heap growth < 20 % over `--duration 3600`.')

    os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
    from std_msgs.msg import Float64

    from tse_bringup.testing.ros_processes import (NodeSubprocess, TestNode, claim_domain_id,
                                                   wait_until)
    from tse_hmi.auth import UserStore
    from tse_hmi.cdp import Chromium
    from tse_hmi.signals import CATALOGUE

    tmp = Path(tempfile.mkdtemp(prefix='bench_hmi_'))
    users = UserStore(tmp / 'users.json')
    users.add('bench', 'bench-password', 'viewer')
    topics = ['die/melt_temperature'] + [s.topic for s in CATALOGUE
                                         if s.topic != 'die/melt_temperature']
    topics = topics[:args.signals]
    plausible = {s.topic: (s.lo + s.hi) / 2 for s in CATALOGUE}
    lease = claim_domain_id(90, 101)
    hmi = NodeSubprocess('tse_hmi.hmi_node', lease.domain_id, params={
        'users_file': str(tmp / 'users.json'), 'port': 0, 'port_file': str(tmp / 'port'),
        'audit_file': str(tmp / 'audit.jsonl'), 'lines': ['/tse']})
    test = TestNode(lease.domain_id, 'bench_publisher')
    pubs = {t: test.node.create_publisher(Float64, '/tse/' + t, 10) for t in topics}
    browser = None
    sent: dict[int, float] = {}
    seq = 0
    try:
        wait_until(lambda: (tmp / 'port').exists() or hmi.popen.poll() is not None, 30.0)
        if hmi.popen.poll() is not None:
            print(hmi.output(), file=sys.stderr)
            return 1
        url = f'http://127.0.0.1:{int((tmp / "port").read_text())}/'
        browser = Chromium()
        pages = []
        for _ in range(args.clients):
            page = browser.new_page()
            page.navigate(url)
            page.wait_for("!document.getElementById('login-view').classList.contains('hidden')",
                          15.0)
            page.fill('user', 'bench')
            page.fill('password', 'bench-password')
            page.click('login-btn')
            page.wait_for("!document.getElementById('app-view').classList.contains('hidden')",
                          15.0)
            page.evaluate("document.getElementById('window').value = '60'; "
                          "document.getElementById('window').dispatchEvent(new Event('change'))")
            pages.append(page)

        period = 1.0 / args.rate
        next_t = time.monotonic()
        latencies: list[float] = []
        heap: list[tuple[float, int]] = []
        heap_mid: list[tuple[float, int]] = []
        rss: list[tuple[float, float]] = []
        phase_end = time.monotonic() + args.warmup
        measuring = False
        cpu0 = wall0 = 0.0
        last_pull = time.monotonic()
        end = None

        def pull() -> None:
            for page in pages:
                seen = page.evaluate('window.__hmi.seen.splice(0)') or []
                if not measuring:
                    continue
                for value, t_ms in seen:
                    k = int(round((value - 200.0) * 1000.0))
                    if k in sent:
                        latencies.append(t_ms / 1000.0 - sent[k])
            for k in [k for k in sent if k < seq - 200]:
                del sent[k]

        while True:
            now = time.monotonic()
            if now >= next_t:
                seq += 1
                stamp = time.time()
                for t, pub in pubs.items():
                    v = 200.0 + seq * 1e-3 if t == 'die/melt_temperature' else plausible[t]
                    pub.publish(Float64(data=v))
                sent[seq] = stamp
                next_t += period
                if next_t < now:
                    next_t = now + period
            if now - last_pull > 2.0:
                pull()
                last_pull = now
                if measuring and now - rss[-1][0] > 30.0:
                    # no forced GC while measuring latency (it would pause that page)
                    heap_mid.append((now, pages[0].js_heap_bytes(gc=False)))
                    rss.append((now, _rss_mib(hmi.pid)))
                    recent = np.array(latencies[-3000:]) * 1e3     # the last ~100 s
                    p99 = float(np.percentile(recent, 99)) if recent.size else math.nan
                    print(f'  {now - (end - args.duration):6.0f} / {args.duration:g} s: '
                          f'{len(latencies)} latency samples, recent p99 {p99:.1f} ms, node '
                          f'RSS {rss[-1][1]:.1f} MiB, page heap '
                          f'{heap_mid[-1][1] / 2**20:.2f} MiB (no GC)', flush=True)
            if not measuring and now >= phase_end:
                pull()
                measuring = True
                cpu0, wall0 = _cpu_s(hmi.pid), time.monotonic()
                heap.append((now, pages[0].js_heap_bytes()))
                rss.append((now, _rss_mib(hmi.pid)))
                end = now + args.duration
            if measuring and now >= end:
                break
            time.sleep(max(0.0, min(next_t - time.monotonic(), 0.01)))
        cpu = (_cpu_s(hmi.pid) - cpu0) / (time.monotonic() - wall0)
        pull()
        heap.append((time.monotonic(), pages[0].js_heap_bytes()))
        rss.append((time.monotonic(), _rss_mib(hmi.pid)))
        lat = np.array(latencies) * 1e3
        load = os.getloadavg()[0]
        result = {
            'duration_s': args.duration, 'clients': args.clients, 'signals': len(topics),
            'rate_hz': args.rate, 'samples_seen': int(lat.size),
            'expected_samples': int(args.duration * args.rate * args.clients),
            'latency_ms_p50': round(float(np.percentile(lat, 50)), 1),
            'latency_ms_p99': round(float(np.percentile(lat, 99)), 1),
            'latency_ms_max': round(float(lat.max()), 1),
            'hmi_cpu_percent_of_one_core': round(100.0 * cpu, 1),
            'hmi_rss_mib_start_end': [round(rss[0][1], 1), round(rss[-1][1], 1)],
            'js_heap_mib_start_end': [round(heap[0][1] / 2 ** 20, 2),
                                      round(heap[-1][1] / 2 ** 20, 2)],
            'js_heap_growth_percent': round(100.0 * (heap[-1][1] / heap[0][1] - 1.0), 1),
            'js_heap_mib_max_without_gc': round(max([h for _, h in heap_mid] + [heap[-1][1]])
                                                / 2 ** 20, 2),
            'load_average_1min': round(load, 2),
        }
        print(json.dumps(result, indent=1))
        print(f'sensor -> screen latency p50 / p99 / max: {result["latency_ms_p50"]} / '
              f'{result["latency_ms_p99"]} / {result["latency_ms_max"]} ms '
              f'({lat.size} samples, {args.clients} clients; target p99 < 200 ms)')
        print(f'HMI node CPU: {result["hmi_cpu_percent_of_one_core"]} % of one core '
              f'({len(topics)} signals at {args.rate:g} Hz; target < 15 %)')
        print(f'HMI node RSS: {result["hmi_rss_mib_start_end"][0]} -> '
              f'{result["hmi_rss_mib_start_end"][1]} MiB; page JS heap: '
              f'{result["js_heap_mib_start_end"][0]} -> {result["js_heap_mib_start_end"][1]} '
              f'MiB ({result["js_heap_growth_percent"]:+} %; target < 20 % over 1 h)')
        if args.results_dir:
            r = result
            rpage.table(['quantity', 'value', 'target'], [
                ['sensor -> screen latency p50 / p99 / max (ms)',
                 f'{r["latency_ms_p50"]} / {r["latency_ms_p99"]} / {r["latency_ms_max"]}',
                 'p99 < 200 ms at 10 Hz with 3 clients'],
                ['latency samples seen / expected',
                 f'{r["samples_seen"]} / {r["expected_samples"]}', ''],
                ['HMI node CPU (% of one core)', f'{r["hmi_cpu_percent_of_one_core"]}',
                 '< 15 % with 3 clients and 20 signals at 10 Hz'],
                ['HMI node RSS start -> end (MiB)',
                 f'{r["hmi_rss_mib_start_end"][0]} -> {r["hmi_rss_mib_start_end"][1]}', ''],
                ['page JS heap start -> end (MiB, after GC)',
                 f'{r["js_heap_mib_start_end"][0]} -> {r["js_heap_mib_start_end"][1]}', ''],
                ['page JS heap growth (%)', f'{r["js_heap_growth_percent"]:+}',
                 '< 20 % over 1 h'],
                ['page JS heap max without GC (MiB)', f'{r["js_heap_mib_max_without_gc"]}', ''],
                ['load average (1 min) at the end', f'{r["load_average_1min"]}', ''],
            ], caption=f'{r["clients"]} clients, {r["signals"]} signals at {r["rate_hz"]:g} Hz, '
                       f'{r["duration_s"]:g} s measured. The bench prints the targets and '
                       'computes no verdict.')
            print(f'results: {rpage.write(args.results_dir, result)}')
        return 0
    finally:
        if browser is not None:
            browser.close()
        test.close()
        hmi.stop()
        lease.release()


if __name__ == '__main__':
    sys.exit(main())
