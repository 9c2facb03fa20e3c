"""The interface table of the field bridges: topic names, units and the bridges' error types.

Topics are relative (the nodes run in namespace ``/tse`` by default), all
``std_msgs/Float64`` at 10 Hz, in the units of common.md (T_m degC, P_m psi, N rpm,
F kg/h, torque N*m).  The simulator's ``tse_sim.profile.TOPICS`` must equal
:data:`MEASUREMENT_TOPICS` (checked by a test of the virtual devices).
"""
from __future__ import annotations

import re

__all__ = [
    'MEASUREMENT_TOPICS', 'COMMAND_TOPICS', 'SETPOINT_TOPICS', 'TOPIC_UNITS',
    'default_setpoint_topic', 'check_topic_name', 'DriverConfigError', 'DeviceIOError',
]

#: Measurement topics in publication order (thesis ch. 3: all sampled at 10 Hz).
MEASUREMENT_TOPICS: tuple[str, ...] = (
    'die/melt_temperature', 'die/melt_pressure', 'zone_a/melt_temperature',
    'zone_a/melt_pressure', 'zone_b/melt_pressure', 'drive/screw_speed', 'drive/torque',
    'feeder/feed_rate',
    'barrel/zone1/temperature', 'barrel/zone2/temperature', 'barrel/zone3/temperature',
    'barrel/zone4/temperature', 'barrel/zone5/temperature',
)

#: Actuator command topics (rpm, kg/h).
COMMAND_TOPICS: tuple[str, ...] = ('drive/screw_speed/command', 'feeder/feed_rate/command')

#: Set-point read-back of each actuator (what the device follows), published by the bridges;
#: the controllers start bumplessly from it (a contract with them: do not rename).
SETPOINT_TOPICS: tuple[str, ...] = ('drive/screw_speed/setpoint', 'feeder/feed_rate/setpoint')

#: Engineering unit of every topic of the table.
TOPIC_UNITS: dict[str, str] = {
    'die/melt_temperature': 'degC', 'die/melt_pressure': 'psi',
    'zone_a/melt_temperature': 'degC', 'zone_a/melt_pressure': 'psi',
    'zone_b/melt_pressure': 'psi', 'drive/screw_speed': 'rpm', 'drive/torque': 'N*m',
    'feeder/feed_rate': 'kg/h',
    **{f'barrel/zone{i}/temperature': 'degC' for i in range(1, 6)},
    'drive/screw_speed/command': 'rpm', 'feeder/feed_rate/command': 'kg/h',
    'drive/screw_speed/setpoint': 'rpm', 'feeder/feed_rate/setpoint': 'kg/h',
}

_TOPIC_RE = re.compile(r'^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$')


def default_setpoint_topic(command_topic: str) -> str:
    """Read-back topic of a command topic: ``<actuator>/command`` -> ``<actuator>/setpoint``."""
    base = command_topic.removesuffix('/command')
    return f'{base}/setpoint'


def check_topic_name(where: str, name: object) -> str:
    """A relative ROS topic name (resolved in the node's namespace), else DriverConfigError."""
    if not isinstance(name, str) or not _TOPIC_RE.match(name):
        raise DriverConfigError(
            f'{where}: {name!r} is not a relative topic name (letters, digits, _ and /, '
            'no leading /)')
    return name


class DriverConfigError(ValueError):
    """A tag table, register map or bridge setting is invalid; the message names the key."""


class DeviceIOError(RuntimeError):
    """A device transaction failed for good (after the configured retries)."""
