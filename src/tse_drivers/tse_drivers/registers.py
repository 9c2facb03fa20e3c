"""The feeder's Modbus register map: fields, 16/32-bit codecs with word order, read blocks.

Schema ``tse-feeder-registers/1`` (YAML)::

    schema: tse-feeder-registers/1
    name: ktron_like
    device_id: 1                     # Modbus unit / slave id
    stale_timeout_s: 1.0
    max_block_gap: 4                 # registers skipped inside one read request
    fields:
      - name: setpoint               # the set-point register (read back after each write)
        address: 0                   # 0-based protocol address
        kind: float32                # float32, int16, uint16, int32, uint32, bits16
        word_order: little           # 32-bit kinds: 'big' = high word first, 'little' = low
        byte_order: big              # within each register (Modbus is big-endian)
        table: holding               # holding (fc 3/16) or input (fc 4)
        access: rw                   # r or rw
        scale: 1.0                   # value = scale * raw + offset
        offset: 0.0
        range: [0.0, 25.0]           # plausibility range of the value
        unit: kg/h
        topic: feeder/feed_rate      # optional: published on this interface topic
      - {name: status, address: 8, kind: bits16, bits: {running: 0, remote: 1}}
    command:
      field: setpoint
      topic: feeder/feed_rate/command
      setpoint_topic: feeder/feed_rate/setpoint  # read-back published (default: the
                                                 # command topic, /command -> /setpoint)
      readback_tolerance: 0.001
      guard: {low: 1.0, high: 12.0, rate_limit_per_s: 0.5, watchdog_timeout_s: 3.0}

The codec is written with :mod:`struct` rather than pymodbus's ``convert_*_registers``
because those do not offer the byte swap inside a register that some devices use.
"""
from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tse_drivers.command_guard import GuardSettings
from tse_drivers.config_io import check_keys, get_float, get_int, get_str, read_yaml
from tse_drivers.interface import (
    COMMAND_TOPICS, MEASUREMENT_TOPICS, TOPIC_UNITS, DriverConfigError, check_topic_name,
    default_setpoint_topic)
from tse_drivers.scaling import LinearScale, ValidRange
from tse_drivers.tag_table import parse_guard

__all__ = ['SCHEMA', 'KINDS', 'RegisterField', 'ReadBlock', 'FeederCommand', 'RegisterMap',
           'load_register_map', 'parse_register_map', 'EncodeError']

SCHEMA = 'tse-feeder-registers/1'

#: kind -> (struct format of the big-endian raw value, registers, integer raw range or None)
KINDS: dict[str, tuple[str, int, tuple[int, int] | None]] = {
    'float32': ('>f', 2, None),
    'int16': ('>h', 1, (-2 ** 15, 2 ** 15 - 1)),
    'uint16': ('>H', 1, (0, 2 ** 16 - 1)),
    'int32': ('>i', 2, (-2 ** 31, 2 ** 31 - 1)),
    'uint32': ('>I', 2, (0, 2 ** 32 - 1)),
    'bits16': ('>H', 1, (0, 2 ** 16 - 1)),
}

_F32_MAX = 3.4028234663852886e38


class EncodeError(ValueError):
    """A value cannot be represented in a field's registers."""


@dataclass(frozen=True)
class RegisterField:
    """One value of the map (one or two registers).

    Parameters
    ----------
    name : str
        Field name (``setpoint``, ``actual_feed_rate``, ``status``...).
    address : int
        First register, 0-based protocol address.
    kind : str
        One of :data:`KINDS`.
    word_order, byte_order : {'big', 'little'}
        Order of the two registers of a 32-bit value ('big': most significant first) and of
        the two bytes inside each register.
    table : {'holding', 'input'}
        Register table.
    access : {'r', 'rw'}
        Whether the bridge may write the field.
    scale : LinearScale
        Engineering value = scale * raw + offset (numeric kinds).
    valid : ValidRange, optional
        Plausibility range of the engineering value.
    unit : str
        Engineering unit.
    topic : str, optional
        Interface topic the value is published on.
    bits : mapping of str to int
        ``bits16`` only: bit name -> bit index (0 = least significant).
    """

    name: str
    address: int
    kind: str
    word_order: str = 'big'
    byte_order: str = 'big'
    table: str = 'holding'
    access: str = 'r'
    scale: LinearScale = field(default_factory=LinearScale)
    valid: ValidRange | None = None
    unit: str = ''
    topic: str | None = None
    bits: Mapping[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        where = f'field {self.name!r}'
        if self.kind not in KINDS:
            raise DriverConfigError(f'{where}: kind {self.kind!r} not one of {list(KINDS)}')
        if not 0 <= self.address <= 65535 - self.count + 1:
            raise DriverConfigError(f'{where}: address {self.address} outside 0..65535')
        for name in ('word_order', 'byte_order'):
            if getattr(self, name) not in ('big', 'little'):
                raise DriverConfigError(f"{where}: {name} must be 'big' or 'little'")
        if self.table not in ('holding', 'input'):
            raise DriverConfigError(f"{where}: table must be 'holding' or 'input'")
        if self.access not in ('r', 'rw'):
            raise DriverConfigError(f"{where}: access must be 'r' or 'rw'")
        if self.access == 'rw' and self.table == 'input':
            raise DriverConfigError(f'{where}: input registers cannot be written')
        if self.kind == 'bits16':
            if not self.bits:
                raise DriverConfigError(f'{where}: bits16 needs a bits mapping')
            for b, i in self.bits.items():
                if not (isinstance(i, int) and 0 <= i <= 15):
                    raise DriverConfigError(f'{where}: bit {b!r} index {i!r} outside 0..15')
            idx = list(self.bits.values())
            if len(set(idx)) != len(idx):
                raise DriverConfigError(f'{where}: two bits share an index')
        elif self.bits:
            raise DriverConfigError(f'{where}: bits only apply to kind bits16')
        if self.valid is not None and KINDS[self.kind][2] is not None and self.kind != 'bits16':
            lo, hi = KINDS[self.kind][2]
            for v in (self.valid.low, self.valid.high):
                raw = self.scale.to_raw(v)
                if not lo <= raw <= hi:
                    raise DriverConfigError(
                        f'{where}: range bound {v:g} needs raw {raw:g}, outside {self.kind}')

    @property
    def count(self) -> int:
        """Number of 16-bit registers."""
        return KINDS[self.kind][1]

    # -- codec ----------------------------------------------------------------------------
    def _words(self, data: bytes) -> list[int]:
        words = [data[i:i + 2] for i in range(0, len(data), 2)]
        if self.byte_order == 'little':
            words = [w[::-1] for w in words]
        if self.word_order == 'little':
            words = words[::-1]
        return [int.from_bytes(w, 'big') for w in words]

    def _bytes(self, registers: Sequence[int]) -> bytes:
        words = [int(r).to_bytes(2, 'big') for r in registers]
        if self.word_order == 'little':
            words = words[::-1]
        if self.byte_order == 'little':
            words = [w[::-1] for w in words]
        return b''.join(words)

    def decode_raw(self, registers: Sequence[int]) -> int | float:
        """The raw value held in ``registers`` (exactly :attr:`count` of them)."""
        if len(registers) != self.count:
            raise ValueError(f'field {self.name}: {self.count} registers expected, '
                             f'got {len(registers)}')
        for r in registers:
            if not 0 <= int(r) <= 0xFFFF:
                raise ValueError(f'field {self.name}: register value {r} outside 0..65535')
        return struct.unpack(KINDS[self.kind][0], self._bytes(registers))[0]

    def encode_raw(self, raw: int | float) -> list[int]:
        """Registers holding the raw value ``raw``."""
        fmt, _, limits = KINDS[self.kind]
        if limits is None:
            if math.isfinite(raw) and abs(raw) > _F32_MAX:
                raise EncodeError(f'field {self.name}: {raw!r} overflows float32')
            data = struct.pack(fmt, float(raw))
        else:
            r = int(raw)
            if not limits[0] <= r <= limits[1]:
                raise EncodeError(f'field {self.name}: raw {r} does not fit {self.kind}')
            data = struct.pack(fmt, r)
        return self._words(data)

    def decode(self, registers: Sequence[int]) -> float | dict[str, bool]:
        """Engineering value (numeric kinds) or bit name -> state (``bits16``)."""
        raw = self.decode_raw(registers)
        if self.kind == 'bits16':
            return {name: bool((int(raw) >> i) & 1) for name, i in self.bits.items()}
        return self.scale.to_engineering(raw)

    def encode(self, value: float | Mapping[str, bool]) -> list[int]:
        """Registers of an engineering value (integers are rounded to the nearest count)."""
        if self.kind == 'bits16':
            if not isinstance(value, Mapping):
                raise EncodeError(f'field {self.name}: a mapping of bit states is expected')
            unknown = set(value) - set(self.bits)
            if unknown:
                raise EncodeError(f'field {self.name}: unknown bit(s) {sorted(unknown)}')
            word = 0
            for name, state in value.items():
                if state:
                    word |= 1 << self.bits[name]
            return self.encode_raw(word)
        v = float(value)  # type: ignore[arg-type]
        raw = self.scale.to_raw(v)
        if KINDS[self.kind][2] is None:
            return self.encode_raw(raw)
        if not math.isfinite(raw):
            raise EncodeError(f'field {self.name}: {v!r} has no integer encoding')
        return self.encode_raw(int(round(raw)))


@dataclass(frozen=True)
class ReadBlock:
    """One read request covering several fields of one table."""

    table: str
    address: int
    count: int
    fields: tuple[RegisterField, ...]

    def decode(self, registers: Sequence[int]) -> dict[str, float | dict[str, bool]]:
        """Field name -> decoded value from the block's registers."""
        if len(registers) != self.count:
            raise ValueError(f'block @{self.address}: {self.count} registers expected, '
                             f'got {len(registers)}')
        out = {}
        for f in self.fields:
            i = f.address - self.address
            out[f.name] = f.decode(registers[i:i + f.count])
        return out


@dataclass(frozen=True)
class FeederCommand:
    """The set-point written by the bridge (and its read-back topic)."""

    field: RegisterField
    topic: str
    guard: GuardSettings
    readback_tolerance: float
    setpoint_topic: str | None = None


@dataclass(frozen=True)
class RegisterMap:
    """A validated register map."""

    name: str
    device_id: int
    stale_timeout_s: float
    max_block_gap: int
    fields: tuple[RegisterField, ...]
    command: FeederCommand | None
    source: Path | None = None

    def field(self, name: str) -> RegisterField:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f'no field {name!r}')

    @property
    def topic_fields(self) -> tuple[RegisterField, ...]:
        """Fields published on an interface topic."""
        return tuple(f for f in self.fields if f.topic)

    def read_blocks(self, max_count: int = 125) -> tuple[ReadBlock, ...]:
        """Fewest read requests covering every field.

        Fields of one table are merged while the hole between them is at most
        ``max_block_gap`` registers and the block stays within ``max_count`` registers (the
        Modbus limit of one read is 125).
        """
        blocks: list[ReadBlock] = []
        for table in ('holding', 'input'):
            fs = sorted((f for f in self.fields if f.table == table), key=lambda f: f.address)
            cur: list[RegisterField] = []
            for f in fs:
                if cur:
                    start = cur[0].address
                    end = max(c.address + c.count for c in cur)
                    if (f.address - end <= self.max_block_gap
                            and f.address + f.count - start <= max_count):
                        cur.append(f)
                        continue
                    blocks.append(_block(table, cur))
                cur = [f]
            if cur:
                blocks.append(_block(table, cur))
        return tuple(blocks)


def _block(table: str, fs: list[RegisterField]) -> ReadBlock:
    start = fs[0].address
    end = max(f.address + f.count for f in fs)
    return ReadBlock(table, start, end - start, tuple(fs))


_MAP_KEYS = {'schema', 'name', 'description', 'device_id', 'stale_timeout_s', 'max_block_gap',
             'fields', 'command'}
_FIELD_KEYS = {'name', 'address', 'kind', 'word_order', 'byte_order', 'table', 'access',
               'scale', 'offset', 'range', 'unit', 'topic', 'bits'}
_CMD_KEYS = {'field', 'topic', 'setpoint_topic', 'readback_tolerance', 'guard'}


def _parse_field(where: str, raw: Any) -> RegisterField:
    check_keys(where, raw, _FIELD_KEYS, {'name', 'address', 'kind'})
    name = get_str(where, raw, 'name')
    where = f'fields ({name})'
    topic = raw.get('topic')
    if topic is not None and topic not in MEASUREMENT_TOPICS:
        raise DriverConfigError(f'{where}: topic {topic!r} is not in the interface table')
    unit = get_str(where, raw, 'unit', TOPIC_UNITS.get(topic, '') if topic else '')
    if topic is not None and unit != TOPIC_UNITS[topic]:
        raise DriverConfigError(f'{where}: unit {unit!r} but {topic} is in {TOPIC_UNITS[topic]}')
    valid = None
    if 'range' in raw:
        rng = raw['range']
        if not (isinstance(rng, list) and len(rng) == 2):
            raise DriverConfigError(f'{where}.range must be [low, high]')
        valid = ValidRange(get_float(where, {'v': rng[0]}, 'v'),
                           get_float(where, {'v': rng[1]}, 'v'))
    elif topic is not None:
        raise DriverConfigError(f'{where}: a published field needs a range')
    bits = raw.get('bits') or {}
    if not isinstance(bits, Mapping):
        raise DriverConfigError(f'{where}.bits must be a mapping name -> index')
    try:
        return RegisterField(
            name=name, address=get_int(where, raw, 'address'), kind=get_str(where, raw, 'kind'),
            word_order=get_str(where, raw, 'word_order', 'big'),
            byte_order=get_str(where, raw, 'byte_order', 'big'),
            table=get_str(where, raw, 'table', 'holding'),
            access=get_str(where, raw, 'access', 'r'),
            scale=LinearScale(get_float(where, raw, 'scale', 1.0),
                              get_float(where, raw, 'offset', 0.0)),
            valid=valid, unit=unit, topic=topic, bits=dict(bits))
    except DriverConfigError as exc:
        raise DriverConfigError(f'{where}: {exc}') from None


def parse_register_map(data: Any, source: Path | None = None) -> RegisterMap:
    """Validate a parsed register map (see the module docstring for the schema)."""
    top = check_keys('register map', data, _MAP_KEYS, {'schema', 'fields'})
    if top['schema'] != SCHEMA:
        raise DriverConfigError(f"register map: schema must be {SCHEMA!r}, got {top['schema']!r}")
    device_id = get_int('register map', top, 'device_id', 1)
    if not 0 <= device_id <= 247:
        raise DriverConfigError(f'register map.device_id {device_id} outside 0..247')
    stale = get_float('register map', top, 'stale_timeout_s', 1.0)
    if stale <= 0.0:
        raise DriverConfigError('register map.stale_timeout_s must be > 0')
    gap = get_int('register map', top, 'max_block_gap', 4)
    if gap < 0:
        raise DriverConfigError('register map.max_block_gap must be >= 0')
    raw_fields = top['fields']
    if not isinstance(raw_fields, list) or not raw_fields:
        raise DriverConfigError('register map.fields must be a non-empty list')
    fields = [_parse_field(f'fields[{i}]', raw) for i, raw in enumerate(raw_fields)]
    names = [f.name for f in fields]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise DriverConfigError(f'register map: duplicate field name(s) {dup}')
    topics = [f.topic for f in fields if f.topic]
    dup = sorted({t for t in topics if topics.count(t) > 1})
    if dup:
        raise DriverConfigError(f'register map: duplicate topic(s) {dup}')
    for table in ('holding', 'input'):
        used: dict[int, str] = {}
        for f in fields:
            if f.table != table:
                continue
            for a in range(f.address, f.address + f.count):
                if a in used:
                    raise DriverConfigError(
                        f'register map: fields {used[a]!r} and {f.name!r} overlap at {table} '
                        f'register {a}')
                used[a] = f.name
    command = None
    if top.get('command') is not None:
        c = check_keys('command', top['command'], _CMD_KEYS, {'field', 'topic', 'guard'})
        fname = get_str('command', c, 'field')
        if fname not in names:
            raise DriverConfigError(f'command.field {fname!r} is not a field of the map')
        f = fields[names.index(fname)]
        if f.access != 'rw' or f.kind == 'bits16':
            raise DriverConfigError(f'command.field {fname!r} must be a numeric rw field')
        topic = get_str('command', c, 'topic')
        if topic not in COMMAND_TOPICS:
            raise DriverConfigError(f'command.topic {topic!r} is not a command topic')
        guard = parse_guard('command.guard', c['guard'])
        limits = KINDS[f.kind][2]
        if limits is not None:
            for v in (guard.low, guard.high):
                if not limits[0] <= f.scale.to_raw(v) <= limits[1]:
                    raise DriverConfigError(f'command.guard bound {v:g} does not fit {f.kind}')
        tol = get_float('command', c, 'readback_tolerance', 1e-3)
        if tol < 0.0:
            raise DriverConfigError('command.readback_tolerance must be >= 0')
        sp_topic = check_topic_name(
            'command.setpoint_topic', c.get('setpoint_topic', default_setpoint_topic(topic)))
        if sp_topic in topics or sp_topic == topic:
            raise DriverConfigError(f'command.setpoint_topic {sp_topic!r} is already a topic '
                                    'of the map')
        command = FeederCommand(f, topic, guard, tol, sp_topic)
    return RegisterMap(name=str(top.get('name', '')), device_id=device_id,
                       stale_timeout_s=stale, max_block_gap=gap, fields=tuple(fields),
                       command=command, source=source)


def load_register_map(ref: str | Path = 'feeder_registers') -> RegisterMap:
    """Load a register map by path or by packaged name (default ``feeder_registers``)."""
    data, path = read_yaml(ref)
    try:
        return parse_register_map(data, source=path)
    except DriverConfigError as exc:
        raise DriverConfigError(f'{path}: {exc}') from None
