"""ROS node ``feeder_bridge``: the loss-in-weight feeder over Modbus RTU or TCP.

A thin adapter around :class:`tse_drivers.feeder_link.FeederLink` (pymodbus client in its own
thread): the actual feed rate is published on ``feeder/feed_rate`` (``std_msgs/Float64``,
kg/h; nothing when the value is invalid or stale), commands on ``feeder/feed_rate/command``
go through the link's guard (bounds, rate limit, watchdog) to the set-point register (on
arrival with ``write_on_command``, at most every ``min_command_interval_s``, and in every
poll), the set-point register as read at every poll (10 Hz) and on-arrival service is
published on ``feeder/feed_rate/setpoint``
(kg/h, the register map's ``setpoint_topic``), and ``/diagnostics`` reports the connection,
the topic's age and rate, the Modbus error counters (timeouts, CRC errors, exception codes,
retries), the feeder's status and alarm bits and the command guard (ERROR while a foreign
set-point is undone).
"""
from __future__ import annotations

import sys
from functools import partial
from typing import Any

from std_msgs.msg import Float64

from tse_bringup.base_node import DiagLevel, ParamSpec
from tse_bringup.node_main import run_node
from tse_bringup.qos import MEASUREMENT_PUB_QOS
from tse_drivers.bridge_node_common import (
    COMMAND_MODE_SPEC, COMMAND_WAKE_SPECS, BridgeNode, RECONNECT_SPECS, backoff_from,
    channels_status, command_status, command_wake_from, connection_status, counters_status)
from tse_drivers.feeder_link import FeederLink, FeederLinkSettings
from tse_drivers.registers import load_register_map
from tse_drivers.rtu_timing import SerialLine
from tse_drivers.scaling import Reject

__all__ = ['FeederBridgeNode', 'main', 'PARITY']

#: Parity parameter words -> pyserial letters.
PARITY = {'none': 'N', 'even': 'E', 'odd': 'O'}

_SPECS = (
    ParamSpec('register_map', 'feeder_registers', 'register map: packaged name or YAML path',
              read_only=True),
    ParamSpec('transport', 'tcp', 'Modbus TCP or Modbus RTU over a serial port',
              choices=('tcp', 'rtu'), read_only=True),
    ParamSpec('host', '127.0.0.1', 'Modbus TCP server address', read_only=True),
    ParamSpec('port', 502, 'Modbus TCP port', '', 1, 65535, read_only=True),
    ParamSpec('serial_port', '', 'serial device of the RTU line', read_only=True),
    ParamSpec('baudrate', 19200, 'RTU baud rate', 'bit/s', 300, 4_000_000, read_only=True),
    ParamSpec('parity', 'even', "RTU parity (words: a bare N would read as YAML false)",
              choices=('none', 'even', 'odd'), read_only=True),
    ParamSpec('stopbits', 1, 'RTU stop bits', '', 1, 2, read_only=True),
    ParamSpec('poll_period_s', 0.1, 'period of the read cycle', 's', 0.01, 10.0,
              read_only=True),
    ParamSpec('timeout_s', 0.25, 'response timeout of one attempt (must cover the frames '
              'at the baud rate plus turnaround_s)', 's', 0.001, 10.0, read_only=True),
    ParamSpec('retries', 2, 'extra attempts after a failed one', '', 0, 10, read_only=True),
    ParamSpec('request_spacing_s', 0.0, 'idle time between transactions (RTU: at least '
              '3.5 characters)', 's', 0.0, 1.0, read_only=True),
    ParamSpec('turnaround_s', 0.02, 'time the feeder may take to answer', 's', 0.0, 1.0,
              read_only=True),
    ParamSpec('reconnect_after_failures', 5, 'failed transactions in a row that re-open the '
              'connection', '', 1, 1000, read_only=True),
    COMMAND_MODE_SPEC,
    *COMMAND_WAKE_SPECS,
    *RECONNECT_SPECS,
)

_ERROR_KEYS = ['timeouts', 'crc_errors', 'failed_transactions', 'readback_mismatches',
               'short_responses'] + [f'exception_{c}' for c in range(1, 12)] + [
    f'dropped_{r}' for r in (Reject.NOT_A_NUMBER, Reject.NAN, Reject.INFINITE,
                             Reject.OUT_OF_RANGE)]


class FeederBridgeNode(BridgeNode):
    """Modbus feeder bridge (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('feeder_bridge', param_specs=_SPECS, **kwargs)

    def _setup(self) -> None:
        p = self.params
        self.rmap = load_register_map(p['register_map'])
        settings = FeederLinkSettings(
            transport=p['transport'], host=p['host'], port=p['port'],
            serial_port=p['serial_port'],
            line=SerialLine(baudrate=p['baudrate'], parity=PARITY[p['parity']],
                            stopbits=p['stopbits']),
            poll_period_s=p['poll_period_s'], timeout_s=p['timeout_s'], retries=p['retries'],
            request_spacing_s=p['request_spacing_s'], turnaround_s=p['turnaround_s'],
            reconnect_after_failures=p['reconnect_after_failures'],
            remote=p['command_mode'] == 'remote', backoff=backoff_from(p),
            **command_wake_from(p))
        self._pubs = {f.topic: self.create_publisher(Float64, f.topic, 10)
                      for f in self.rmap.topic_fields}
        cmd = self.rmap.command
        if cmd is not None and cmd.setpoint_topic:
            self._pubs[cmd.setpoint_topic] = self.create_publisher(
                Float64, cmd.setpoint_topic, MEASUREMENT_PUB_QOS)
        self._start_link(partial(FeederLink, self.rmap, settings),
                         [] if cmd is None else [cmd.topic])
        where = (f'{settings.host}:{settings.port}' if settings.transport == 'tcp' else
                 f'{settings.serial_port} {settings.line.baudrate} baud '
                 f'8{settings.line.parity}{settings.line.stopbits}')
        self.get_logger().info(
            f'feeder bridge: Modbus {settings.transport.upper()} {where}, device '
            f'{self.rmap.device_id}, {len(self.link.blocks)} read block(s), '
            f'{p["command_mode"]} mode')

    def _stale_timeout_text(self) -> str:
        return f'{self.rmap.stale_timeout_s:g} s'

    def diagnostics(self) -> list:
        snap = self.link.snapshot()
        conn = snap['connection']
        s = self.link.settings
        out = [connection_status(self, conn, {
            'transport': s.transport, 'device_id': self.rmap.device_id,
            'endpoint': f'{s.host}:{s.port}' if s.transport == 'tcp' else s.serial_port}),
            channels_status(self, snap['channels']),
            counters_status(self, snap['counters'], _ERROR_KEYS, self._delta, self.latency,
                            {'cycle_p99_ms': snap['cycle_p99_ms']})]
        if snap['command']:
            out.append(command_status(self, self.rmap.command.topic, snap['command'],
                                      conn['state'] == 'connected', self._episodes_seen))
        out.append(self._device_status(snap['bits'], snap['fields']))
        return out

    def _device_status(self, bits: dict[str, dict[str, bool]], fields: dict[str, float]) -> Any:
        values: dict[str, Any] = {f'{w}.{b}': v for w, d in bits.items() for b, v in d.items()}
        values.update({k: f'{v:.6g}' for k, v in fields.items()})
        alarms = [b for b, v in bits.get('alarms', {}).items() if v]
        status = bits.get('status', {})
        if alarms:
            return self.make_status(DiagLevel.ERROR, f'feeder alarm: {", ".join(alarms)}',
                                    values, component='device')
        if status and not status.get('remote', True):
            return self.make_status(DiagLevel.WARN, 'feeder in local mode: set-points ignored',
                                    values, component='device')
        if not bits:
            return self.make_status(DiagLevel.WARN, 'no status read yet', values,
                                    component='device')
        return self.make_status(DiagLevel.OK, 'running' if status.get('running') else 'stopped',
                                values, component='device')


def main(args: list[str] | None = None) -> int:
    return run_node(FeederBridgeNode, args)


if __name__ == '__main__':
    sys.exit(main())
