"""The interface table of the field bridges: topic names, units and the bridges' error types.

Topics are relative (the nodes run in namespace ``/tse`` by default), all
``std_msgs/Float64`` at 10 Hz, in the units of common.md (T_m degC, P_m psi, N rpm,
F kg/h, torque N*m).  The simulator's ``tse_sim.profile.TOPICS`` must equal
:data:`MEASUREMENT_TOPICS` (checked by a test of the virtual devices).
"""
from __future__ import annotations

__all__ = [
    'MEASUREMENT_TOPICS', 'COMMAND_TOPICS', 'TOPIC_UNITS', 'DriverConfigError', 'DeviceIOError',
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

#: Engineering unit of every topic of the table.
TOPIC_UNITS: dict[str, str] = {
    'die/melt_temperature': 'degC', 'die/melt_pressure': 'psi',
    'zone_a/melt_temperature': 'degC', 'zone_a/melt_pressure': 'psi',
    'zone_b/melt_pressure': 'psi', 'drive/screw_speed': 'rpm', 'drive/torque': 'N*m',
    'feeder/feed_rate': 'kg/h',
    **{f'barrel/zone{i}/temperature': 'degC' for i in range(1, 6)},
    'drive/screw_speed/command': 'rpm', 'feeder/feed_rate/command': 'kg/h',
}


class DriverConfigError(ValueError):
    """A tag table, register map or bridge setting is invalid; the message names the key."""


class DeviceIOError(RuntimeError):
    """A device transaction failed for good (after the configured retries)."""
