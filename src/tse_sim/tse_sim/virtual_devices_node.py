"""ROS node ``virtual_devices``: the simulated extruder behind a virtual PLC and feeder.

Runs :class:`tse_sim.virtual_devices.VirtualDevices` (plant core in sim time, OPC UA server,
Modbus TCP server and/or Modbus RTU on a serial pty) and publishes:

- ``/clock`` (``rosgraph_msgs/Clock``): the plant time, one tick per step; with
  ``real_time_factor`` > 1 the plant runs faster than the wall clock;
- ``~/applied/screw_speed`` and ``~/applied/feed_rate`` (``std_msgs/Float64``): the commands
  the plant's actuators follow after each step (what the plant "sees");
- with ``mirror_namespace`` set, every measurement topic directly under that namespace (the
  values the direct simulator would publish), to compare with what the bridges publish.

The measurement topics themselves come from the bridges (``plc_bridge``, ``feeder_bridge``).
Faults for tests are parameters (``fault.opcua.*``, ``fault.modbus.*``, applied when set) and
``std_srvs/Trigger`` services: ``~/clear_faults``, ``~/opcua/stop`` and ``~/opcua/start``
(take the PLC off the network, sockets and sessions closed, and put it back, while the plant
and the PLC's values keep going).
"""
from __future__ import annotations

import queue
import sys
from typing import Any

from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from tse_bringup.base_node import DiagLevel, ParamSpec
from tse_bringup.node_main import run_node
from tse_drivers.register_server import FAULT_MODES, RegisterServerSettings
from tse_drivers.setup_node import SetupNode
from tse_drivers.tag_server import TagServerSettings
from tse_sim.virtual_devices import StepRecord, VirtualDevices, VirtualDevicesSettings
from tse_sim.virtual_plc import OPCUA_FAULTS

__all__ = ['VirtualDevicesNode', 'main']


def _csv(text: str) -> list[str]:
    return [x.strip() for x in text.split(',') if x.strip()]


def _check_users(text: str) -> str | None:
    for item in _csv(text):
        if ':' not in item or not item.split(':', 1)[0]:
            return f'opcua.users entry {item!r} is not user:password'
    return None


def _check_modes(text: str) -> str | None:
    modes = _csv(text)
    bad = set(modes) - {'None', 'Sign', 'SignAndEncrypt'}
    if not modes or bad:
        return f'opcua.security_modes {text!r}: comma-separated None, Sign, SignAndEncrypt'
    return None


_SPECS = (
    ParamSpec('profile', 'thesis_ch6', 'plant profile (name or YAML path)', read_only=True),
    ParamSpec('seed', 0, 'seed of the plant noise', '', 0, 2 ** 31 - 1, read_only=True),
    ParamSpec('publish_rate_hz', 10.0, 'device update rate = 1 / plant step (as the direct '
              'simulator)', 'Hz', 1.0, 100.0, read_only=True),
    ParamSpec('real_time_factor', 1.0, 'simulated seconds per wall second', '', 0.01, 100.0,
              read_only=True),
    ParamSpec('noise', True, 'plant noise and disturbances', read_only=True),
    ParamSpec('tag_table', 'plc_tags', "the PLC's tag table (name or path)", read_only=True),
    ParamSpec('register_map', 'feeder_registers', "the feeder's register map", read_only=True),
    ParamSpec('opcua.enabled', True, 'serve the virtual PLC', read_only=True),
    ParamSpec('opcua.host', '127.0.0.1', 'listen address of the OPC UA server', read_only=True),
    ParamSpec('opcua.port', 4840, 'OPC UA port', '', 1, 65535, read_only=True),
    ParamSpec('opcua.security_modes', 'None', 'offered endpoints, comma-separated None, Sign, '
              'SignAndEncrypt (Basic256Sha256)', read_only=True, validator=_check_modes),
    ParamSpec('opcua.certificate', '', 'server certificate (needed for Sign/SignAndEncrypt)',
              read_only=True),
    ParamSpec('opcua.private_key', '', 'server private key', read_only=True),
    ParamSpec('opcua.users', '', "comma-separated user:password ('' = anonymous)",
              read_only=True, validator=_check_users),
    ParamSpec('opcua.trusted_client_certificates', '', "comma-separated client certificate "
              "files ('' = accept any)", read_only=True),
    ParamSpec('opcua.write_only_commands', False, 'set-point tags writable but not readable '
              '(a DAC-like one-way path)', read_only=True),
    ParamSpec('modbus.tcp_enabled', True, 'serve the virtual feeder over Modbus TCP',
              read_only=True),
    ParamSpec('modbus.host', '127.0.0.1', 'listen address of the Modbus TCP server',
              read_only=True),
    ParamSpec('modbus.tcp_port', 5020, 'Modbus TCP port', '', 1, 65535, read_only=True),
    ParamSpec('modbus.rtu_port', '', "serial device of the Modbus RTU server ('' = none)",
              read_only=True),
    ParamSpec('modbus.baudrate', 19200, 'RTU baud rate', 'bit/s', 300, 4_000_000,
              read_only=True),
    ParamSpec('modbus.parity', 'none', 'RTU parity (ptys support none only)',
              choices=('none', 'even', 'odd'), read_only=True),
    ParamSpec('modbus.stopbits', 2, 'RTU stop bits', '', 1, 2, read_only=True),
    ParamSpec('fault.opcua.mode', 'none', 'OPC UA fault injected into the PLC tags',
              choices=OPCUA_FAULTS),
    ParamSpec('fault.opcua.topics', '', "comma-separated tag topics ('' = all)"),
    ParamSpec('fault.opcua.count', 0, 'samples the OPC UA fault lasts (0 = until cleared)', '',
              0, 1_000_000),
    ParamSpec('fault.modbus.mode', 'none', 'Modbus fault injected into the feeder responses',
              choices=FAULT_MODES),
    ParamSpec('fault.modbus.count', 0, 'responses the Modbus fault lasts (0 = until cleared)',
              '', 0, 1_000_000),
    ParamSpec('fault.modbus.exception_code', 4, 'exception code of the exception fault', '',
              1, 11),
    ParamSpec('mirror_namespace', '', "also publish the plant's measurements under this "
              "namespace ('' = off)", read_only=True),
)


class VirtualDevicesNode(SetupNode):
    """Virtual PLC + virtual feeder around the plant core (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('virtual_devices', param_specs=_SPECS, **kwargs)

    def _setup(self) -> None:
        p = self.params
        opcua = None
        if p['opcua.enabled']:
            users = dict(item.split(':', 1) for item in _csv(p['opcua.users']))
            opcua = TagServerSettings(
                port=p['opcua.port'], host=p['opcua.host'],
                security_modes=tuple(_csv(p['opcua.security_modes'])),
                certificate=p['opcua.certificate'], private_key=p['opcua.private_key'],
                users=users,
                trusted_client_certificates=tuple(_csv(p['opcua.trusted_client_certificates'])),
                write_only_commands=p['opcua.write_only_commands'])
        modbus = []
        if p['modbus.tcp_enabled']:
            modbus.append(RegisterServerSettings(transport='tcp', host=p['modbus.host'],
                                                 port=p['modbus.tcp_port']))
        if p['modbus.rtu_port']:
            modbus.append(RegisterServerSettings(
                transport='rtu', serial_port=p['modbus.rtu_port'], baudrate=p['modbus.baudrate'],
                parity={'none': 'N', 'even': 'E', 'odd': 'O'}[p['modbus.parity']],
                stopbits=p['modbus.stopbits']))
        settings = VirtualDevicesSettings(
            profile=p['profile'], seed=p['seed'], dt_s=1.0 / p['publish_rate_hz'],
            real_time_factor=p['real_time_factor'], noise=p['noise'], opcua=opcua,
            modbus=tuple(modbus), tag_table=p['tag_table'], register_map=p['register_map'])
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._gc = self.create_guard_condition(self._drain)
        self._closed = False
        self.devices = VirtualDevices(settings, on_step=self._on_step)
        self._clock_pub = self.create_publisher(ClockMsg, '/clock', 10)
        self._applied = {
            'speed': self.create_publisher(Float64, '~/applied/screw_speed', 100),
            'feed': self.create_publisher(Float64, '~/applied/feed_rate', 100)}
        mirror = p['mirror_namespace'].strip('/')
        self._mirror = {}
        if mirror:
            self._mirror = {t.topic: self.create_publisher(Float64, f'/{mirror}/{t.topic}', 10)
                            for t in self.devices.table.tags}
            self._mirror['feeder/feed_rate'] = self.create_publisher(
                Float64, f'/{mirror}/feeder/feed_rate', 10)
        self.create_service(Trigger, '~/clear_faults', self._srv_clear)
        self.create_service(Trigger, '~/opcua/stop', self._srv_opcua_stop)
        self.create_service(Trigger, '~/opcua/start', self._srv_opcua_start)
        self._prev_overruns = 0
        self.devices.start()
        self._apply_faults(self.params)
        where = []
        if opcua:
            where.append(f'OPC UA {opcua.url} ({",".join(opcua.security_modes)})')
        for m in modbus:
            where.append(f'Modbus TCP {m.host}:{m.port}' if m.transport == 'tcp'
                         else f'Modbus RTU {m.serial_port} {m.baudrate} baud')
        self.get_logger().info(f'virtual devices: {"; ".join(where) or "none"}; plant '
                               f'{p["profile"]} seed {p["seed"]}, x{p["real_time_factor"]:g}')

    # -- plant steps (I/O thread -> executor) -------------------------------------------------
    def _on_step(self, rec: StepRecord) -> None:
        self._q.put(rec)
        if not self._closed:
            try:
                self._gc.trigger()
            except Exception:
                self._closed = True

    def _drain(self) -> None:
        while True:
            try:
                rec = self._q.get_nowait()
            except queue.Empty:
                return
            msg = ClockMsg()
            sec = int(rec.sim_time_s)
            msg.clock.sec = sec
            msg.clock.nanosec = int(round((rec.sim_time_s - sec) * 1e9))
            self._clock_pub.publish(msg)
            self._applied['speed'].publish(Float64(data=float(rec.applied.screw_speed_rpm)))
            self._applied['feed'].publish(Float64(data=float(rec.applied.feed_rate_kg_h)))
            for topic, pub in self._mirror.items():
                v = rec.topics.get(topic)
                if v is not None:
                    pub.publish(Float64(data=float(v)))

    # -- faults ------------------------------------------------------------------------------
    def validate_parameters(self, proposed: dict[str, Any]) -> str | None:
        if proposed['fault.modbus.mode'] == 'crc' and not proposed['modbus.rtu_port']:
            return "fault.modbus.mode 'crc' needs the RTU server (modbus.rtu_port)"
        topics = set(_csv(proposed['fault.opcua.topics']))
        unknown = topics - set(self.devices.table.topics) if hasattr(self, 'devices') else set()
        if unknown:
            return f'fault.opcua.topics: {sorted(unknown)} are not PLC tags'
        return None

    def _apply_faults(self, params: dict[str, Any]) -> None:
        d = self.devices
        if d.plc is not None:
            d.set_opcua_fault(params['fault.opcua.mode'], _csv(params['fault.opcua.topics']),
                              params['fault.opcua.count'])
        if d.feeder is not None:
            d.set_modbus_fault(params['fault.modbus.mode'], params['fault.modbus.count'],
                               params['fault.modbus.exception_code'])

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if any(k.startswith('fault.') for k in changed):
            self._apply_faults(self.params)
            self.get_logger().warning(
                f'faults: OPC UA {self.params["fault.opcua.mode"]} '
                f'({self.params["fault.opcua.topics"] or "all"}, '
                f'count {self.params["fault.opcua.count"]}), Modbus '
                f'{self.params["fault.modbus.mode"]} (count {self.params["fault.modbus.count"]})')

    def _srv_clear(self, request: Trigger.Request, response: Trigger.Response
                   ) -> Trigger.Response:
        d = self.devices
        if d.plc is not None:
            d.set_opcua_fault('none')
        if d.feeder is not None:
            d.set_modbus_fault('none')
        response.success = True
        response.message = 'faults cleared (the fault.* parameters keep their values)'
        return response

    def _srv_opcua_stop(self, request: Trigger.Request, response: Trigger.Response
                        ) -> Trigger.Response:
        try:
            self.devices.stop_opcua()
            response.success, response.message = True, 'OPC UA server stopped'
            self.get_logger().warning('OPC UA server stopped on request')
        except Exception as exc:
            response.success, response.message = False, f'stop failed: {exc}'
        return response

    def _srv_opcua_start(self, request: Trigger.Request, response: Trigger.Response
                         ) -> Trigger.Response:
        try:
            self.devices.start_opcua()
            response.success, response.message = True, 'OPC UA server started'
            self.get_logger().info('OPC UA server started on request')
        except Exception as exc:
            response.success, response.message = False, f'start failed: {exc}'
        return response

    # -- diagnostics --------------------------------------------------------------------------
    def diagnostics(self) -> list:
        snap = self.devices.snapshot()
        overruns = snap['overruns']
        grew = overruns > self._prev_overruns
        self._prev_overruns = overruns
        faults = [f'{k}={snap[k]}' for k in ('opcua_fault', 'modbus_fault')
                  if snap[k] not in ('none', 'n/a')]
        if grew:
            level, msg = DiagLevel.WARN, 'plant loop overran (cannot keep real_time_factor)'
        elif faults:
            level, msg = DiagLevel.WARN, 'fault injected: ' + ', '.join(faults)
        elif 'down' in snap['opcua']:
            level, msg = DiagLevel.WARN, 'OPC UA server stopped'
        else:
            level, msg = DiagLevel.OK, f'running, sim time {snap["sim_time_s"]} s'
        return [self.make_status(level, msg, snap)]

    def on_shutdown(self) -> None:
        """Stop the plant loop and the servers; idempotent."""
        self._closed = True
        if hasattr(self, 'devices'):
            self.devices.stop()

    def destroy_node(self) -> None:
        self.on_shutdown()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    return run_node(VirtualDevicesNode, args)


if __name__ == '__main__':
    sys.exit(main())
