"""Benchmark of the field bridges: latency each bridge adds, and its CPU use, at 10 Hz.

The bench process hosts the devices (an OPC UA server of the tag table and a Modbus TCP
server of the register map, on 127.0.0.1), updates every tag and register at 10 Hz, runs
``plc_bridge`` and ``feeder_bridge`` as separate processes (as in production) and subscribes
to their topics.  Each sample carries its sequence number in its value, so every message is
matched with the moment the device sent it:

- OPC UA: the server's publish responses are time-stamped as they leave the server
  (``UaProcessor.forward_publish_response`` is wrapped in this bench process only);
- Modbus: the register server's access hook time-stamps each read as it is answered.

``added latency = ROS subscriber arrival - device send`` covers the socket, the protocol
decode, the bridge's screening and hand-off, the ROS publish and the DDS hop, and nothing of
the device's own sampling (the OPC UA publishing interval, the feeder's poll phase), which is
reported separately as ``end-to-end`` (device value change -> ROS arrival).  CPU is the
bridge process's user+system time over the run, in % of one core.

Targets (issue): added latency p99 < 20 ms at 10 Hz, CPU < 10 % of one core per bridge.

Usage: ``.venv/bin/python bench/bench_drivers.py [--seconds 20] [--results-dir DIR]``

With ``--results-dir docs/results`` it also writes ``drivers.md`` and ``drivers.json`` there
(:mod:`tse_bringup.results_page`).
"""
from __future__ import annotations

import argparse
import asyncio
import math
import os
import sys
import threading
import time
from datetime import datetime, timezone

import numpy as np

from tse_bringup.results_page import ResultsPage
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode, claim_domain_id
from tse_drivers.loop_thread import LoopThread
from tse_drivers.register_server import RegisterServer, RegisterServerSettings
from tse_drivers.registers import load_register_map
from tse_drivers.tag_server import TagServer, TagServerSettings, free_tcp_port
from tse_drivers.tag_table import load_tag_table

KEY_TOPIC = 'die/melt_temperature'     # Double tag: the sequence number survives exactly
BASE_T, STEP_T = 200.0, 0.01
BASE_F, STEP_F = 5.0, 0.0005            # float32 register: 5 + k * 0.0005, k < 1000


def _cpu_seconds(pid: int) -> float:
    fields = open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class Devices:
    """OPC UA + Modbus TCP devices updated at 10 Hz, with send-time records."""

    def __init__(self) -> None:
        self.table = load_tag_table()
        self.rmap = load_register_map()
        self.loop = LoopThread('bench_devices')
        self.plc = TagServer(self.table, TagServerSettings(port=free_tcp_port()))
        self.feeder = RegisterServer(self.rmap, RegisterServerSettings(port=free_tcp_port()))
        self.lock = threading.Lock()
        self.plc_change: dict[int, float] = {}      # k -> wall time the value was written
        self.plc_sent: dict[int, float] = {}        # k -> wall time its publish response left
        self.feed_change: dict[int, float] = {}
        self.feed_served: dict[int, list[float]] = {}
        self._k_feed = 0

    def start(self) -> None:
        from asyncua.server.uaprocessor import UaProcessor

        original = UaProcessor.forward_publish_response
        devices = self

        async def timed(proc, result, requestdata):
            await original(proc, result, requestdata)
            t = time.time()
            from asyncua import ua
            for notif in result.NotificationMessage.NotificationData or []:
                if not isinstance(notif, ua.DataChangeNotification):
                    continue
                for item in notif.MonitoredItems:
                    v = item.Value.Value.Value if item.Value and item.Value.Value else None
                    if isinstance(v, float) and BASE_T <= v < BASE_T + 1000 * STEP_T:
                        k = int(round((v - BASE_T) / STEP_T))
                        with devices.lock:
                            devices.plc_sent.setdefault(k, t)

        UaProcessor.forward_publish_response = timed
        def served(fc: int, address: int, count: int, is_write: bool) -> None:
            if not is_write:
                with self.lock:
                    self.feed_served.setdefault(self._k_feed, []).append(time.time())

        self.feeder.on_request = served
        self.loop.start()
        self.loop.submit(self.plc.start({'drive/screw_speed/command': 140.0})).result(60)
        self.feeder.set_field('setpoint', 6.0)
        self.loop.submit(self.feeder.start()).result(10)
        self._task = self.loop.submit(self._run())

    async def _run(self) -> None:
        k = 0
        t_next = time.monotonic()
        while True:
            now = datetime.now(timezone.utc)
            kk = k % 1000
            values = {t.topic: 0.5 * (t.valid.low + t.valid.high) + 0.01 * (k % 7)
                      for t in self.table.tags}
            values[KEY_TOPIC] = BASE_T + kk * STEP_T
            with self.lock:
                self.plc_change[kk] = now.timestamp()
            for topic, v in values.items():
                await self.plc.write_value(topic, v, 0, now)
            with self.lock:
                self._k_feed = kk
                self.feed_change[kk] = time.time()
            self.feeder.set_field('actual_feed_rate', BASE_F + kk * STEP_F)
            k += 1
            t_next += 0.1
            await asyncio.sleep(max(t_next - time.monotonic(), 0.0))

    def stop(self) -> None:
        self._task.cancel()
        self.loop.submit(self.plc.stop()).result(10)
        self.loop.submit(self.feeder.stop()).result(10)
        self.loop.stop()


def _pcts(x: list[float]) -> dict | None:
    """n, p50, p99 and max of ``x`` (s) in ms; None without samples."""
    a = np.asarray(x) * 1e3
    if a.size == 0:
        return None
    return {'n': int(a.size), 'p50_ms': float(np.percentile(a, 50)),
            'p99_ms': float(np.percentile(a, 99)), 'max_ms': float(a.max())}


def _stats(x: list[float]) -> str:
    s = _pcts(x)
    if s is None:
        return 'no samples'
    return (f'n={s["n"]} p50={s["p50_ms"]:.2f} ms p99={s["p99_ms"]:.2f} ms '
            f'max={s["max_ms"]:.2f} ms')


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=20.0, help='measurement window, s')
    ap.add_argument('--results-dir', default='',
                    help="write drivers.md/.json here (e.g. docs/results; '' = do not)")
    a = ap.parse_args(argv)
    page = ResultsPage(
        'drivers', 'Field bridges: added latency and CPU at 10 Hz',
        note=f'One run of {a.seconds:g} s: the bench process hosts an OPC UA server (tag table) '
             'and a Modbus TCP server (register map) on 127.0.0.1, updated at 10 Hz; '
             '`plc_bridge` and `feeder_bridge` run as their own processes. Added latency = ROS '
             'subscriber arrival - device send (OPC UA publish response leaving the server; '
             'Modbus read answered); end-to-end = device value change -> ROS arrival '
             '(includes the OPC UA publishing interval and the feeder poll phase). CPU: '
             'bridge process user+system time over the window, % of one core. Targets: added '
             'latency p99 < 20 ms, CPU < 10 % of one core per bridge.')
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64

    dev = Devices()
    dev.start()
    lease = claim_domain_id(80, 89)
    d = lease.domain_id
    plc = NodeSubprocess('tse_drivers.plc_bridge_node', d, namespace='/tse',
                         params={'url': dev.plc.url, 'command_mode': 'local'})
    feeder = NodeSubprocess('tse_drivers.feeder_bridge_node', d, namespace='/tse',
                            params={'port': dev.feeder.settings.port, 'command_mode': 'local'})
    tn = TestNode(d, name='bench_drivers')
    arrivals: dict[str, list[tuple[float, float]]] = {'plc': [], 'feeder': []}

    def on_plc(msg: Float64) -> None:
        arrivals['plc'].append((time.time(), msg.data))

    def on_feed(msg: Float64) -> None:
        arrivals['feeder'].append((time.time(), msg.data))

    tn.node.create_subscription(Float64, f'/tse/{KEY_TOPIC}', on_plc, 1000)
    tn.node.create_subscription(Float64, '/tse/feeder/feed_rate', on_feed, 1000)
    diags = tn.subscribe(DiagnosticArray, '/diagnostics')
    try:
        tn.wait_until(lambda: len(arrivals['plc']) > 20 and len(arrivals['feeder']) > 20, 60,
                      'both bridges publishing')
        for v in arrivals.values():
            v.clear()
        cpu0 = {n: _cpu_seconds(p.pid) for n, p in (('plc', plc), ('feeder', feeder))}
        t0 = time.monotonic()
        tn.spin(a.seconds)
        wall = time.monotonic() - t0
        cpu = {n: (_cpu_seconds(p.pid) - cpu0[n]) / wall * 100.0
               for n, p in (('plc', plc), ('feeder', feeder))}
        tn.spin(1.2)
    finally:
        tn.close()
        plc.stop()
        feeder.stop()
        lease.release()
        dev.stop()

    added = {'plc': [], 'feeder': []}
    e2e = {'plc': [], 'feeder': []}
    used: dict[int, int] = {}
    with dev.lock:
        for t_rx, v in arrivals['plc']:
            k = int(round((v - BASE_T) / STEP_T))
            if k in dev.plc_sent:
                added['plc'].append(t_rx - dev.plc_sent[k])
                e2e['plc'].append(t_rx - dev.plc_change[k])
        for t_rx, v in arrivals['feeder']:
            k = int(round((v - BASE_F) / STEP_F))
            served = dev.feed_served.get(k, [])
            i = used.get(k, 0)
            # the i-th publication of value k answers the i-th read that served it
            cands = [t for t in served if t <= t_rx]
            if cands:
                t_srv = cands[min(i, len(cands) - 1)]
                used[k] = i + 1
                added['feeder'].append(t_rx - t_srv)
                e2e['feeder'].append(t_rx - dev.feed_change[k])

    def diag_value(node: str, key: str) -> str:
        for arr in reversed(diags):
            for s in arr.status:
                if s.name == f'/tse/{node}: errors':
                    vals = {kv.key: kv.value for kv in s.values}
                    if key in vals:
                        return vals[key]
        return '-'

    print(f'bench_drivers: {a.seconds:.0f} s at 10 Hz on {os.cpu_count()} cores, '
          f'load average {os.getloadavg()[0]:.2f}')
    lat_rows, cpu_rows, data = [], [], {'seconds': a.seconds, 'bridges': {}}

    def cells(s: dict | None) -> list[str]:
        if s is None:
            return [str(0), '—', '—', '—']
        return [str(s['n']), f'{s["p50_ms"]:.2f}', f'{s["p99_ms"]:.2f}', f'{s["max_ms"]:.2f}']

    for name, title in (('plc', 'plc_bridge (OPC UA subscription, 100 ms publishing)'),
                        ('feeder', 'feeder_bridge (Modbus TCP, 10 Hz poll)')):
        p99 = np.percentile(np.asarray(added[name]) * 1e3, 99) if added[name] else math.nan
        lat_ok, cpu_ok = p99 < 20.0, cpu[name] < 10.0
        inside = diag_value(name + '_bridge', 'bridge_latency_p99_ms')
        print(f'{title}')
        print(f'  added latency (device send -> ROS subscriber): {_stats(added[name])}'
              f'  target p99 < 20 ms: {"MET" if lat_ok else "NOT MET"}')
        print(f'  end-to-end (device value change -> ROS subscriber): {_stats(e2e[name])}')
        print(f'  inside the bridge (arrival -> publish), from its diagnostics: '
              f'p99={inside} ms')
        print(f'  CPU: {cpu[name]:.1f} % of one core  target < 10 %: '
              f'{"MET" if cpu_ok else "NOT MET"}')
        lat_rows.append([title, 'added (device send -> ROS subscriber)',
                         *cells(_pcts(added[name])), 'MET' if lat_ok else 'NOT MET'])
        lat_rows.append([title, 'end-to-end (device value change -> ROS subscriber)',
                         *cells(_pcts(e2e[name])), '—'])
        cpu_rows.append([title, inside, f'{cpu[name]:.1f}', 'MET' if cpu_ok else 'NOT MET'])
        data['bridges'][f'{name}_bridge'] = {
            'added_latency': _pcts(added[name]), 'end_to_end': _pcts(e2e[name]),
            'inside_bridge_p99_ms': inside, 'cpu_percent_of_one_core': cpu[name],
            'latency_target_met': bool(lat_ok), 'cpu_target_met': bool(cpu_ok)}
    if a.results_dir:
        page.table(['bridge', 'latency', 'n', 'p50 ms', 'p99 ms', 'max ms',
                    'target p99 < 20 ms'], lat_rows, caption='Latency.')
        page.table(['bridge', 'inside the bridge p99 ms (its diagnostics)',
                    'CPU % of one core', 'target < 10 %'], cpu_rows,
                   caption='Inside the bridge (arrival -> publish) and CPU.')
        print(f'results: {page.write(a.results_dir, data)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
