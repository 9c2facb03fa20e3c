"""ROS 2 node ``hmi``: the operator station, a web page served from the node graph.

Thin adapter: the state it serves lives in plain modules (:mod:`tse_hmi.signals`,
:mod:`tse_hmi.alarms`, :mod:`tse_hmi.auth`, :mod:`tse_hmi.audit`, :mod:`tse_hmi.validation`);
the HTTP / WebSocket server (:mod:`tse_hmi.web_server`) runs on its own thread. The node finds
every line (namespace with a ``die/melt_temperature`` topic or a controller node; or the fixed
``lines`` parameter), subscribes each line's signals, ``events``, ``scheduler/weights``,
``excitation/*`` and ``/diagnostics``, polls the controllers' set-points and bounds, and runs
operator actions on the executor thread (a guard condition wakes it):

- mode: ``<line>/<controller>/enable`` (``std_srvs/SetBool``), the node's answer shown;
- set-points and tuning: ``<line>/<controller>/set_parameters`` (the node's rejection reason
  shown);
- manual N and F: published on ``drive/screw_speed/command`` / ``feeder/feed_rate/command``
  only in MANUAL and inside the controller's bounds; the manual blend on
  ``feeder/blend/command`` likewise, owned by the melt-index controller ``quality_controller``
  (its mode, ``blend.min`` / ``blend.max``);
- recording: ``<line>/recorder/start`` and ``stop`` (``std_srvs/Trigger``) when they exist;
- excitation abort: ``<line>/excitation/abort`` (``std_srvs/Trigger``);
- the quality loop's resets: ``<line>/quality_controller/reset`` and
  ``<line>/soft_sensor/reset_bias`` (``std_srvs/Trigger``, sent once: a repeated reset is
  not read as the state reached), the node's answer shown.

Lab results (``quality/lab/result``) are placed on the MI trend at their sample window's
middle (:mod:`tse_hmi.lab_points`: how the line's time is mapped onto the frame time), kept
per line (bounded) and served with ``/api/history`` as ``lab_points``.

Every write is audited to ``audit_file`` and published as JSON on the line's ``events``.
The simulator's timing reports on ``events`` (category ``timing``:
:mod:`tse_bringup.event_categories`) are counted per kind (``timing_events``: count, the
last one's sim time and detail) instead of being listed with the events.

Parameters (read-only unless said): ``users_file`` (required: no default user), ``host``
(127.0.0.1), ``port`` (8080; 0 = any free port), ``port_file``, ``tls_cert``/``tls_key``,
``allowed_origins``, ``audit_file``, ``lines``, ``update_rate_hz``, ``buffer_s``; live:
``stale_after_s``, ``writes_per_s``, ``write_burst``, ``service_timeout_s``.
"""
from __future__ import annotations

import concurrent.futures
import json
import math
import os
import queue
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.parameter import Parameter, parameter_value_to_python
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from tse_bringup.base_node import DiagLevel, ParamSpec, TseNode
from tse_bringup.event_categories import is_timing
from tse_bringup.node_main import run_node
from tse_bringup.qos import COMMAND_QOS, LATCHED_QOS, MEASUREMENT_SUB_QOS
from tse_hmi.alarms import SEVERITIES, AlarmTable
from tse_hmi.audit import AuditLog
from tse_hmi.recorder_answer import recorder_answer
from tse_hmi.auth import AuthError, SessionStore, UserStore
from tse_hmi.lab_points import ClockMap, LabPoints
from tse_hmi.signals import CATALOGUE, FrameBuffer, LatestTable, quality
from tse_hmi.validation import (CONTROLLER_KINDS, CONTROLLERS, MANUAL_TOPICS,
                                MELT_CONTROLLERS, QUALITY_CONTROLLERS,
                                QUALITY_SETPOINT_PARAMS, RESETS, SETPOINT_PARAMS, Action,
                                check_line_fresh, check_manual)
from tse_hmi.web_server import HmiWebServer, ServerConfig

__all__ = ['HmiNode', 'main']

#: controller kind -> its status topic (``std_msgs/String``); the others' status is the
#: message of their diagnostics
STATUS_TOPICS = {'mpc': 'mpc/status', 'pi': 'pi/status',
                 'quality': 'quality/controller/status'}
CONTROLLER_PARAMS = list(SETPOINT_PARAMS) + [
    'screw_speed.min_rpm', 'screw_speed.max_rpm', 'screw_speed.rate_rpm_s',
    'feed_rate.min_kg_h', 'feed_rate.max_kg_h', 'feed_rate.rate_kg_h_s']
QUALITY_PARAMS = list(QUALITY_SETPOINT_PARAMS) + [
    'blend.min', 'blend.max', 'blend.rate_per_s', 'grade_change.planned',
    'grade_change.band_pct']
#: controller -> the parameters polled from it (set-points, bounds, rates)
POLLED_PARAMS = {**{n: CONTROLLER_PARAMS for n in MELT_CONTROLLERS},
                 **{n: QUALITY_PARAMS for n in QUALITY_CONTROLLERS}}
# derived trend columns: the melt loop's set-points and bounds, the soft MI +- 2 sigma, the
# blend bounds of the MI loop, the regime weights
DERIVED = ['sp.melt_temperature', 'sp.melt_pressure', 'screw_speed.min_rpm',
           'screw_speed.max_rpm', 'feed_rate.min_kg_h', 'feed_rate.max_kg_h',
           'mi.lower_2s', 'mi.upper_2s', 'blend.min', 'blend.max'] + [
    f'h.{i}' for i in range(6)]
MAX_WEIGHTS = 6
_STALE_DIAG_S = 5.0
_START_ONLY = ('lines', 'allowed_origins')
_TRIGGER = 'die/melt_temperature'
_SLOW_PERIOD_S = 1.0
# queue of the events subscription: records come in bursts behind a stalled simulator (a
# pacing stall and its late commands together), and a burst must not push a drive trip out
# before the executor takes it; 1000 short strings cost little
_EVENTS_DEPTH = 1000
_LAB_TOPIC = 'quality/lab/result'
_LAB_PUSHED = 5          # newest lab points in every push (the page merges them by window)
# no QoS-event waitables per entity (rclpy's defaults add one or two each; with 40 entities
# they made up most of the executor's work per message)
_NO_SUB_EVENTS = SubscriptionEventCallbacks(use_default_callbacks=False)
_NO_PUB_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _default_audit_file() -> str:
    base = os.environ.get('XDG_STATE_HOME') or os.path.expanduser('~/.local/state')
    return str(Path(base) / 'tse_hmi' / 'audit.jsonl')


def _specs() -> list[ParamSpec]:
    return [
        ParamSpec('users_file', '', 'users file made with tse-hmi-user (required: there is no '
                  'default user or password)', read_only=True),
        ParamSpec('host', '127.0.0.1', 'listening address (not loopback: TLS required)',
                  read_only=True),
        ParamSpec('port', 8080, 'TCP port (0 = any free port, see port_file)', '', 0, 65535,
                  read_only=True),
        ParamSpec('port_file', '', 'write the bound port into this file (for scripts)',
                  read_only=True),
        ParamSpec('tls_cert', '', 'PEM certificate (chain) for HTTPS', read_only=True),
        ParamSpec('tls_key', '', 'PEM private key for HTTPS', read_only=True),
        ParamSpec('allowed_origins', [], "extra WebSocket/write Origins (e.g. "
                  "'https://hmi.plant:8443' behind a proxy; read at start)", item_type=str),
        ParamSpec('audit_file', '', 'audit log (JSON lines); empty = '
                  '$XDG_STATE_HOME/tse_hmi/audit.jsonl', read_only=True),
        ParamSpec('lines', [], 'namespaces served (empty = discover every line; read at start)',
                  item_type=str),
        ParamSpec('update_rate_hz', 10.0, 'page update and trend sampling rate', 'Hz', 1.0,
                  20.0, read_only=True),
        ParamSpec('buffer_s', 3600.0, 'trend history kept per line', 's', 60.0, 14400.0,
                  read_only=True),
        ParamSpec('discovery_period_s', 1.0, 'how often lines and controllers are looked for',
                  's', 0.2, 60.0, read_only=True),
        ParamSpec('param_poll_s', 1.0, "how often the controllers' set-points and bounds are "
                  'read', 's', 0.2, 60.0),
        ParamSpec('stale_after_s', 2.0, 'a sample older than this (wall time) is stale; a line '
                  'whose newest sample is older refuses writes', 's', 0.1, 60.0),
        ParamSpec('writes_per_s', 2.0, 'sustained writes per user', '1/s', 0.01, 100.0,
                  read_only=True),
        ParamSpec('write_burst', 10.0, 'burst of writes per user', '', 1.0, 1000.0,
                  read_only=True),
        ParamSpec('service_timeout_s', 5.0, 'longest wait for a node to answer', 's', 0.1,
                  60.0),
    ]


class _Controller:
    def __init__(self, name: str) -> None:
        self.name = name
        self.params: dict[str, float | None] = {}
        self.params_stamp = -math.inf
        self.mode: str | None = None
        self.status = ''
        self.level = 'STALE'
        self.last_answer = ''
        self.enable = None       # clients, made on the executor thread
        self.set_params = None
        self.get_params = None
        self.poll_pending = False


class _Line:
    def __init__(self, ns: str, buffer_rows: int, sim_time: bool) -> None:
        self.ns = ns
        # the station on sim time: the frames are on the line's clock (module doc of
        # tse_hmi.lab_points); else the line's clock, if it has one, is recorded per tick
        self.lab = LabPoints(ClockMap(buffer_rows, identity=sim_time))
        self.clock_sub = None
        self.line_clock_s: float | None = None
        # on sim time, a line with its own <ns>/clock (tse up --private-clock): its frames are
        # stamped with that clock, not this node's /clock (another line's sim time)
        self.own_clock = False
        self.latest = LatestTable([s.topic for s in CATALOGUE])
        self.frames = FrameBuffer([s.topic for s in CATALOGUE] + DERIVED, buffer_rows)
        self.controllers: dict[str, _Controller] = {}
        self.events: deque[dict] = deque(maxlen=50)
        # the simulator's timing reports, counted per kind (tse_bringup.event_categories):
        # listed, they pushed every event an operator acts on out of the 50 within seconds
        self.timing: dict[str, dict[str, Any]] = {}
        self.weights: list[float] = []
        self.weight_labels: list[str] = []
        self.excitation: dict[str, Any] = {}
        self.pubs: dict[str, Any] = {}
        self.subs: list[Any] = []
        self.subscribed: set[str] = set()
        self.snapshot = ''
        self.slow_json = ''
        self.last_t = -math.inf
        self.status_subs: dict[str, Any] = {}

    def path(self, rel: str) -> str:
        return (self.ns.rstrip('/') + '/' + rel) if self.ns != '/' else '/' + rel


class HmiNode(TseNode):
    """The ``hmi`` node (operator station)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('hmi', param_specs=_specs(), **kwargs)
        p = self.params
        if not p['users_file']:
            raise ValueError('users_file is required (there is no default user or password): '
                             'create one with `tse-hmi-user add NAME --role operator '
                             '--users-file PATH` and start with -p users_file:=PATH')
        if not Path(p['users_file']).is_file():
            raise ValueError(f'users_file {p["users_file"]} does not exist: create it with '
                             f'`tse-hmi-user add NAME --role operator --users-file '
                             f'{p["users_file"]}`')
        try:
            self.users = UserStore(p['users_file'])
        except AuthError as exc:
            raise ValueError(str(exc)) from None
        if len(self.users) == 0:
            raise ValueError(f'users_file {p["users_file"]} has no user: add one with '
                             'tse-hmi-user add')
        self._wall = Clock(clock_type=ClockType.STEADY_TIME)
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._rows = int(p['buffer_s'] * p['update_rate_hz'])
        self.alarms = AlarmTable()
        self._lines: dict[str, _Line] = {}
        self._fixed_lines = [x for x in p['lines'] if x]
        self._diag: dict[str, dict] = {}
        self._jobs: queue.Queue[Callable[[], None]] = queue.Queue()
        self._guard = self.create_guard_condition(self._run_jobs)
        self.audit = AuditLog(p['audit_file'] or _default_audit_file(), sink=self._publish_audit)
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 50,
                                 event_callbacks=_NO_SUB_EVENTS)
        for ns in self._fixed_lines:
            self._add_line(ns if ns.startswith('/') else '/' + ns)
        self._discover()
        self.create_timer(p['discovery_period_s'], self._discover, clock=self._wall)
        self.create_timer(p['param_poll_s'], self._poll_params, clock=self._wall)
        # the page is updated when T_m arrives (lowest latency), else by this timer
        self._period_s = 1.0 / p['update_rate_hz']
        self._min_tick_s = 0.9 * self._period_s
        self._last_trigger = -math.inf
        self._last_tick = -math.inf
        self._slow_dirty = True
        self._slow_stamp = -math.inf
        self.create_timer(1.0 / p['update_rate_hz'], self._on_timer_tick, clock=self._wall)
        config = ServerConfig(
            host=p['host'], port=p['port'], tls_cert=p['tls_cert'], tls_key=p['tls_key'],
            allowed_origins=[o for o in p['allowed_origins'] if o],
            writes_per_s=p['writes_per_s'], write_burst=p['write_burst'],
            action_timeout_s=p['service_timeout_s'] + 2.0)
        self.server = HmiWebServer(self, config, self.users, self.audit, SessionStore())
        port = self.server.start()
        scheme = 'https' if p['tls_cert'] else 'http'
        self.url = f'{scheme}://{p["host"]}:{port}/'
        if p['port_file']:
            tmp = p['port_file'] + '.tmp'
            Path(tmp).write_text(f'{port}\n')
            os.replace(tmp, p['port_file'])
        self.get_logger().info(f'operator station on {self.url} '
                               f'({len(self.users)} users, audit {self.audit.path})')

    def validate_parameters(self, proposed: dict[str, Any]) -> str | None:
        # empty-list parameters cannot be declared read-only (TseNode sets their type after
        # declaring them), so their live change is refused here
        for key in _START_ONLY:
            if key in self.params and proposed.get(key) != self.params[key]:
                return f'{key} is read at start: restart the node'
        return None

    # -- time ---------------------------------------------------------------------------------
    def wall_s(self) -> float:
        return self._wall.now().nanoseconds * 1e-9

    def ros_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # -- lines and discovery ------------------------------------------------------------------
    def _add_line(self, ns: str) -> _Line:
        line = _Line(ns, self._rows, self._sim_time)
        self._lines[ns] = line
        for topic in MANUAL_TOPICS:
            line.pubs[topic] = self.create_publisher(Float64, line.path(topic), COMMAND_QOS,
                                                     event_callbacks=_NO_PUB_EVENTS)
        line.pubs['events'] = self.create_publisher(String, line.path('events'), 50,
                                                    event_callbacks=_NO_PUB_EVENTS)
        self.get_logger().info(f'serving line {ns}')
        return line

    def _line_topics(self, line: _Line) -> dict[str, tuple]:
        """Relative topic -> (type, callback, qos) of everything a line may publish."""
        out: dict[str, tuple] = {}
        for sig in CATALOGUE:
            qos = COMMAND_QOS if sig.group == 'command' else MEASUREMENT_SUB_QOS
            cb = (self._on_trigger_sample if sig.topic == _TRIGGER else self._on_sample)
            out[sig.topic] = (Float64, lambda msg, t=sig.topic, ln=line, f=cb:
                              f(ln, t, msg.data), qos)
        out['events'] = (String, lambda m, ln=line: self._on_event(ln, m), _EVENTS_DEPTH)
        out['scheduler/weights'] = (Float64MultiArray, lambda m, ln=line:
                                    self._on_weights(ln, m), MEASUREMENT_SUB_QOS)
        out['excitation/progress'] = (Float64, lambda m, ln=line: ln.excitation.update(
            progress=float(m.data), stamp=self.wall_s()), 10)
        out['excitation/metadata'] = (String, lambda m, ln=line:
                                      self._on_excitation_meta(ln, m), LATCHED_QOS)
        out[_LAB_TOPIC] = (Float64MultiArray, lambda m, ln=line: self._on_lab(ln, m),
                           LATCHED_QOS)
        return out

    def _subscribe_present(self, line: _Line, topic_names: set[str]) -> None:
        """Subscribe the line's topics that have appeared (fewer entities: less CPU per wait)."""
        if line.clock_sub is None:
            # a simulated line's clock: its own (tse up --private-clock) or /clock. Off sim
            # time it only places lab results (frames are on this node's system time); on
            # sim time this node's clock is /clock already, and a line's own clock stamps
            # that line's frames
            own = line.path('clock')
            if self._sim_time:
                topic = own if own in topic_names else None
            else:
                topic = own if own in topic_names else ('/clock' if '/clock' in topic_names
                                                         else None)
            line.own_clock = self._sim_time and topic is not None
            if line.own_clock and math.isfinite(line.last_t):
                # frames so far were on /clock (the line's clock showed up later): drop them,
                # one trend must not mix two sim times
                line.frames = FrameBuffer(line.frames.columns, line.frames.capacity)
                line.last_t = -math.inf
                self.get_logger().info(f'{line.ns}: own clock {own}: trend restarted on it')
            if topic is not None:
                line.clock_sub = self.create_subscription(
                    ClockMsg, topic, lambda m, ln=line: setattr(
                        ln, 'line_clock_s', m.clock.sec + 1e-9 * m.clock.nanosec),
                    MEASUREMENT_SUB_QOS, event_callbacks=_NO_SUB_EVENTS)
        for rel, (mtype, cb, qos) in self._line_topics(line).items():
            if rel in line.subscribed or line.path(rel) not in topic_names:
                continue
            line.subscribed.add(rel)
            line.subs.append(self.create_subscription(mtype, line.path(rel), cb, qos,
                                                      event_callbacks=_NO_SUB_EVENTS))

    def _discover(self) -> None:
        try:
            nodes = self.get_node_names_and_namespaces()
            topics = self.get_topic_names_and_types()
        except Exception:   # during shutdown
            return
        found = set()
        if not self._fixed_lines:
            suffix = '/die/melt_temperature'
            found |= {name[:-len(suffix)] or '/' for name, _ in topics
                      if name.endswith(suffix)}
            found |= {ns for name, ns in nodes if name in CONTROLLERS}
            for ns in sorted(found - set(self._lines)):
                self._add_line(ns)
        names = {name for name, _ in topics}
        for line in self._lines.values():
            self._subscribe_present(line, names)
        present = {(ns, name) for name, ns in nodes}
        for line in self._lines.values():
            for name in CONTROLLERS:
                there = (line.ns, name) in present
                if there and name not in line.controllers:
                    self._add_controller(line, name)
                elif not there and name in line.controllers:
                    self.get_logger().info(f'controller {line.ns}/{name} gone')
                    c = line.controllers.pop(name)
                    for cli in (c.enable, c.set_params, c.get_params):
                        self.destroy_client(cli)
                    sub = line.status_subs.pop(name, None)
                    if sub is not None:
                        self.destroy_subscription(sub)

    def _add_controller(self, line: _Line, name: str) -> None:
        c = _Controller(name)
        base = line.path(name)
        c.enable = self.create_client(SetBool, base + '/enable')
        c.set_params = self.create_client(SetParameters, base + '/set_parameters')
        c.get_params = self.create_client(GetParameters, base + '/get_parameters')
        topic = STATUS_TOPICS.get(CONTROLLER_KINDS[name])
        if topic is not None:
            line.status_subs[name] = self.create_subscription(
                String, line.path(topic),
                lambda m, cc=c: setattr(cc, 'status', m.data), 10,
                event_callbacks=_NO_SUB_EVENTS)
        line.controllers[name] = c
        self.get_logger().info(f'controller {base} found')
        self._poll_one(line, c)

    def _poll_params(self) -> None:
        for line in self._lines.values():
            for c in line.controllers.values():
                self._poll_one(line, c)

    def _poll_one(self, line: _Line, c: _Controller) -> None:
        if c.poll_pending or not c.get_params.service_is_ready():
            return
        c.poll_pending = True
        names = POLLED_PARAMS[c.name]
        fut = c.get_params.call_async(GetParameters.Request(names=names))

        def done(f, cc=c) -> None:
            cc.poll_pending = False
            res = f.result()
            if res is None:
                return
            cc.params = {n: parameter_value_to_python(v) for n, v in zip(names, res.values)}
            cc.params_stamp = self.wall_s()
        fut.add_done_callback(done)

    # -- subscriptions ------------------------------------------------------------------------
    def _on_event(self, line: _Line, msg: String) -> None:
        try:
            data = json.loads(msg.data)
            if not isinstance(data, dict):
                data = {'text': msg.data}
        except ValueError:
            data = {'text': msg.data}
        data['_received'] = time.time()
        if is_timing(data):
            kind = str(data.get('kind', ''))
            seen = line.timing.get(kind, {'count': 0})
            line.timing[kind] = {'kind': kind, 'count': seen['count'] + 1,
                                 'last_time_s': data.get('time_s'),
                                 'last_detail': data.get('detail')}
            return             # the counts go out with the next 1 Hz rebuild
        line.events.append(data)
        self._slow_dirty = True

    def _on_weights(self, line: _Line, msg: Float64MultiArray) -> None:
        line.weights = [float(v) for v in msg.data][:MAX_WEIGHTS]
        label = msg.layout.dim[0].label if msg.layout.dim else ''
        line.weight_labels = (label.split(',') if label else
                              [f'h{i + 1}' for i in range(len(line.weights))])

    def _on_excitation_meta(self, line: _Line, msg: String) -> None:
        try:
            meta = json.loads(msg.data)
        except ValueError:
            meta = {'text': msg.data}
        line.excitation['metadata'] = meta
        self._slow_dirty = True

    def _on_lab(self, line: _Line, msg: Float64MultiArray) -> None:
        # no clock topic on a station off sim time: the line runs on system time as well
        line.lab.clock.identity = self._sim_time or line.clock_sub is None
        point = line.lab.add_message(msg.data)
        if point is None and line.lab.last_problem:
            self.get_logger().warning(f'{line.ns}: {line.lab.last_problem}')
            line.lab.last_problem = ''

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = self.wall_s()
        for st in msg.status:
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            level = min(int(level), 3)
            values = {kv.key: kv.value for kv in st.values}
            self._diag[st.name] = {'name': st.name, 'level': SEVERITIES[level],
                                   'message': st.message, 'hardware_id': st.hardware_id,
                                   'values': values, 'stamp': now}
            line_ns = self._line_of(st.name, st.hardware_id)
            self._alarm(st.name, level >= 1, SEVERITIES[level], st.message, time.time(),
                        line=line_ns)
            line = self._lines.get(line_ns)
            if line is not None:
                node = st.name.split(':')[0]
                cname = node.rsplit('/', 1)[-1]
                c = line.controllers.get(cname)
                # the node's own status, not a component of it (``<node>: links``)
                if c is not None and node == line.path(cname) and st.name == node:
                    c.mode = values.get('mode', c.mode)
                    c.level = SEVERITIES[level]
                    if CONTROLLER_KINDS[cname] not in STATUS_TOPICS:
                        c.status = st.message

    def _line_of(self, name: str, hardware_id: str) -> str:
        if hardware_id in self._lines:
            return hardware_id
        node = name.split(':')[0]
        return node.rsplit('/', 1)[0] or '/'

    def _on_sample(self, line: _Line, topic: str, value: float) -> None:
        line.latest.put(topic, value, self.wall_s())

    def _on_trigger_sample(self, line: _Line, topic: str, value: float) -> None:
        """T_m arrived: update the page now (at most at update_rate_hz), not at the next tick."""
        now = self.wall_s()
        line.latest.put(topic, value, now)
        self._last_trigger = now
        if now - self._last_tick >= self._min_tick_s:
            self._on_tick()

    def _on_timer_tick(self) -> None:
        # only while T_m does not drive the updates (no line publishing, or slower than the
        # update rate); racing the data-driven ticks would delay every T_m by up to a period
        now = self.wall_s()
        if (now - self._last_trigger > 2.0 * self._period_s
                and now - self._last_tick >= self._min_tick_s):
            self._on_tick()

    # -- update tick --------------------------------------------------------------------------
    def _alarm(self, *args, **kwargs) -> None:
        if self.alarms.update(*args, **kwargs) is not None:
            self._slow_dirty = True

    def _on_tick(self) -> None:
        now_w, now_r, wall_epoch = self.wall_s(), self.ros_s(), time.time()
        self._last_tick = now_w
        stale = self.params['stale_after_s']
        for key, d in list(self._diag.items()):
            if now_w - d['stamp'] > _STALE_DIAG_S:
                self._alarm(key, True, 'STALE', f'no diagnostics for {now_w - d["stamp"]:.0f} s',
                            wall_epoch, line=self._line_of(key, d['hardware_id']))
        slow = self._slow_dirty or now_w - self._slow_stamp >= _SLOW_PERIOD_S
        if slow:
            self._slow_dirty, self._slow_stamp = False, now_w
        for line in self._lines.values():
            row: dict[str, float] = {}
            signals = []
            for sig in CATALOGUE:
                value, stamp, count = line.latest.get(sig.topic)
                age = None if stamp is None else now_w - stamp
                q = quality(value, age, stale, sig.lo, sig.hi)
                if q in ('fresh', 'range'):
                    row[sig.topic] = value
                signals.append({'topic': sig.topic, 'label': sig.label, 'unit': sig.unit,
                                'value': value if value is not None and math.isfinite(value)
                                else None, 'age': age, 'quality': q})
                if sig.group == 'measurement' and sig.topic.startswith('die/') and count:
                    self._alarm(f'{line.ns}: signal {sig.topic}', q != 'fresh',
                                'ERROR' if q != 'range' else 'WARN',
                                f'{sig.label}: {q}', wall_epoch, line=line.ns)
            ctrl = self._active_controller(line)
            if ctrl is not None:
                cp = ctrl.params
                row['sp.melt_temperature'] = cp.get('setpoint.melt_temperature')
                row['sp.melt_pressure'] = cp.get('setpoint.melt_pressure')
                for k in ('screw_speed.min_rpm', 'screw_speed.max_rpm', 'feed_rate.min_kg_h',
                          'feed_rate.max_kg_h'):
                    row[k] = cp.get(k)
            qc = self._active_controller(line, QUALITY_CONTROLLERS)
            if qc is not None:
                row['blend.min'] = qc.params.get('blend.min')
                row['blend.max'] = qc.params.get('blend.max')
            mi, sd = row.get('quality/melt_index'), row.get('quality/melt_index/std')
            if mi is not None and sd is not None:
                row['mi.lower_2s'], row['mi.upper_2s'] = mi - 2.0 * sd, mi + 2.0 * sd
            for i, w in enumerate(line.weights):
                row[f'h.{i}'] = w
            t_line = line.line_clock_s if line.own_clock else now_r
            if t_line is not None and t_line > line.last_t:
                line.frames.append(t_line, row)
                line.last_t = t_line
                if (not line.own_clock and line.clock_sub is not None
                        and line.line_clock_s is not None):
                    line.lab.clock.record(line.line_clock_s, now_r)
            if t_line is None:         # its own clock has not ticked yet: no time to show
                t_line = line.last_t if math.isfinite(line.last_t) else 0.0
            fast = json.dumps(self._snapshot(line, t_line, now_w, signals, row),
                              default=str, allow_nan=False)
            if slow or not line.slow_json:
                line.slow_json = json.dumps(self._slow_part(line, now_w), default=str,
                                            allow_nan=False)
            line.snapshot = fast[:-1] + ', ' + line.slow_json[1:]
        self.server.notify()

    def _active_controller(self, line: _Line,
                           names: tuple[str, ...] = MELT_CONTROLLERS) -> _Controller | None:
        """Of the controllers ``names`` present (default: the T_m/P_m loops), the one in
        AUTO, else the first one."""
        present = [c for c in line.controllers.values() if c.name in names]
        for c in present:
            if c.mode == 'auto':
                return c
        return next(iter(present), None)

    def _snapshot(self, line: _Line, now_r: float, now_w: float, signals: list,
                  row: dict) -> dict:
        ctrls = []
        for c in line.controllers.values():
            ctrls.append({'name': c.name, 'mode': c.mode, 'status': c.status, 'level': c.level,
                          'kind': 'quality' if c.name in QUALITY_CONTROLLERS else 'melt',
                          'last_answer': c.last_answer,
                          'params': {k: v for k, v in c.params.items() if v is not None},
                          'params_age': now_w - c.params_stamp
                          if math.isfinite(c.params_stamp) else None})
        frame = {'t': now_r, 'values': {k: v for k, v in row.items()
                                        if v is not None and math.isfinite(v)}}
        return {'type': 'update', 'line': line.ns, 't': now_r, 'wall': time.time(),
                'signals': signals, 'frame': frame, 'controllers': ctrls,
                'active_controller': (self._active_controller(line) or _Controller('')).name,
                'weights': {'labels': line.weight_labels, 'values': line.weights},
                'lab_points': line.lab.window(newest=_LAB_PUSHED),
                'newest_age': _finite(line.latest.newest_age(now_w)),
                'stale_after_s': self.params['stale_after_s']}

    def _slow_part(self, line: _Line, now_w: float) -> dict:
        """Diagnostics, alarms, events, audit, excitation: rebuilt at 1 Hz or on a change."""
        diags = [{k: v for k, v in d.items() if k != 'stamp'} | {'age': now_w - d['stamp']}
                 for d in self._diag.values()
                 if self._line_of(d['name'], d['hardware_id']) == line.ns]
        diags.sort(key=lambda d: d['name'])
        exc = dict(line.excitation)
        if 'stamp' in exc:
            exc['age'] = now_w - exc.pop('stamp')
        meta = exc.get('metadata')
        if isinstance(meta, dict):   # the whole sequence can be long: send a bounded summary
            exc['metadata'] = {k: (v if len(json.dumps(v, default=str)) < 4000 else
                                   f'<{type(v).__name__} of {len(v)}>')
                               for k, v in meta.items()}
        return {'lines': sorted(self._lines), 'diagnostics': diags,
                'alarms': [a for a in self.alarms.listing() if a['line'] in (line.ns, '/')],
                'events': list(line.events)[-30:][::-1], 'audit': self.audit.recent(20),
                'timing_events': sorted(line.timing.values(), key=lambda t: t['kind']),
                'excitation': exc}

    # -- backend interface of the web server (called from its thread) -------------------------
    def lines(self) -> list[str]:
        return sorted(self._lines)

    def controllers(self) -> dict[str, list[str]]:
        return {ns: list(line.controllers) for ns, line in list(self._lines.items())}

    def snapshot_json(self, line: str) -> str:
        ln = self._lines.get(line)
        return ln.snapshot if ln is not None else ''

    def history(self, line: str, span_s: float, period_s: float) -> dict:
        ln = self._lines[line]
        t, data = ln.frames.window(span_s, period_s, max_points=4000)
        lab = ln.lab.window(float(t[0]) if t.size else -math.inf)
        return {'line': line, 't': t.tolist(), 'lab_points': lab,
                'series': {k: [None if not math.isfinite(x) else x for x in v.tolist()]
                           for k, v in data.items()}}

    def csv(self, line: str, span_s: float, period_s: float,
            between: tuple[float, float] | None = None) -> str:
        return self._lines[line].frames.to_csv(span_s, period_s, between=between)

    def execute(self, action: Action, user: str) -> concurrent.futures.Future:
        """Run ``action`` on the executor thread; the future resolves to the answer dict."""
        fut: concurrent.futures.Future = concurrent.futures.Future()

        def job() -> None:
            try:
                self._execute(action, user, fut)
            except Exception as exc:   # answer the page rather than kill the executor
                if not fut.done():
                    fut.set_result({'ok': False, 'message': f'internal error: {exc}'})
        self._jobs.put(job)
        self._guard.trigger()
        return fut

    def _run_jobs(self) -> None:
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                return
            job()

    # -- actions (executor thread) ------------------------------------------------------------
    def _answer(self, fut, ok: bool, message: str, old: Any = None, new: Any = None) -> None:
        if not fut.done():
            fut.set_result({'ok': ok, 'message': message, 'old': old, 'new': new})

    def _call(self, client, request, fut, on_result: Callable[[Any, bool], None], what: str,
              missing: str = '', transient: bool = False, resend: bool = False) -> None:
        """Call when the client has matched the service, within ``service_timeout_s``.

        A client made for this call (record, abort) matches its service some milliseconds
        after it is created, and a node that has just started is discovered by this node
        later than by others; the wait is a wall timer polling readiness, so the executor
        keeps serving the page meanwhile. ``missing``: the answer when the service is still
        not there at the end (default: not available). ``transient``: the client was made
        for this call and is destroyed when the service never came or never answered
        (``on_result`` destroys it otherwise). ``resend``: see ``_send``.
        """
        timeout = self.params['service_timeout_s']
        if client.service_is_ready():
            self._send(client, request, fut, on_result, what, timeout, transient, resend)
            return
        t_end = time.monotonic() + timeout
        poll = None

        def check() -> None:
            if client.service_is_ready():
                self.destroy_timer(poll)
                self._send(client, request, fut, on_result, what, t_end - time.monotonic(),
                           transient, resend)
            elif time.monotonic() >= t_end:
                self.destroy_timer(poll)
                if transient:
                    self.destroy_client(client)
                self._answer(fut, False,
                             missing or f'{what}: service not available: nothing sent')
        poll = self.create_timer(0.02, check, clock=self._wall)

    def _send(self, client, request, fut, on_result: Callable[[Any, bool], None], what: str,
              timeout: float, transient: bool = False, resend: bool = False) -> None:
        """Send ``request``; ``on_result(response, resent)`` gets the first reply in time.

        ``resend``: a server drops its reply when its response writer has not matched the
        client's reader 100 ms after the request came (rmw_fastrtps: "client will not receive
        response"), which a fresh client on a loaded machine can meet. So when half of
        ``timeout`` passed without a reply, the same request goes once more on the now matched
        client, and ``resent`` tells ``on_result`` that the first one may have taken effect.
        Only for requests whose repetition answers with the state reached (recorder start and
        stop: "already recording to ...", "not recording").
        """
        timeout = max(timeout, 0.1)
        calls = [client.call_async(request)]
        timers: dict[str, Any] = {}

        def stop_timers() -> None:
            for t in timers.values():
                self.destroy_timer(t)
            timers.clear()

        def expire() -> None:
            stop_timers()
            if not fut.done():
                for c in calls:
                    c.cancel()
                if transient:
                    self.destroy_client(client)
                self._answer(fut, False, f'{what}: no answer within {timeout:g} s')

        def done(c) -> None:
            if c.cancelled() or fut.done():
                return
            stop_timers()
            for other in calls:
                if other is not c:
                    other.cancel()
            try:
                on_result(c.result(), c is not calls[0])
            except Exception as exc:
                self._answer(fut, False, f'{what}: {exc}')

        def again() -> None:
            self.destroy_timer(timers.pop('again'))
            if not fut.done():
                self.get_logger().warning(f'{what}: no reply after {timeout / 2:g} s: '
                                          'sending the request once more')
                calls.append(client.call_async(request))
                calls[-1].add_done_callback(done)

        timers['expire'] = self.create_timer(timeout, expire, clock=self._wall)
        if resend:
            timers['again'] = self.create_timer(timeout / 2, again, clock=self._wall)
        calls[0].add_done_callback(done)

    def _execute(self, a: Action, user: str, fut) -> None:
        now_w = self.wall_s()
        if a.action == 'ack':
            try:
                old, new = self.alarms.acknowledge(a.name, user, time.time())
            except KeyError as exc:
                self._answer(fut, False, str(exc.args[0]))
                return
            self._slow_dirty = True
            self._answer(fut, True, f'acknowledged ({old} -> {new})', old, new)
            return
        line = self._lines[a.line]
        if a.action == 'ack_all':
            n = 0
            for al in self.alarms.listing():
                if al['line'] in (line.ns, '/') and al['state'].startswith('unack'):
                    self.alarms.acknowledge(al['key'], user, time.time())
                    n += 1
            self._answer(fut, True, f'{n} alarm(s) acknowledged', None, n)
            return
        if a.action == 'abort_excitation':
            cli = self.create_client(Trigger, line.path('excitation/abort'))

            def res_abort(r, _resent: bool) -> None:
                self.destroy_client(cli)
                self._answer(fut, bool(r.success), r.message)
            self._call(cli, Trigger.Request(), fut, res_abort, 'excitation abort',
                       transient=True)
            return
        if a.action == 'record':
            verb = 'start' if a.value else 'stop'
            cli = self.create_client(Trigger, line.path(f'recorder/{verb}'))
            missing = (f'recorder has no ~/{verb} service on {line.ns} (record with '
                       '`tse record` or the graph\'s recorder node)')

            def res_rec(r, resent: bool) -> None:
                self.destroy_client(cli)
                self._answer(fut, *recorder_answer(verb, bool(r.success), r.message, resent))
            self._call(cli, Trigger.Request(), fut, res_rec, f'recorder {verb}', missing,
                       transient=True, resend=True)
            return
        plant_write = a.action in ('setpoint', 'manual', 'tune', *RESETS) or (
            a.action == 'mode' and a.value)
        if plant_write:
            why = check_line_fresh(line.latest.newest_age(now_w), self.params['stale_after_s'],
                                   line.ns)
            if why:
                self._answer(fut, False, why)
                return
        if a.action in RESETS:
            self._reset(line, a, fut)
            return
        c = line.controllers.get(a.controller)
        if a.action == 'manual':
            owners = MANUAL_TOPICS[a.name].controllers
            c = self._active_controller(line, owners)
            if c is None:
                self._answer(fut, False, f'no controller owning {a.name} on {line.ns} (one of '
                             f'{list(owners)}): nothing sent')
                return
        if c is None:
            self._answer(fut, False, f'no controller on {line.ns}: nothing sent')
            return
        if a.action == 'mode':
            old = c.mode

            def res_mode(r, _resent: bool) -> None:
                c.last_answer = ('accepted: ' if r.success else 'refused: ') + r.message
                if r.success:
                    c.mode = 'auto' if a.value else 'manual'
                self._answer(fut, bool(r.success), r.message, old,
                             'auto' if a.value else 'manual')
            self._call(c.enable, SetBool.Request(data=bool(a.value)), fut, res_mode,
                       f'{c.name}/enable')
            return
        if a.action in ('setpoint', 'tune'):
            old = c.params.get(a.name)
            # validation let a bool through only for a switch (BOOL_TUNING): sent as a bool
            # parameter, so the node's own type check and validation answer
            if isinstance(a.value, bool):
                param, shown = Parameter(a.name, Parameter.Type.BOOL, a.value), (
                    'true' if a.value else 'false')
            else:
                param = Parameter(a.name, Parameter.Type.DOUBLE, float(a.value))
                shown = f'{a.value:g}'
            req = SetParameters.Request(parameters=[param.to_parameter_msg()])

            def res_param(r, _resent: bool) -> None:
                result = r.results[0]
                if result.successful:
                    c.params[a.name] = a.value
                    self._poll_one(line, c)
                    self._answer(fut, True, f'{a.name} = {shown}', old, a.value)
                else:
                    self._answer(fut, False, f'{c.name} refused: {result.reason}', old,
                                 a.value)
            self._call(c.set_params, req, fut, res_param, f'{c.name}/set_parameters')
            return
        if a.action == 'manual':
            if now_w - c.params_stamp > 3 * self.params['param_poll_s'] + 1.0:
                self._answer(fut, False, f'bounds of {c.name} not read recently: nothing sent')
                return
            why = check_manual(a.name, a.value, c.mode, c.params)
            if why:
                self._answer(fut, False, why)
                return
            old, _, _ = line.latest.get(a.name)
            line.pubs[a.name].publish(Float64(data=float(a.value)))
            self._answer(fut, True, f'{a.name} = {a.value:g} sent', old, a.value)
            return
        self._answer(fut, False, f'unsupported action {a.action}')

    def _reset(self, line: _Line, a: Action, fut) -> None:
        """Call a quality node's ``std_srvs/Trigger`` reset (:data:`RESETS`); the answer is
        the node's own message. Sent once (no ``resend``): a second reset after a lost reply
        would clear state built up since the first, and its answer would not tell."""
        spec = RESETS[a.action]
        name = f'{spec.node}/{spec.service}'
        old: Any = None
        if a.action == 'reset_bias':
            old, _, _ = line.latest.get('quality/melt_index/bias')
        cli = self.create_client(Trigger, line.path(name))
        c = line.controllers.get(spec.node)

        def res_reset(r, _resent: bool) -> None:
            self.destroy_client(cli)
            if c is not None:
                c.last_answer = (f'{spec.service}: ' + ('accepted: ' if r.success else
                                                       'refused: ') + r.message)
            self._answer(fut, bool(r.success), f'{name}: {r.message}', old,
                         0.0 if a.action == 'reset_bias' and r.success else spec.service)
        self._call(cli, Trigger.Request(), fut, res_reset, name,
                   f'no {name} service on {line.ns}: nothing sent', transient=True)

    def _publish_audit(self, rec: dict) -> None:
        self._slow_dirty = True
        msg = String(data=json.dumps(rec, sort_keys=True, default=str))
        targets = [self._lines[rec['line']]] if rec.get('line') in self._lines else list(
            self._lines.values())
        for line in targets:
            line.pubs['events'].publish(msg)

    # -- diagnostics and shutdown -------------------------------------------------------------
    def diagnostics(self):
        clients = self.server.clients if hasattr(self, 'server') else 0
        values = {'url': getattr(self, 'url', ''), 'clients': clients,
                  'lines': ','.join(sorted(self._lines)) or 'none'}
        if not self._lines:
            return [self.make_status(DiagLevel.WARN, 'no line found yet', values)]
        return [self.make_status(DiagLevel.OK, f'serving {len(self._lines)} line(s), '
                                 f'{clients} client(s)', values)]

    def on_shutdown(self) -> None:
        if hasattr(self, 'server'):
            self.server.stop()


def main(args: list[str] | None = None) -> int:
    return run_node(HmiNode, args)


if __name__ == '__main__':
    import sys
    sys.exit(main())
