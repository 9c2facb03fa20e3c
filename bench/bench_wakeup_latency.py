"""How long this machine keeps a waiting thread from running: wake-up latency and steal time.

Run: .venv/bin/python bench/bench_wakeup_latency.py [--seconds S] [--busy N] [--priority P]
     [--results-dir DIR]

A thread sleeps 1 ms at a time and measures how late it woke (the overshoot), once under the
normal policy and once under ``SCHED_FIFO`` at ``--priority`` (default 99: nothing in this
machine's own scheduler may delay it), while ``--busy`` processes (``while True: pass``,
started and stopped by the bench) keep every core occupied. Around each sleep it reads the
``steal`` column of ``/proc/stat`` (time the hypervisor ran something else on this vCPU,
USER_HZ = 10 ms resolution): a long wake-up with steal inside it was the host's doing, not
this kernel's.

Why it matters here: at 50x real time 1 s of sim time is 20 ms of wall time, so a stall of
20 ms anywhere between the controller's publication and the simulator's next step makes a
command late by the run's ``command_delivery`` rule. Prints the table and, with
``--results-dir docs/results``, writes ``wakeup_latency.md`` / ``.json``.
"""
from __future__ import annotations

import argparse
import os
import time
from dataclasses import dataclass

import numpy as np

from tse_bringup.results_page import ResultsPage
from tse_bringup.testing.busy_load import start_busy, stop_busy

SLEEP_S = 0.001
THRESHOLDS_MS = (5.0, 20.0)     # 20 ms: 1 s of sim time at 50x
USER_HZ = os.sysconf('SC_CLK_TCK')


def read_steal_ticks() -> int:
    """Steal time of all CPUs so far, in USER_HZ ticks (the 8th field of ``/proc/stat``)."""
    with open('/proc/stat') as f:
        return int(f.readline().split()[8])


@dataclass
class LatencyRun:
    """Overshoot of every 1 ms sleep (s) and the steal ticks seen across it."""
    policy: str
    overshoot_s: np.ndarray
    steal_ticks: np.ndarray

    def row(self) -> list:
        o_ms = self.overshoot_s * 1e3
        cells: list = [self.policy, o_ms.size, round(float(np.percentile(o_ms, 50)), 3),
                       round(float(np.percentile(o_ms, 99)), 3),
                       round(float(np.percentile(o_ms, 99.99)), 3), round(float(o_ms.max()), 2)]
        for thr in THRESHOLDS_MS:
            long_ = o_ms > thr
            cells += [int(long_.sum()), int((long_ & (self.steal_ticks > 0)).sum())]
        cells.append(int(self.steal_ticks.sum()))
        return cells


def measure(policy: str, seconds: float, priority: int) -> LatencyRun:
    """Sleep 1 ms at a time for ``seconds`` under ``policy`` ('normal' or 'fifo')."""
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    if policy == 'fifo':
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    over, steal = [], []
    try:
        end = time.monotonic() + seconds
        s0 = read_steal_ticks()
        while True:
            t0 = time.monotonic()
            if t0 >= end:
                break
            time.sleep(SLEEP_S)
            t1 = time.monotonic()
            s1 = read_steal_ticks()
            over.append(t1 - t0 - SLEEP_S)
            steal.append(s1 - s0)
            s0 = s1
    finally:
        os.sched_setscheduler(0, before[0], before[1])
    return LatencyRun(policy if policy == 'normal' else f'SCHED_FIFO {priority}',
                      np.asarray(over), np.asarray(steal))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--seconds', type=float, default=120.0, help='per policy (s)')
    ap.add_argument('--busy', type=int, default=2, help='busy processes beside the probe')
    ap.add_argument('--priority', type=int, default=99, help='SCHED_FIFO priority (1-99)')
    ap.add_argument('--results-dir', default='',
                    help="write wakeup_latency.md/.json here (e.g. docs/results; '' = do not)")
    args = ap.parse_args()
    page = ResultsPage(
        'wakeup_latency', 'Wake-up latency of a 1 ms sleep beside busy processes',
        note=(f'{args.busy} `while True: pass` processes beside the probe; {args.seconds:g} s '
              'per policy. Overshoot = how late the thread woke after a 1 ms sleep. "with '
              'steal" = the long wake-ups across which `/proc/stat` counted steal time (the '
              'hypervisor ran something else on the vCPU; 10 ms resolution, so a short '
              'stolen stall can show none). 20 ms = 1 s of sim time at 50x.'))
    busy = start_busy(args.busy)
    try:
        time.sleep(1.0)       # let the busy processes reach their cores
        runs = [measure('normal', args.seconds, args.priority),
                measure('fifo', args.seconds, args.priority)]
        load = os.getloadavg()
    finally:
        stop_busy(busy)
    header = ['policy', 'sleeps', 'p50 (ms)', 'p99 (ms)', 'p99.99 (ms)', 'max (ms)']
    for thr in THRESHOLDS_MS:
        header += [f'> {thr:g} ms', f'> {thr:g} ms with steal']
    header.append('steal ticks')
    rows = [r.row() for r in runs]
    width = max(len(h) for h in header)
    for i, h in enumerate(header):
        print(f'{h:<{width}} ' + ' '.join(f'{str(r[i]):>14}' for r in rows))
    print(f'load average at the end: {load[0]:.2f}; USER_HZ {USER_HZ}')
    if args.results_dir:
        page.table(header, rows)
        data = {r[0]: dict(zip(header[1:], r[1:])) for r in rows}
        data['load_average_end'] = [round(x, 2) for x in load]
        print(f'results: {page.write(args.results_dir, data)}')


if __name__ == '__main__':
    main()
