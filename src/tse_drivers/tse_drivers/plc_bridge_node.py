"""ROS node ``plc_bridge``: the extruder PLC over OPC UA <-> the interface topics.

A thin adapter around :class:`tse_drivers.plc_link.PlcLink` (which runs the asyncua client in
its own thread): accepted PLC values are published as ``std_msgs/Float64`` on the tag table's
topics (nothing is published for a dropped or stale value: the topic stops), commands on
``drive/screw_speed/command`` go to the link's guard and are written on arrival
(``write_on_command``, at most every ``min_command_interval_s``) and at every command cycle,
the set-point tag as read back at every command service (10 Hz and on arrival; one-way: the
last value written) is published on
``drive/screw_speed/setpoint`` (rpm, the tag table's ``setpoint_topic``), and ``/diagnostics``
reports connection state and outages, the age and rate of every topic, error counters, the
command guard (ERROR while a foreign set-point is undone) and latencies.

Parameters are declared with units and ranges (``ros2 param describe``); ``command_mode``
(remote/local) can be changed live, everything else needs a restart.
"""
from __future__ import annotations

import sys
from functools import partial
from typing import Any

from std_msgs.msg import Float64

from tse_bringup.base_node import ParamSpec
from tse_bringup.node_main import run_node
from tse_bringup.qos import MEASUREMENT_PUB_QOS
from tse_drivers.bridge_node_common import (
    COMMAND_MODE_SPEC, COMMAND_WAKE_SPECS, BridgeNode, RECONNECT_SPECS, backoff_from,
    channels_status, command_status, command_wake_from, connection_status, counters_status)
from tse_drivers.opcua_security import MODES, POLICIES, SecuritySettings
from tse_drivers.plc_link import PlcLink, PlcLinkSettings
from tse_drivers.sample_screen import ScreenSettings
from tse_drivers.scaling import Reject
from tse_drivers.tag_table import load_tag_table

__all__ = ['PlcBridgeNode', 'main']

_SPECS = (
    ParamSpec('tag_table', 'plc_tags', 'tag table: packaged name or YAML path', read_only=True),
    ParamSpec('url', 'opc.tcp://127.0.0.1:4840/tse/plc/', 'OPC UA endpoint of the PLC',
              read_only=True),
    ParamSpec('acquisition', 'subscription', 'monitored items or cyclic reads (polling is '
              'also the automatic fallback when the server refuses subscriptions)',
              choices=('subscription', 'poll'), read_only=True),
    ParamSpec('publishing_interval_ms', 100.0, 'subscription publishing interval', 'ms',
              1.0, 10000.0, read_only=True),
    ParamSpec('sampling_interval_ms', 100.0, 'monitored item sampling interval', 'ms', 0.0,
              10000.0, read_only=True),
    ParamSpec('poll_period_s', 0.1, 'period of the cyclic read', 's', 0.01, 10.0,
              read_only=True),
    ParamSpec('request_timeout_s', 2.0, 'timeout of one OPC UA request', 's', 0.05, 60.0,
              read_only=True),
    ParamSpec('connect_timeout_s', 5.0, 'timeout of the connect sequence', 's', 0.1, 120.0,
              read_only=True),
    ParamSpec('health_check_s', 1.0, 'period of the server-state probe', 's', 0.1, 60.0,
              read_only=True),
    ParamSpec('command_period_s', 0.1, 'period of the guard step and command write', 's',
              0.01, 1.0, read_only=True),
    ParamSpec('one_way', False, 'DAC-like command path: no read-back of the set-point tag, '
              'the guard starts from the measured tag', read_only=True),
    COMMAND_MODE_SPEC,
    *COMMAND_WAKE_SPECS,
    ParamSpec('max_clock_skew_s', 1.0, 'source timestamps may lead the bridge clock by this',
              's', 0.0, 3600.0, read_only=True),
    ParamSpec('max_age_s', 2.0, 'values older than this at arrival are dropped', 's', 0.01,
              3600.0, read_only=True),
    ParamSpec('require_source_timestamp', True, 'drop values without a source timestamp',
              read_only=True),
    ParamSpec('accept_uncertain', False, 'publish values with an Uncertain status',
              read_only=True),
    *RECONNECT_SPECS,
    ParamSpec('security.policy', 'None', 'security policy', choices=POLICIES, read_only=True),
    ParamSpec('security.mode', 'None', 'message security mode', choices=MODES, read_only=True),
    ParamSpec('security.certificate', '', 'client certificate file (DER/PEM)', read_only=True),
    ParamSpec('security.private_key', '', 'client private key file (PEM)', read_only=True),
    ParamSpec('security.private_key_password', '', 'password of the private key',
              read_only=True),
    ParamSpec('security.server_certificate', '', 'pinned server certificate file '
              "('' = take the endpoint's)", read_only=True),
    ParamSpec('security.username', '', "login user ('' = anonymous)", read_only=True),
    ParamSpec('security.password', '', 'login password', read_only=True),
    ParamSpec('security.application_uri', 'urn:tse:plc_bridge',
              'application URI (in the client certificate)', read_only=True),
)

_ERROR_KEYS = [f'dropped_{r}' for r in (
    Reject.NOT_A_NUMBER, Reject.NAN, Reject.INFINITE, Reject.OUT_OF_RANGE, Reject.BAD_STATUS,
    Reject.UNCERTAIN_STATUS, Reject.NO_TIMESTAMP, Reject.FUTURE_TIMESTAMP,
    Reject.OLD_TIMESTAMP)] + ['write_errors', 'readback_errors', 'readback_mismatches',
                              'subscription_fallbacks']


class PlcBridgeNode(BridgeNode):
    """OPC UA PLC bridge (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('plc_bridge', param_specs=_SPECS, **kwargs)

    def _setup(self) -> None:
        p = self.params
        self.table = load_tag_table(p['tag_table'])
        security = SecuritySettings(
            policy=p['security.policy'], mode=p['security.mode'],
            certificate=p['security.certificate'], private_key=p['security.private_key'],
            private_key_password=p['security.private_key_password'],
            server_certificate=p['security.server_certificate'],
            username=p['security.username'], password=p['security.password'],
            application_uri=p['security.application_uri'])
        security.check_files()
        settings = PlcLinkSettings(
            url=p['url'], acquisition=p['acquisition'],
            publishing_interval_ms=p['publishing_interval_ms'],
            sampling_interval_ms=p['sampling_interval_ms'], poll_period_s=p['poll_period_s'],
            request_timeout_s=p['request_timeout_s'], connect_timeout_s=p['connect_timeout_s'],
            health_check_s=p['health_check_s'], command_period_s=p['command_period_s'],
            one_way=p['one_way'], remote=p['command_mode'] == 'remote',
            **command_wake_from(p),
            screen=ScreenSettings(max_clock_skew_s=p['max_clock_skew_s'],
                                  max_age_s=p['max_age_s'],
                                  require_source_timestamp=p['require_source_timestamp'],
                                  accept_uncertain=p['accept_uncertain']),
            backoff=backoff_from(p), security=security)
        if settings.one_way and any(c.measured_topic is None for c in self.table.commands):
            raise ValueError('one_way needs measured_topic on every command of the tag table')
        self._pubs = {t.topic: self.create_publisher(Float64, t.topic, 10)
                      for t in self.table.tags}
        self._pubs.update({c.setpoint_topic: self.create_publisher(
            Float64, c.setpoint_topic, MEASUREMENT_PUB_QOS)
            for c in self.table.commands if c.setpoint_topic})
        self._start_link(partial(PlcLink, self.table, settings),
                         [cmd.topic for cmd in self.table.commands])
        self.get_logger().info(
            f'PLC bridge: {settings.url}, {len(self.table.tags)} tags, '
            f'{len(self.table.commands)} command(s), {settings.acquisition}, '
            f'security {security.policy}/{security.mode}, '
            f'{"one-way" if settings.one_way else "two-way"}, {p["command_mode"]} mode')

    def _stale_timeout_text(self) -> str:
        return 'the tag timeout'

    def diagnostics(self) -> list:
        snap = self.link.snapshot()
        conn = snap['connection']
        connected = conn['state'] == 'connected'
        s = self.link.settings
        out = [connection_status(self, conn, {
            'url': s.url, 'security': f'{s.security.policy}/{s.security.mode}',
            'acquisition': snap['acquisition'], 'one_way': s.one_way}),
            channels_status(self, snap['channels']),
            counters_status(self, snap['counters'], _ERROR_KEYS, self._delta, self.latency, {
                'transport_latency_p99_ms': snap['transport_latency_p99_ms']})]
        out += [command_status(self, topic, c, connected, self._episodes_seen)
                for topic, c in snap['commands'].items()]
        return out


def main(args: list[str] | None = None) -> int:
    return run_node(PlcBridgeNode, args)


if __name__ == '__main__':
    sys.exit(main())
