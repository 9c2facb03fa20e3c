#!/usr/bin/env python3
"""Benchmark: the recorder against an accelerated publisher, messages published vs recorded.

For each real-time factor (RTF) a publisher process plays the simulator's traffic: ``/clock``
then one ``std_msgs/Float64`` on each of N topics (the extruder's 16 channels by default) per
0.1 s sim step, i.e. 10 Hz x RTF per topic, for ``--duration`` wall seconds. The recorder
(``python -m tse_bringup.recorder_node``, sim time, MCAP) records it. After the publisher is
done and the recorder has flushed everything it will, the recorder is stopped (SIGINT) and the
bag is read back.

Printed per RTF: messages published and recorded, loss, messages whose time stamp is not the
sim time of their step, the publisher's achieved rate, and CPU (% of one core, from
/proc/<pid>/stat over the publishing window) of the publisher and the recorder.

    .venv/bin/python bench/bench_recorder.py                    # RTF 10 25 50 75 100
    .venv/bin/python bench/bench_recorder.py --rtf 50 --duration 20 --topics 24
    .venv/bin/python bench/bench_recorder.py --results-dir DIR  # also write recorder.md/.json

With ``--results-dir docs/results`` it also writes ``recorder.md`` and ``recorder.json`` there
(:mod:`tse_bringup.results_page`).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

TOPICS = ('die/melt_temperature', 'die/melt_pressure', 'zone_a/melt_temperature',
          'zone_a/melt_pressure', 'zone_b/melt_pressure', 'drive/screw_speed', 'drive/torque',
          'feeder/feed_rate', 'barrel/zone1/temperature', 'barrel/zone2/temperature',
          'barrel/zone3/temperature', 'barrel/zone4/temperature', 'barrel/zone5/temperature',
          'drive/screw_speed/command', 'feeder/feed_rate/command', 'die/melt_pressure/filtered')
NS = '/tse'
DT_NS = 100_000_000                # 0.1 s sim step


def topic_names(n: int) -> list[str]:
    """``n`` absolute topic names: the extruder's channels, then extra ``bench/chNN``."""
    names = [f'{NS}/{t}' for t in TOPICS[:n]]
    names += [f'{NS}/bench/ch{k:02d}' for k in range(len(names), n)]
    return names


def rss_mib(pid: int) -> float:
    """Resident memory of a process (MiB), from /proc/<pid>/status."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024
    return float('nan')


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process (s), from /proc/<pid>/stat."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


# -- the publisher process ----------------------------------------------------------------------

def run_publisher(args: argparse.Namespace) -> int:
    """Publish /clock + one message per topic every sim step at ``args.rtf[0]`` x real time."""
    from tse_bringup.middleware import configure_middleware
    configure_middleware()
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    qos = QoSProfile(depth=args.pub_depth, reliability=ReliabilityPolicy.RELIABLE)
    pubs = [node.create_publisher(Float64, t, qos) for t in topic_names(args.topics)]
    clock = node.create_publisher(Clock, '/clock', qos)
    deadline = time.monotonic() + 60.0
    while any(p.get_subscription_count() < 1 for p in pubs) or clock.get_subscription_count() < 2:
        if time.monotonic() > deadline:
            print(json.dumps({'error': 'recorder did not subscribe within 60 s'}), flush=True)
            return 1
        time.sleep(0.02)
    step_s = 0.1 / args.rtf[0]
    steps = int(args.duration / step_s)
    msg = Float64()
    cmsg = Clock()
    cpu0, t0 = time.process_time(), time.monotonic()
    print(json.dumps({'start': t0}), flush=True)
    behind = 0.0
    for k in range(steps):
        delay = t0 + k * step_s - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            behind = max(behind, -delay)
        ns = (k + 1) * DT_NS
        cmsg.clock = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        clock.publish(cmsg)
        msg.data = float(k)
        for p in pubs:
            p.publish(msg)
    elapsed = time.monotonic() - t0
    for p in pubs:
        p.wait_for_all_acked()
    print(json.dumps({'steps': steps, 'elapsed_s': elapsed, 'cpu_s': time.process_time() - cpu0,
                      'max_behind_s': behind}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# -- one benchmark run ----------------------------------------------------------------------------

def run_one(rtf: float, args: argparse.Namespace, out_dir: Path) -> dict:
    """Record one publisher run at ``rtf``; return the measured numbers."""
    from tse_bringup.bag_reader import read_bag_series
    from tse_bringup.bag_recover import count_mcap_messages
    from tse_bringup.middleware import middleware_env

    env = middleware_env(domain_id=args.domain_id)
    name = f'rtf_{rtf:g}'
    rec = subprocess.Popen(
        [sys.executable, '-m', 'tse_bringup.recorder_node', '--ros-args', '-r', f'__ns:={NS}',
         '-p', f'output_dir:={out_dir}', '-p', f'bag_name:={name}', '-p', 'use_sim_time:=true',
         '-p', 'discovery_period_s:=0.3', '-p', f'storage:={args.storage}'],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        start_new_session=True)
    rec_log: list[str] = []
    threading.Thread(target=lambda: rec_log.extend(rec.stdout), daemon=True).start()
    pub = subprocess.Popen(
        [sys.executable, __file__, '--publisher', '--rtf', str(rtf), '--topics',
         str(args.topics), '--duration', str(args.duration), '--pub-depth', str(args.pub_depth)],
        env=env, stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        first = json.loads(pub.stdout.readline() or '{}')
        if 'start' not in first:
            raise RuntimeError(f'publisher failed: {first}; recorder: {"".join(rec_log)}')
        rec_cpu0, pub_cpu0, t0 = cpu_seconds(rec.pid), cpu_seconds(pub.pid), time.monotonic()
        done = json.loads(pub.stdout.readline())
        rec_cpu1, pub_cpu1, t1 = cpu_seconds(rec.pid), cpu_seconds(pub.pid), time.monotonic()
        pub.wait(30)
        topics = topic_names(args.topics)
        published = done['steps']
        mcap = out_dir / name / f'{name}.mcap'
        drain_t0 = time.monotonic()
        last, stable_since = -1, time.monotonic()
        while args.storage == 'mcap' and time.monotonic() - drain_t0 < 30.0:
            counts = count_mcap_messages(mcap)
            n = sum(counts.get(t, 0) for t in topics)
            if n >= published * len(topics):
                break
            if n != last:
                last, stable_since = n, time.monotonic()
            elif time.monotonic() - stable_since > 3.0:
                break                        # nothing new for 3 s: that is all
            time.sleep(0.5)
        drain_s = time.monotonic() - drain_t0
        rec_rss = rss_mib(rec.pid)
        os.killpg(rec.pid, signal.SIGINT)
        rec.wait(60)
    finally:
        for p in (pub, rec):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()
    series = read_bag_series(out_dir / name, topics)
    recorded = sum(len(series[t][1]) for t in topics if t in series)
    bad_stamps = 0
    for t in topics:
        if t in series:
            stamps, values = series[t]
            bad_stamps += int(((values.astype('int64') + 1) * DT_NS != stamps).sum())
    window = t1 - t0
    return {'rtf': rtf, 'topics': args.topics, 'msg_per_s_offered': args.topics * 10 * rtf,
            'published': published * len(topics), 'recorded': recorded,
            'lost': published * len(topics) - recorded, 'bad_stamps': bad_stamps,
            'achieved_rtf': published * 0.1 / done['elapsed_s'],
            'publisher_max_behind_ms': 1e3 * done['max_behind_s'],
            'cpu_publisher_pct': 100 * (pub_cpu1 - pub_cpu0) / window,
            'cpu_recorder_pct': 100 * (rec_cpu1 - rec_cpu0) / window,
            'drain_after_publisher_s': drain_s, 'recorder_rss_mib': rec_rss,
            'recorder_exit': rec.returncode}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--rtf', type=float, nargs='+', default=[10, 25, 50, 75, 100])
    p.add_argument('--topics', type=int, default=16, help='Float64 topics (default 16)')
    p.add_argument('--duration', type=float, default=10.0, help='wall s per run (default 10)')
    p.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    p.add_argument('--pub-depth', type=int, default=1000,
                   help='publisher history depth (default 1000, as the simulator)')
    p.add_argument('--domain-id', type=int, default=79)
    p.add_argument('--keep', type=Path, help='keep the bags in this directory')
    p.add_argument('--json', action='store_true', help='print one JSON line per run')
    p.add_argument('--results-dir', default='',
                   help="write recorder.md/.json here (e.g. docs/results; '' = do not)")
    p.add_argument('--publisher', action='store_true', help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.publisher:
        return run_publisher(args)
    from tse_bringup.results_page import ResultsPage
    page = ResultsPage(
        'recorder', 'Recorder against an accelerated publisher: published vs recorded',
        note=f'Per real-time factor ({", ".join(f"x{r:g}" for r in args.rtf)}) one run of '
             f'{args.duration:g} wall seconds: a publisher process sends `/clock` and one '
             f'`std_msgs/Float64` on each of {args.topics} topics per 0.1 s sim step (10 Hz x '
             f'RTF per topic, publisher depth {args.pub_depth}); the recorder '
             f'(`tse_bringup.recorder_node`, sim time, storage {args.storage}) records it, is '
             'stopped (SIGINT) once it has flushed all it will, and the bag is read back. '
             'bad_stamps: messages whose time stamp is not the sim time of their step. CPU: '
             'user+system time over the publishing window, % of one core. The bench computes '
             'no verdict: every published message should be recorded (lost 0, bad_stamps 0).')
    header = ['RTF', 'offered/s', 'published', 'recorded', 'lost', 'bad_stamps',
              'achieved_RTF', 'pub_CPU%', 'rec_CPU%', 'drain_s', 'rec_RSS_MiB']
    cells, runs = [], []
    print(f'# {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}; {args.topics} topics, '
          f'{args.duration:g} s per run, storage {args.storage}, publisher depth '
          f'{args.pub_depth}', flush=True)
    print('#   RTF  offered/s  published  recorded  lost  bad_stamps  achieved_RTF  '
          'pub_CPU%  rec_CPU%  drain_s  rec_RSS_MiB', flush=True)
    with tempfile.TemporaryDirectory(prefix='bench_recorder_') as tmp:
        out_dir = args.keep or Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        for rtf in args.rtf:
            r = run_one(rtf, args, out_dir)
            if args.json:
                print(json.dumps(r), flush=True)
            print(f"  {r['rtf']:5g}  {r['msg_per_s_offered']:9.0f}  {r['published']:9d}  "
                  f"{r['recorded']:8d}  {r['lost']:4d}  {r['bad_stamps']:10d}  "
                  f"{r['achieved_rtf']:12.1f}  {r['cpu_publisher_pct']:8.1f}  "
                  f"{r['cpu_recorder_pct']:8.1f}  {r['drain_after_publisher_s']:7.1f}  "
                  f"{r['recorder_rss_mib']:11.0f}",
                  flush=True)
            runs.append(r)
            cells.append([f"{r['rtf']:g}", f"{r['msg_per_s_offered']:.0f}", str(r['published']),
                          str(r['recorded']), str(r['lost']), str(r['bad_stamps']),
                          f"{r['achieved_rtf']:.1f}", f"{r['cpu_publisher_pct']:.1f}",
                          f"{r['cpu_recorder_pct']:.1f}", f"{r['drain_after_publisher_s']:.1f}",
                          f"{r['recorder_rss_mib']:.0f}"])
    if args.results_dir:
        page.table(header, cells)
        data = {'topics': args.topics, 'duration_s': args.duration, 'storage': args.storage,
                'pub_depth': args.pub_depth, 'runs': runs}
        print(f'results: {page.write(args.results_dir, data)}', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
