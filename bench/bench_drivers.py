"""Benchmark of the field bridges at 10 Hz: latency each bridge adds, sensor -> actuator, CPU.

The bench process hosts the devices (an OPC UA server of the tag table and a Modbus TCP
server of the register map, on 127.0.0.1), updates every tag and register at 10 Hz, runs
``plc_bridge`` and ``feeder_bridge`` as separate processes (as in production, default
parameters, ``command_mode`` remote) and subscribes to their topics.  Each sample carries its
sequence number in its value (``die/melt_temperature`` of the PLC, ``feeder/feed_rate`` of
the feeder), so every message is matched with the moment the device sent it:

- OPC UA: the server's publish responses are time-stamped as they leave the server
  (``UaProcessor.forward_publish_response`` is wrapped in this bench process only);
- Modbus: the register server's access hook time-stamps each read as it is answered.

``added latency = ROS subscriber arrival - device send`` covers the socket, the protocol
decode, the bridge's screening and hand-off, the ROS publish and the DDS hop, and nothing of
the device's own sampling (the OPC UA publishing interval, the feeder's poll phase), which is
reported separately as ``end-to-end`` (device value change -> ROS arrival).  CPU is the
bridge process's user+system time over the run, in % of one core.

Sensor -> actuator: a trivial controller in the bench process answers every arrival of the
two sequence-numbered values at once with a command on the bridge's command topic
(``drive/screw_speed/command``, ``feeder/feed_rate/command``).  The commands are tiny
distinct steps (a triangle wave of 0.001 rpm steps from 140 rpm, of 0.0001 kg/h from
6 kg/h), inside the bridges' guard bounds and far below their rate limits (10 rpm/s,
0.5 kg/h/s), so each reaches the device exactly as sent.  The device time-stamps the write as it arrives (OPC UA:
a PostWrite callback of the server on the set-point tag ``ZSK25.Drive.SpeedSetpoint``;
Modbus: the register server's ``on_write`` of the ``setpoint`` register), and the write is
matched to the command and so to the sample that caused it:

- ``sensor -> actuator = device receipt of the command - device send of the measurement``;
- ``downward = device receipt of the command - ROS publish of the command``, split at the
  start of the bridge cycle that wrote it, as seen by the device (PLC: the cycle's read-back
  of the set-point tag; feeder: the cycle's register read).

Both bridges write on arrival (``write_on_command``, default true): a command wakes the
bridge's command service at once (PLC: read-back of the set-point tag, then the write;
feeder: a read of the set-point register, then the write), at most once per
``min_command_interval_s`` (0.02 s), besides the 0.1 s cycle (``command_period_s``, the
feeder's poll).  ``publish -> cycle`` is the time to the start of the service that wrote the
command (the DDS hop, the hand-off to the I/O thread and any coalescing wait, which the
devices cannot see apart), ``cycle -> write`` is that service's own I/O.  Before, neither
bridge wrote on arrival and the wait for the 0.1 s schedule dominated the round trip (PLC p50
13-45 ms, feeder p50 101 ms).

``--busy N`` starts N busy-loop processes (``while True: pass``) before the devices and stops
them after the run, to measure on a loaded machine ("load 3": ``--busy 3`` on 2 cores).  The
1-min load average at the window's end and the mean number of other runnable tasks during
the window (sampled from ``/proc/loadavg`` every 0.5 s) are reported with the figures; the
1-min average lags (time constant 1 min), so a short window shows less than the run queue.

Targets: added latency p99 < 20 ms at 10 Hz, CPU < 10 % of one core per bridge; sensor ->
actuator p99 < 10 ms through each bridge (issue: "at load 3").

``--realtime-priority P`` sets the bridges' ``realtime_priority`` (every thread of each bridge
process under ``SCHED_FIFO`` P: I/O, executor, DDS) and puts every thread of the bench process
(devices, controller, its DDS threads) at the same priority: in production the devices are
hardware that the computer's load does not slow, and the controller node has its own
``realtime_priority``. The busy loops stay at the normal policy. Without it (0, the default)
every thread competes with the busy loops on equal terms.

``--switch-interval-ms`` (default 0.5) is the bench process's ``sys.setswitchinterval``: its
devices, controller and ROS node are threads of one interpreter, and with CPython's 5 ms a
device's answer could wait for the lock held by another of them (one 60 s run at load 3 and
priority 20: feeder sensor -> actuator p99 101.61 ms at 5 ms, 4.63 ms at 0.5 ms, the
downward path 4.59 / 2.80 ms). The bridges keep the interpreter's default.

Usage: ``.venv/bin/python bench/bench_drivers.py [--seconds 20] [--busy N]
[--realtime-priority P] [--switch-interval-ms 0.5] [--results-dir DIR]``

With ``--results-dir docs/results`` it also writes ``drivers.md`` and ``drivers.json`` there
(:mod:`tse_bringup.results_page`).
"""
from __future__ import annotations

import argparse
import asyncio
import bisect
import contextlib
import math
import os
import sys
import threading
import time
from collections import defaultdict
from datetime import datetime, timezone

import numpy as np

from tse_bringup.realtime import set_thread_priority
from tse_bringup.results_page import ResultsPage
from tse_bringup.testing.busy_load import start_busy, stop_busy
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode, claim_domain_id
from tse_drivers.loop_thread import LoopThread
from tse_drivers.register_server import RegisterServer, RegisterServerSettings
from tse_drivers.registers import load_register_map
from tse_drivers.tag_server import TagServer, TagServerSettings, free_tcp_port
from tse_drivers.tag_table import load_tag_table

KEY_TOPIC = 'die/melt_temperature'     # Double tag: the sequence number survives exactly
BASE_T, STEP_T = 200.0, 0.01
BASE_F, STEP_F = 5.0, 0.0005            # float32 register: 5 + k * 0.0005, k < 1000

CMD_N = 'drive/screw_speed/command'     # Double set-point tag, guard [100, 200] rpm, 10 rpm/s
CMD_F = 'feeder/feed_rate/command'      # float32 register, guard [1, 12] kg/h, 0.5 kg/h/s
BASE_N, STEP_N = 140.0, 0.001           # rpm: the tag's initial value + triangle steps
BASE_FC, STEP_FC = 6.0, 0.0001          # kg/h: the register's initial value + triangle steps
HALF_WAVE = 1000                        # steps up, then as many down: never a jump
MATCH_HORIZON_S = 5.0                   # a write older than this after a command is not its


def wave_index(c: int, half: int = HALF_WAVE) -> int:
    """Position of the ``c``-th command on the triangle wave: 0, 1, ..., half, ..., 1, 0, ..."""
    pos = c % (2 * half)
    return pos if pos <= half else 2 * half - pos


def command_value(c: int, base: float, step: float, half: int = HALF_WAVE) -> float:
    """The ``c``-th command: ``base`` plus :func:`wave_index` steps of ``step``.

    Consecutive commands differ by exactly one ``step`` (no jump at the turn), values repeat
    only ``2 * half`` commands apart, so a write can be matched to its command by value.
    """
    return base + step * wave_index(c, half)


def command_index(value: float, base: float, step: float) -> int:
    """The wave position of a command ``value`` (inverse of :func:`command_value`)."""
    return int(round((value - base) / step))


def match_writes(commands: list[tuple[float, int]], writes: list[tuple[float, int]],
                 horizon_s: float = MATCH_HORIZON_S) -> list[float | None]:
    """Device write time of each command, or None when no write carried it.

    Parameters
    ----------
    commands : list of (float, int)
        ``(publish time, wave index)`` of every command, POSIX s.
    writes : list of (float, int)
        ``(device receipt time, wave index)`` of every write seen by the device, POSIX s.
    horizon_s : float
        Longest publish -> write time that still counts, s.

    Returns
    -------
    list of float or None
        Per command, the receipt time of the first write that carried it.  A write carries
        the latest command of its index published before it (the bridge writes its guard's
        latest target); a command superseded before the bridge's cycle is never written.
    """
    by_index: dict[int, list[int]] = defaultdict(list)
    for j, (_, idx) in enumerate(commands):
        by_index[idx].append(j)
    out: list[float | None] = [None] * len(commands)
    for t_w, idx in sorted(writes):
        best = None
        for j in by_index.get(idx, ()):
            t_pub = commands[j][0]
            if t_pub <= t_w and t_w - t_pub <= horizon_s and (
                    best is None or t_pub > commands[best][0]):
                best = j
        if best is not None and out[best] is None:
            out[best] = t_w
    return out


def _cpu_seconds(pid: int) -> float:
    fields = open(f'/proc/{pid}/stat').read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


class RunQueueSampler:
    """Runnable tasks other than the sampler, from ``/proc/loadavg`` every ``period_s``."""

    def __init__(self, period_s: float = 0.5) -> None:
        self.period_s = period_s
        self.samples: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name='run_queue', daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            with open('/proc/loadavg') as f:
                running = int(f.read().split()[3].split('/')[0])
            self.samples.append(running - 1)      # the sampling thread itself is running

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> float:
        """Stop (idempotent); the mean of the samples (nan without any)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        return float(np.mean(self.samples)) if self.samples else math.nan


class Devices:
    """OPC UA + Modbus TCP devices updated at 10 Hz, with send-time and write records."""

    def __init__(self) -> None:
        self.table = load_tag_table()
        self.rmap = load_register_map()
        self.loop = LoopThread('bench_devices')
        self.plc = TagServer(self.table, TagServerSettings(port=free_tcp_port()))
        self.feeder = RegisterServer(self.rmap, RegisterServerSettings(port=free_tcp_port()),
                                     on_write=self._feeder_written)
        self.lock = threading.Lock()
        self.plc_change: dict[int, float] = {}      # k -> wall time the value was written
        self.plc_sent: dict[int, float] = {}        # k -> wall time its publish response left
        self.feed_change: dict[int, float] = {}
        self.feed_served: dict[int, list[float]] = {}
        self.feed_reads: list[float] = []           # every register read answered (cycles)
        self.plc_cycles: list[float] = []           # every read of the set-point tag (cycles)
        self.writes: dict[str, list[tuple[float, float]]] = {'plc': [], 'feeder': []}
        self._k_feed = 0

    def _feeder_written(self, name: str, value: float) -> None:
        if name == self.rmap.command.field.name:
            t = time.time()
            with self.lock:
                self.writes['feeder'].append((t, float(value)))

    def _hook_plc_setpoint(self) -> None:
        """Time-stamp the bridge's reads (its command cycle) and writes of the set-point tag
        as the server receives them (server callbacks, this bench process only)."""
        from asyncua import ua
        from asyncua.common.callback import CallbackType

        cmd = self.table.command(CMD_N)
        node_id = ua.NodeId.from_string(str(cmd.node_id))
        value_attr = ua.AttributeIds.Value

        def pre_read(event, _dispatcher) -> None:
            t = time.time()
            for rv in event.request_params.NodesToRead:
                if rv.NodeId == node_id and rv.AttributeId == value_attr:
                    with self.lock:
                        self.plc_cycles.append(t)

        def post_write(event, _dispatcher) -> None:
            t = time.time()
            for wv, status in zip(event.request_params.NodesToWrite, event.response_params):
                if wv.NodeId != node_id or wv.AttributeId != value_attr or not status.is_good():
                    continue
                raw = wv.Value.Value.Value if wv.Value and wv.Value.Value else None
                if isinstance(raw, (int, float)) and not isinstance(raw, bool):
                    with self.lock:
                        self.writes['plc'].append((t, cmd.scale.to_engineering(raw)))

        server = self.plc._server       # the asyncua Server the TagServer built
        server.subscribe_server_callback(CallbackType.PreRead, pre_read)
        server.subscribe_server_callback(CallbackType.PostWrite, post_write)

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
                t = time.time()
                with self.lock:
                    self.feed_served.setdefault(self._k_feed, []).append(t)
                    self.feed_reads.append(t)

        self.feeder.on_request = served
        self.loop.start()
        self.loop.submit(self.plc.start({CMD_N: BASE_N})).result(60)
        self._hook_plc_setpoint()
        self.feeder.set_field(self.rmap.command.field.name, BASE_FC)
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


def _p99_ms(x: list[float]) -> float:
    return float(np.percentile(np.asarray(x) * 1e3, 99)) if x else math.nan


#: Per bridge: page title, command wave (base, step), how its schedule writes commands.
_BRIDGES = {
    'plc': ('plc_bridge (OPC UA subscription, 100 ms publishing)', (BASE_N, STEP_N),
            'on arrival (write_on_command; at most every min_command_interval_s = 0.02 s) '
            'and every command_period_s = 0.1 s: read-back of the set-point tag, then the '
            'write'),
    'feeder': ('feeder_bridge (Modbus TCP, 10 Hz poll)', (BASE_FC, STEP_FC),
               'on arrival (write_on_command; at most every min_command_interval_s = 0.02 s): '
               'read of the set-point register, then the write; and in its 0.1 s poll '
               'cycle'),
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--seconds', type=float, default=20.0, help='measurement window, s')
    ap.add_argument('--busy', type=int, default=0, metavar='N',
                    help='busy-loop processes (pure CPU spin) running during the run, e.g. '
                         '3 for "load 3" on 2 cores (default 0)')
    ap.add_argument('--results-dir', default='',
                    help="write drivers.md/.json here (e.g. docs/results; '' = do not)")
    ap.add_argument('--realtime-priority', type=int, default=0, metavar='P',
                    help='SCHED_FIFO priority of the bridges (their realtime_priority), of '
                         "the bench's devices and of its controller (default 0: none)")
    ap.add_argument('--switch-interval-ms', type=float, default=0.5, metavar='MS',
                    help="the bench process's Python thread switch interval "
                         '(sys.setswitchinterval; default 0.5 ms, CPython\'s own is 5 ms): its '
                         'two devices, its controller and its ROS node share one interpreter')
    a = ap.parse_args(argv)
    if not 0.01 <= a.switch_interval_ms <= 100.0:
        ap.error(f'--switch-interval-ms must be in [0.01, 100], got {a.switch_interval_ms}')
    # The devices stand for hardware, each with its own processor; here they are threads of
    # one interpreter, and a thread that wants the interpreter lock waits up to one switch
    # interval for the one holding it. With CPython's 5 ms the bench's own threads put
    # 100 ms samples into the feeder's sensor -> actuator tail at load 3 (module docstring);
    # the bridges keep the interpreter's default.
    sys.setswitchinterval(a.switch_interval_ms / 1e3)
    if a.busy < 0:
        ap.error(f'--busy must be >= 0, got {a.busy}')
    if not 0 <= a.realtime_priority <= 98:
        ap.error(f'--realtime-priority must be in [0, 98], got {a.realtime_priority}')
    page = ResultsPage(
        'drivers', 'Field bridges: added latency, sensor → actuator and CPU at 10 Hz',
        note=f'One run of {a.seconds:g} s with {a.busy} busy-loop process(es) beside it: the '
             'bench process hosts an OPC UA server (tag table) and a Modbus TCP server '
             '(register map) on 127.0.0.1, updated at 10 Hz; `plc_bridge` and '
             '`feeder_bridge` run as their own processes (default parameters, remote mode). '
             'Added latency = ROS subscriber arrival - device send (OPC UA publish response '
             'leaving the server; Modbus read answered); end-to-end = device value change -> '
             'ROS arrival (includes the OPC UA publishing interval and the feeder poll phase). '
             'Sensor → actuator: a controller in the bench answers every arrival of '
             '`die/melt_temperature` / `feeder/feed_rate` at once with a tiny distinct step '
             'on `drive/screw_speed/command` / `feeder/feed_rate/command` (inside the guard '
             'bounds and rate limits); device send of the measurement -> the command\'s write '
             'received by the device (OPC UA server write callback on the set-point tag; '
             'Modbus set-point register write). Downward = ROS publish of the command -> that '
             'write, split at the start of the bridge cycle that wrote it as the device saw it '
             '(PLC: read-back of the set-point tag; feeder: register read). Both bridges '
             'write on arrival (write_on_command, at most every min_command_interval_s = '
             '0.02 s) besides their 0.1 s cycle. CPU: bridge process user+system time over '
             'the window, % of one core. Targets: added latency p99 < 20 ms, CPU < 10 % of '
             'one core per bridge, sensor → actuator p99 < 10 ms (issue, at load 3). '
             f'The bench process runs with a Python thread switch interval of '
             f'{a.switch_interval_ms:g} ms (its devices, controller and node share one '
             'interpreter; the bridges keep the default 5 ms). '
             'Realtime priority P > 0: the bridges run with realtime_priority P (every '
             'thread of the bridge process under SCHED_FIFO P), every thread of the bench '
             '(its devices, hardware in production; its controller; their DDS threads) at '
             'P too; the busy loops at the normal policy.')
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64

    sampler = RunQueueSampler()
    dev = Devices()
    # (arrival, value, command index c, command publish time) per sample in the window
    arrivals: dict[str, list[tuple[float, float, int, float]]] = {'plc': [], 'feeder': []}
    with contextlib.ExitStack() as stack:
        stack.callback(stop_busy, start_busy(a.busy))
        dev.start()
        stack.callback(dev.stop)
        lease = claim_domain_id(80, 89)
        stack.callback(lease.release)
        d = lease.domain_id
        plc = NodeSubprocess('tse_drivers.plc_bridge_node', d, namespace='/tse',
                             params={'url': dev.plc.url, 'command_mode': 'remote',
                                     'realtime_priority': a.realtime_priority})
        stack.callback(plc.stop)
        feeder = NodeSubprocess('tse_drivers.feeder_bridge_node', d, namespace='/tse',
                                params={'port': dev.feeder.settings.port,
                                        'command_mode': 'remote',
                                        'realtime_priority': a.realtime_priority})
        stack.callback(feeder.stop)
        tn = TestNode(d, name='bench_drivers')
        stack.callback(tn.close)
        stack.callback(sampler.stop)
        state = {'recording': True, 'plc': 0, 'feeder': 0}
        pubs = {'plc': tn.node.create_publisher(Float64, f'/tse/{CMD_N}', 10),
                'feeder': tn.node.create_publisher(Float64, f'/tse/{CMD_F}', 10)}

        def controller(name: str, msg: Float64) -> None:
            """The trivial controller: a new command on every arrival, at once."""
            t_rx = time.time()
            state[name] += 1
            c = state[name]
            out = Float64(data=command_value(c, *_BRIDGES[name][1]))
            t_pub = time.time()
            pubs[name].publish(out)
            if state['recording']:
                arrivals[name].append((t_rx, msg.data, c, t_pub))

        tn.node.create_subscription(Float64, f'/tse/{KEY_TOPIC}',
                                    lambda m: controller('plc', m), 1000)
        tn.node.create_subscription(Float64, '/tse/feeder/feed_rate',
                                    lambda m: controller('feeder', m), 1000)
        diags = tn.subscribe(DiagnosticArray, '/diagnostics')
        # only now, after every process was started (a child inherits the policy) and once
        # the test node's DDS threads exist: every thread of the bench (devices, controller,
        # the DDS hops to and from the bridges), as realtime_priority does in a node
        controller_scheduling = set_thread_priority(a.realtime_priority, freeze_gc=False,
                                                    whole_process=True)
        if controller_scheduling.refused:
            print(f'bench_drivers: controller thread: {controller_scheduling.message}')

        def commands_arrive() -> bool:
            with dev.lock:
                return all(any(command_index(v, *_BRIDGES[n][1]) > 0 for _, v in dev.writes[n])
                           for n in _BRIDGES)

        tn.wait_until(lambda: len(arrivals['plc']) > 20 and len(arrivals['feeder']) > 20
                      and commands_arrive(), 60, 'both bridges publishing and writing')
        for v in arrivals.values():
            v.clear()
        cpu0 = {n: _cpu_seconds(p.pid) for n, p in (('plc', plc), ('feeder', feeder))}
        sampler.start()
        t0 = time.monotonic()
        tn.spin(a.seconds)
        wall = time.monotonic() - t0
        cpu = {n: (_cpu_seconds(p.pid) - cpu0[n]) / wall * 100.0
               for n, p in (('plc', plc), ('feeder', feeder))}
        load_window = os.getloadavg()[0]
        run_queue = sampler.stop()
        state['recording'] = False
        tn.spin(1.2)    # the writes of the window's last commands (and late messages)

    added = {'plc': [], 'feeder': []}
    e2e = {'plc': [], 'feeder': []}
    # (device send of the measurement, command publish time, command index c) per command
    sent_cmds: dict[str, list[tuple[float, float, int]]] = {'plc': [], 'feeder': []}
    used: dict[int, int] = {}
    with dev.lock:
        for t_rx, v, c, t_pub in arrivals['plc']:
            k = int(round((v - BASE_T) / STEP_T))
            if k in dev.plc_sent:
                added['plc'].append(t_rx - dev.plc_sent[k])
                e2e['plc'].append(t_rx - dev.plc_change[k])
                sent_cmds['plc'].append((dev.plc_sent[k], t_pub, c))
        for t_rx, v, c, t_pub in arrivals['feeder']:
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
                sent_cmds['feeder'].append((t_srv, t_pub, c))
        writes = {n: list(w) for n, w in dev.writes.items()}
        cycles = {'plc': sorted(dev.plc_cycles), 'feeder': sorted(dev.feed_reads)}

    round_trip: dict[str, dict[str, list[float]]] = {}
    for name, cmds in sent_cmds.items():
        base, step = _BRIDGES[name][1]
        t_w = match_writes([(t_pub, wave_index(c)) for _, t_pub, c in cmds],
                           [(t, command_index(v, base, step)) for t, v in writes[name]])
        r = round_trip[name] = {'s2a': [], 'down': [], 'to_cycle': [], 'cycle_write': [],
                                'published': len(cmds)}
        for (t_send, t_pub, _), tw in zip(cmds, t_w):
            if tw is None:
                continue
            r['s2a'].append(tw - t_send)
            r['down'].append(tw - t_pub)
            j = bisect.bisect_right(cycles[name], tw) - 1
            if j >= 0:
                r['to_cycle'].append(cycles[name][j] - t_pub)
                r['cycle_write'].append(tw - cycles[name][j])

    def diag_value(node: str, key: str) -> str:
        for arr in reversed(diags):
            for s in arr.status:
                if s.name == f'/tse/{node}: errors':
                    vals = {kv.key: kv.value for kv in s.values}
                    if key in vals:
                        return vals[key]
        return '-'

    print(f'bench_drivers: {a.seconds:.0f} s at 10 Hz on {os.cpu_count()} cores, '
          f'load average {os.getloadavg()[0]:.2f}; {a.busy} busy-loop process(es); '
          f'realtime priority {a.realtime_priority} (bench controller: '
          f'{controller_scheduling.message}); during '
          f'the window: 1-min load average {load_window:.2f} at its end, {run_queue:.1f} other '
          'runnable tasks (mean)')
    lat_rows, s2a_rows, cpu_rows = [], [], []
    data = {'seconds': a.seconds, 'busy': a.busy, 'realtime_priority': a.realtime_priority,
            'load_average_1min_window_end': load_window,
            'runnable_tasks_mean': run_queue, 'bridges': {}}

    def cells(s: dict | None) -> list[str]:
        if s is None:
            return [str(0), '—', '—', '—']
        return [str(s['n']), f'{s["p50_ms"]:.2f}', f'{s["p99_ms"]:.2f}', f'{s["max_ms"]:.2f}']

    for name, (title, _, schedule) in _BRIDGES.items():
        rt = round_trip[name]
        lat_ok, cpu_ok = _p99_ms(added[name]) < 20.0, cpu[name] < 10.0
        s2a_ok = _p99_ms(rt['s2a']) < 10.0
        written = len(rt['s2a'])
        inside = diag_value(name + '_bridge', 'bridge_latency_p99_ms')
        print(f'{title}')
        print(f'  added latency (device send -> ROS subscriber): {_stats(added[name])}'
              f'  target p99 < 20 ms: {"MET" if lat_ok else "NOT MET"}')
        print(f'  end-to-end (device value change -> ROS subscriber): {_stats(e2e[name])}')
        print(f'  sensor -> actuator (device send -> command write at the device): '
              f'{_stats(rt["s2a"])}  target p99 < 10 ms: {"MET" if s2a_ok else "NOT MET"}')
        print(f'  downward (ROS publish -> device write): {_stats(rt["down"])}')
        print(f'    ROS publish -> start of the bridge cycle that wrote it (schedule wait + '
              f'DDS hop): {_stats(rt["to_cycle"])}')
        print(f'    that cycle -> device write: {_stats(rt["cycle_write"])}')
        print(f'  commands: {rt["published"]} sent, {written} written as sent (the rest '
              f'superseded before the bridge\'s cycle); schedule: {schedule}')
        print(f'  inside the bridge (arrival -> publish), from its diagnostics: '
              f'p99={inside} ms')
        print(f'  CPU: {cpu[name]:.1f} % of one core  target < 10 %: '
              f'{"MET" if cpu_ok else "NOT MET"}')
        lat_rows.append([title, 'added (device send -> ROS subscriber)',
                         *cells(_pcts(added[name])), 'MET' if lat_ok else 'NOT MET'])
        lat_rows.append([title, 'end-to-end (device value change -> ROS subscriber)',
                         *cells(_pcts(e2e[name])), '—'])
        s2a_rows.append([title, 'sensor → actuator (device send -> command write at the '
                         'device)', *cells(_pcts(rt['s2a'])), f'{rt["published"]} / {written}',
                         'MET' if s2a_ok else 'NOT MET'])
        s2a_rows.append([title, 'downward (ROS publish -> device write)',
                         *cells(_pcts(rt['down'])), '', '—'])
        s2a_rows.append([title, 'of which ROS publish -> start of the bridge cycle that wrote '
                         'it (schedule wait + DDS hop)', *cells(_pcts(rt['to_cycle'])), '', '—'])
        s2a_rows.append([title, 'of which that cycle -> device write',
                         *cells(_pcts(rt['cycle_write'])), '', '—'])
        cpu_rows.append([title, inside, f'{cpu[name]:.1f}', 'MET' if cpu_ok else 'NOT MET'])
        data['bridges'][f'{name}_bridge'] = {
            'added_latency': _pcts(added[name]), 'end_to_end': _pcts(e2e[name]),
            'sensor_to_actuator': _pcts(rt['s2a']), 'downward': _pcts(rt['down']),
            'publish_to_cycle': _pcts(rt['to_cycle']),
            'cycle_to_write': _pcts(rt['cycle_write']),
            'commands_sent': rt['published'], 'commands_written': written,
            'command_schedule': schedule,
            'inside_bridge_p99_ms': inside, 'cpu_percent_of_one_core': cpu[name],
            'latency_target_met': bool(lat_ok), 'cpu_target_met': bool(cpu_ok),
            'sensor_to_actuator_target_met': bool(s2a_ok)}
    if a.results_dir:
        page.table(['busy-loop processes', 'realtime priority (bridges, devices, controller)',
                    '1-min load average at the window\'s end',
                    'other runnable tasks during the window (mean)'],
                   [[str(a.busy), str(a.realtime_priority) if controller_scheduling.realtime
                     else f'{a.realtime_priority} ({controller_scheduling.message})',
                     f'{load_window:.2f}', f'{run_queue:.1f}']],
                   caption='Load during the window.')
        page.table(['bridge', 'latency', 'n', 'p50 ms', 'p99 ms', 'max ms',
                    'target p99 < 20 ms'], lat_rows, caption='Latency.')
        page.table(['bridge', 'path', 'n', 'p50 ms', 'p99 ms', 'max ms',
                    'commands sent / written', 'target p99 < 10 ms'], s2a_rows,
                   caption='Sensor → actuator, through the bridge and back to the device.')
        page.table(['bridge', 'inside the bridge p99 ms (its diagnostics)',
                    'CPU % of one core', 'target < 10 %'], cpu_rows,
                   caption='Inside the bridge (arrival -> publish) and CPU.')
        print(f'results: {page.write(a.results_dir, data)}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
