"""The PLC tag table: OPC UA node ids of the extruder's tags mapped to the interface topics.

Schema ``tse-plc-tags/1`` (YAML)::

    schema: tse-plc-tags/1
    name: zsk25_plc
    namespace_uri: urn:tse:zsk25:plc    # optional: checked against the server's namespace array
    stale_timeout_s: 1.0                # default of every tag, s
    tags:                               # measurements, PLC -> ROS
      - topic: die/melt_temperature     # a topic of the interface table
        node_id: ns=2;s=ZSK25.Die.MeltTemperature    # string (s=) or numeric (i=) identifier
        data_type: Double               # Double, Float, Int16, UInt16, Int32, UInt32
        scale: 1.0                      # topic value = scale * raw + offset
        offset: 0.0
        range: [100.0, 350.0]           # plausibility range (engineering units)
        unit: degC                      # optional: must match the interface table
        stale_timeout_s: 1.0            # optional per tag
    commands:                           # actuators, ROS -> PLC
      - topic: drive/screw_speed/command
        node_id: ns=2;s=ZSK25.Drive.SpeedSetpoint
        data_type: Double
        measured_topic: drive/screw_speed   # the tag of the measured value (one-way mode)
        setpoint_topic: drive/screw_speed/setpoint  # read-back published (default: the
                                        # command topic with /command -> /setpoint)
        readback_tolerance: 0.01        # engineering units
        guard: {low: 90.0, high: 200.0, rate_limit_per_s: 10.0, watchdog_timeout_s: 3.0,
                on_timeout: hold, safe_value: 140.0}

Every key is checked; an unknown key, a duplicate topic or node id, a topic outside the
interface table or a bound that the raw data type cannot hold is a
:class:`~tse_drivers.interface.DriverConfigError` naming the entry.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from tse_drivers.command_guard import GuardSettings
from tse_drivers.config_io import check_keys, get_float, get_str, read_yaml
from tse_drivers.interface import (
    COMMAND_TOPICS, MEASUREMENT_TOPICS, TOPIC_UNITS, DriverConfigError, check_topic_name,
    default_setpoint_topic)
from tse_drivers.scaling import LinearScale, ValidRange

__all__ = ['SCHEMA', 'DATA_TYPES', 'OpcNodeId', 'MeasurementTag', 'CommandTag', 'TagTable',
           'load_tag_table', 'parse_tag_table', 'parse_guard']

SCHEMA = 'tse-plc-tags/1'

#: OPC UA built-in data types a tag may have -> raw range (None: floating point).
DATA_TYPES: dict[str, tuple[int, int] | None] = {
    'Double': None, 'Float': None,
    'Int16': (-2 ** 15, 2 ** 15 - 1), 'UInt16': (0, 2 ** 16 - 1),
    'Int32': (-2 ** 31, 2 ** 31 - 1), 'UInt32': (0, 2 ** 32 - 1),
}

_NODE_RE = re.compile(r'^(?:ns=(?P<ns>\d+);)?(?P<kind>[si])=(?P<ident>.+)$')


@dataclass(frozen=True)
class OpcNodeId:
    """An OPC UA node id with a numeric (``i=``) or string (``s=``) identifier."""

    namespace: int
    identifier: int | str

    def __post_init__(self) -> None:
        if not 0 <= self.namespace <= 65535:
            raise DriverConfigError(f'namespace index {self.namespace} outside 0..65535')
        if isinstance(self.identifier, int) and not 0 <= self.identifier < 2 ** 32:
            raise DriverConfigError(f'numeric identifier {self.identifier} outside 0..2^32-1')
        if isinstance(self.identifier, str) and not self.identifier:
            raise DriverConfigError('string identifier must not be empty')

    @classmethod
    def parse(cls, text: str) -> OpcNodeId:
        """Parse ``ns=<n>;s=<name>``, ``ns=<n>;i=<number>``, ``s=..`` or ``i=..``."""
        m = _NODE_RE.match(text.strip()) if isinstance(text, str) else None
        if m is None:
            raise DriverConfigError(
                f'node id {text!r} is not of the form ns=<n>;s=<name> or ns=<n>;i=<number>')
        ns = int(m['ns']) if m['ns'] is not None else 0
        ident: int | str = m['ident']
        if m['kind'] == 'i':
            if not m['ident'].isdigit():
                raise DriverConfigError(f'node id {text!r}: numeric identifier expected')
            ident = int(m['ident'])
        return cls(ns, ident)

    @property
    def is_numeric(self) -> bool:
        return isinstance(self.identifier, int)

    def __str__(self) -> str:
        kind = 'i' if self.is_numeric else 's'
        return f'ns={self.namespace};{kind}={self.identifier}'


@dataclass(frozen=True)
class MeasurementTag:
    """One measurement tag (PLC -> topic)."""

    topic: str
    node_id: OpcNodeId
    data_type: str
    scale: LinearScale
    valid: ValidRange
    stale_timeout_s: float

    @property
    def unit(self) -> str:
        return TOPIC_UNITS[self.topic]

    def raw_for(self, value: float) -> float | int:
        """Raw value of an engineering value in the tag's data type (rounded for integers)."""
        raw = self.scale.to_raw(value)
        limits = DATA_TYPES[self.data_type]
        if limits is None:
            return raw
        r = int(round(raw))
        return min(max(r, limits[0]), limits[1])


@dataclass(frozen=True)
class CommandTag:
    """One actuator command tag (topic -> PLC) with its guard."""

    topic: str
    node_id: OpcNodeId
    data_type: str
    scale: LinearScale
    guard: GuardSettings
    measured_topic: str | None
    readback_tolerance: float
    setpoint_topic: str | None = None

    @property
    def unit(self) -> str:
        return TOPIC_UNITS[self.topic]

    def raw_for(self, value: float) -> float | int:
        """Raw value to write for an engineering command (rounded for integer types)."""
        raw = self.scale.to_raw(value)
        return raw if DATA_TYPES[self.data_type] is None else int(round(raw))


@dataclass(frozen=True)
class TagTable:
    """A validated tag table."""

    name: str
    namespace_uri: str | None
    tags: tuple[MeasurementTag, ...]
    commands: tuple[CommandTag, ...]
    source: Path | None = None

    def tag(self, topic: str) -> MeasurementTag:
        for t in self.tags:
            if t.topic == topic:
                return t
        raise KeyError(f'no measurement tag for topic {topic!r}')

    def command(self, topic: str) -> CommandTag:
        for c in self.commands:
            if c.topic == topic:
                return c
        raise KeyError(f'no command tag for topic {topic!r}')

    @property
    def topics(self) -> tuple[str, ...]:
        return tuple(t.topic for t in self.tags)


_TABLE_KEYS = {'schema', 'name', 'description', 'namespace_uri', 'stale_timeout_s', 'tags',
               'commands'}
_TAG_KEYS = {'topic', 'node_id', 'data_type', 'scale', 'offset', 'range', 'unit',
             'stale_timeout_s'}
_CMD_KEYS = {'topic', 'node_id', 'data_type', 'scale', 'offset', 'unit', 'measured_topic',
             'setpoint_topic', 'readback_tolerance', 'guard'}
_GUARD_KEYS = {'low', 'high', 'rate_limit_per_s', 'watchdog_timeout_s', 'on_timeout',
               'safe_value', 'max_step_dt_s'}


def parse_guard(where: str, raw: Any) -> GuardSettings:
    """Guard settings from a mapping (shared with the feeder's register map)."""
    g = check_keys(where, raw, _GUARD_KEYS, {'low', 'high', 'rate_limit_per_s'})
    try:
        return GuardSettings(
            low=get_float(where, g, 'low'), high=get_float(where, g, 'high'),
            rate_limit_per_s=get_float(where, g, 'rate_limit_per_s'),
            watchdog_timeout_s=get_float(where, g, 'watchdog_timeout_s', 3.0),
            on_timeout=get_str(where, g, 'on_timeout', 'hold'),
            safe_value=None if g.get('safe_value') is None else get_float(where, g, 'safe_value'),
            max_step_dt_s=get_float(where, g, 'max_step_dt_s', 0.2))
    except DriverConfigError as exc:
        raise DriverConfigError(f'{where}: {exc}') from None


def _common(where: str, raw: Any, topics: tuple[str, ...]) -> tuple[str, OpcNodeId, str,
                                                                      LinearScale]:
    topic = get_str(where, raw, 'topic')
    if topic not in topics:
        raise DriverConfigError(f'{where}: topic {topic!r} is not in the interface table '
                                f'{list(topics)}')
    try:
        node_id = OpcNodeId.parse(get_str(where, raw, 'node_id'))
    except DriverConfigError as exc:
        raise DriverConfigError(f'{where}: {exc}') from None
    data_type = get_str(where, raw, 'data_type', 'Double')
    if data_type not in DATA_TYPES:
        raise DriverConfigError(f'{where}.data_type {data_type!r} not one of {list(DATA_TYPES)}')
    unit = raw.get('unit')
    if unit is not None and unit != TOPIC_UNITS[topic]:
        raise DriverConfigError(
            f'{where}: unit {unit!r} but topic {topic} is in {TOPIC_UNITS[topic]!r}')
    try:
        scale = LinearScale(get_float(where, raw, 'scale', 1.0),
                            get_float(where, raw, 'offset', 0.0))
    except DriverConfigError as exc:
        raise DriverConfigError(f'{where}: {exc}') from None
    return topic, node_id, data_type, scale


def _check_raw_fits(where: str, data_type: str, scale: LinearScale, low: float, high: float
                    ) -> None:
    limits = DATA_TYPES[data_type]
    if limits is None:
        return
    for v in (low, high):
        raw = scale.to_raw(v)
        if not limits[0] <= raw <= limits[1]:
            raise DriverConfigError(
                f'{where}: bound {v:g} needs raw {raw:g}, outside {data_type} {list(limits)}')


def parse_tag_table(data: Any, source: Path | None = None) -> TagTable:
    """Validate a parsed tag table (see the module docstring for the schema)."""
    top = check_keys('tag table', data, _TABLE_KEYS, {'schema', 'tags'})
    if top['schema'] != SCHEMA:
        raise DriverConfigError(f"tag table: schema must be {SCHEMA!r}, got {top['schema']!r}")
    default_stale = get_float('tag table', top, 'stale_timeout_s', 1.0)
    if default_stale <= 0.0:
        raise DriverConfigError('tag table.stale_timeout_s must be > 0')
    ns_uri = top.get('namespace_uri')
    if ns_uri is not None and not isinstance(ns_uri, str):
        raise DriverConfigError('tag table.namespace_uri must be a string')
    raw_tags = top['tags']
    if not isinstance(raw_tags, list) or not raw_tags:
        raise DriverConfigError('tag table.tags must be a non-empty list')
    tags = []
    for i, raw in enumerate(raw_tags):
        where = f'tags[{i}]'
        check_keys(where, raw, _TAG_KEYS, {'topic', 'node_id', 'range'})
        topic, node_id, data_type, scale = _common(where, raw, MEASUREMENT_TOPICS)
        where = f'tags[{i}] ({topic})'
        rng = raw['range']
        if not (isinstance(rng, list) and len(rng) == 2):
            raise DriverConfigError(f'{where}.range must be [low, high]')
        try:
            valid = ValidRange(get_float(where, {'v': rng[0]}, 'v'),
                               get_float(where, {'v': rng[1]}, 'v'))
        except DriverConfigError as exc:
            raise DriverConfigError(f'{where}.range: {exc}') from None
        _check_raw_fits(where, data_type, scale, valid.low, valid.high)
        stale = get_float(where, raw, 'stale_timeout_s', default_stale)
        if stale <= 0.0:
            raise DriverConfigError(f'{where}.stale_timeout_s must be > 0')
        tags.append(MeasurementTag(topic, node_id, data_type, scale, valid, stale))
    commands = []
    tag_topics = {t.topic for t in tags}
    for i, raw in enumerate(top.get('commands') or []):
        where = f'commands[{i}]'
        check_keys(where, raw, _CMD_KEYS, {'topic', 'node_id', 'guard'})
        topic, node_id, data_type, scale = _common(where, raw, COMMAND_TOPICS)
        where = f'commands[{i}] ({topic})'
        guard = parse_guard(f'{where}.guard', raw['guard'])
        _check_raw_fits(where, data_type, scale, guard.low, guard.high)
        measured = raw.get('measured_topic')
        if measured is not None and measured not in tag_topics:
            raise DriverConfigError(
                f'{where}.measured_topic {measured!r} is not a topic of the tags')
        tol = get_float(where, raw, 'readback_tolerance', 1e-6)
        if tol < 0.0:
            raise DriverConfigError(f'{where}.readback_tolerance must be >= 0')
        sp_topic = check_topic_name(
            f'{where}.setpoint_topic', raw.get('setpoint_topic', default_setpoint_topic(topic)))
        commands.append(CommandTag(topic, node_id, data_type, scale, guard, measured, tol,
                                   sp_topic))
    published = [x.topic for x in (*tags, *commands)] + [c.setpoint_topic for c in commands]
    for what, items in (('topic', published),
                        ('node id', [str(x.node_id) for x in (*tags, *commands)])):
        dup = sorted({x for x in items if items.count(x) > 1})
        if dup:
            raise DriverConfigError(f'tag table: duplicate {what}(s) {dup}')
    return TagTable(name=str(top.get('name', '')), namespace_uri=ns_uri, tags=tuple(tags),
                    commands=tuple(commands), source=source)


def load_tag_table(ref: str | Path = 'plc_tags') -> TagTable:
    """Load a tag table by path or by the name of a packaged table (default ``plc_tags``)."""
    data, path = read_yaml(ref)
    try:
        return parse_tag_table(data, source=path)
    except DriverConfigError as exc:
        raise DriverConfigError(f'{path}: {exc}') from None
