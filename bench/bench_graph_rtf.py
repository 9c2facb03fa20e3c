#!/usr/bin/env python3
"""Highest real-time factor at which the simulated graph with the recorder keeps up.

For each real-time factor: start the ``sim_recorded`` graph (simulator and recorder, each its
own process, loopback DDS), run ``--wall`` seconds, stop the simulator first, let the recorder
drain, stop it, and compare the measurement messages the simulator published (its own count)
with those in the bag. Prints the achieved factor, published vs recorded, loss, and the CPU of
each node process (% of one core, from /proc/<pid>/stat).

    .venv/bin/python bench/bench_graph_rtf.py --rtf 10 25 50 75 100 --wall 20 [--results-dir DIR]

With ``--results-dir docs/results`` it also writes ``graph_rtf.md`` and ``graph_rtf.json``
there (:mod:`tse_bringup.results_page`).
"""
from __future__ import annotations

import argparse
import os
import re
import signal
import tempfile
import time
from pathlib import Path

from tse_bringup.bag_reader import read_bag_series
from tse_bringup.graph_description import GraphDescription
from tse_bringup.launcher import GraphLauncher
from tse_bringup.results_page import ResultsPage
from tse_bringup.testing.ros_processes import TestNode, claim_domain_id
from tse_sim.sim_node import TOPICS

TICKS = os.sysconf('SC_CLK_TCK')


def cpu_seconds(pid: int) -> float:
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def run_once(rtf: float, wall_s: float, out_dir: Path) -> dict:
    lines: list[str] = []
    with claim_domain_id(1, 101) as lease:
        graph = GraphDescription.load('sim_recorded').with_overrides({
            'extruder_sim': {'real_time_factor': float(rtf), 'start_paused': True},
            'recorder': {'output_dir': str(out_dir), 'bag_name': f'rtf{rtf:g}'}})
        launcher = GraphLauncher(graph, domain_id=lease.domain_id, use_sim_time=True,
                                 log_sink=lines.append)
        client = None
        try:
            launcher.start()
            launcher.wait_ready(60.0)
            client = TestNode(lease.domain_id, 'bench_operator', use_sim_time=True)
            ns = graph.namespace.rstrip('/')

            def recorder_on_all() -> bool:
                return all(any(i.node_name == 'recorder' for i in
                               client.node.get_subscriptions_info_by_topic(f'{ns}/{t}'))
                           for t in TOPICS)

            client.wait_until(recorder_on_all, 30.0, what='recorder subscribed to all topics')
            pids = launcher.pids()
            cpu0 = {n: cpu_seconds(p) for n, p in pids.items()}
            client.set_parameters(f'{ns}/extruder_sim', {'start_paused': False})
            t0 = time.monotonic()
            client.wait_until(lambda: client.node.get_clock().now().nanoseconds > 0, 10.0)
            sim0 = client.node.get_clock().now().nanoseconds * 1e-9
            client.spin(wall_s)
            sim1 = client.node.get_clock().now().nanoseconds * 1e-9
            wall = time.monotonic() - t0
            cpu1 = {n: cpu_seconds(p) for n, p in pids.items()}
            sim_proc = launcher.processes['extruder_sim']
            os.killpg(sim_proc.pid, signal.SIGINT)
            sim_proc.popen.wait(timeout=20)
            time.sleep(2.0)  # let the recorder drain its queues (not a discovery wait)
        finally:
            if client is not None:
                client.close()
            launcher.close()
    published = None
    for line in lines:
        m = re.search(r'published measurements (\d+)', line)
        if m:
            published = int(m.group(1))
    series = read_bag_series(out_dir / f'rtf{rtf:g}', [f'{ns}/{t}' for t in TOPICS])
    # Only samples of the run: the paused simulator repeats its t = 0 sample for discovery.
    recorded = sum(int((v[0] > 0).sum()) for v in series.values())
    return {'rtf': rtf, 'achieved': (sim1 - sim0) / wall, 'published': published,
            'recorded': recorded,
            'lost': None if published is None else published - recorded,
            'cpu': {n: 100.0 * (cpu1[n] - cpu0[n]) / wall for n in cpu0}}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--rtf', type=float, nargs='+', default=[10, 25, 50, 75, 100])
    ap.add_argument('--wall', type=float, default=20.0, help='wall seconds per factor')
    ap.add_argument('--results-dir', default='',
                    help="write graph_rtf.md/.json here (e.g. docs/results; '' = do not)")
    args = ap.parse_args()
    page = ResultsPage(
        'graph_rtf', 'Simulated graph with the recorder: real-time factor kept up',
        note=f'Graph `sim_recorded` (simulator and recorder, each its own process, loopback '
             f'DDS), one run of {args.wall:g} wall seconds per target factor '
             f'({", ".join(f"x{r:g}" for r in args.rtf)}); the simulator is stopped first and '
             'the recorder drains before it is stopped. Published = the simulator\'s own count '
             'of measurement messages, recorded = those in the bag (samples after t = 0). CPU: '
             'user+system time of each node process over the run, % of one core. Verdict: the '
             'highest factor with zero loss and an achieved factor >= 95 % of the target.')
    rows = []
    with tempfile.TemporaryDirectory(prefix='bench_rtf_') as tmp:
        for rtf in args.rtf:
            row = run_once(rtf, args.wall, Path(tmp))
            rows.append(row)
            print(f"x{rtf:>5g}: achieved x{row['achieved']:6.1f}  published {row['published']}"
                  f"  recorded {row['recorded']}  lost {row['lost']}  CPU % " +
                  ', '.join(f'{n} {c:.0f}' for n, c in row['cpu'].items()), flush=True)
    header = ['target RTF', 'achieved RTF', 'published', 'recorded', 'lost',
              'CPU sim (% core)', 'CPU recorder (% core)']
    print('\n| ' + ' | '.join(header) + ' |')
    print('|---|---|---|---|---|---|---|')
    cells = []
    for r in rows:
        cells.append([f"{r['rtf']:g}", f"{r['achieved']:.1f}", str(r['published']),
                      str(r['recorded']), str(r['lost']), f"{r['cpu']['extruder_sim']:.0f}",
                      f"{r['cpu']['recorder']:.0f}"])
        print('| ' + ' | '.join(cells[-1]) + ' |')
    ok = [r['rtf'] for r in rows if r['lost'] == 0 and r['achieved'] >= 0.95 * r['rtf']]
    verdict = (f'highest factor with zero loss and keeping up: x{max(ok):g}' if ok else
               'no factor met zero loss')
    print(f'\n{verdict}')
    if args.results_dir:
        for c, r in zip(cells, rows):
            c.append('yes' if r['rtf'] in ok else 'no')
        page.table(header + ['zero loss, keeping up'], cells)
        page.text(f'**{verdict}**')
        data = {'wall_s': args.wall, 'runs': rows, 'highest_ok_rtf': max(ok) if ok else None}
        print(f'results: {page.write(args.results_dir, data)}')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
