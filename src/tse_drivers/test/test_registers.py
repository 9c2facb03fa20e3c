"""Register map: 16/32-bit codecs, word and byte order, scaled integers, bits, read blocks."""
from __future__ import annotations

import copy
import math
import struct

import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from pymodbus.client.mixin import ModbusClientMixin

from tse_drivers.interface import DriverConfigError
from tse_drivers.registers import EncodeError, RegisterField, load_register_map, parse_register_map
from tse_drivers.scaling import LinearScale, ValidRange

DT = ModbusClientMixin.DATATYPE


def f32(word_order='big', byte_order='big'):
    return RegisterField('x', 10, 'float32', word_order=word_order, byte_order=byte_order)


@pytest.mark.parametrize('word_order, byte_order, regs', [
    ('big', 'big', [0x3F80, 0x0000]),        # ABCD
    ('little', 'big', [0x0000, 0x3F80]),     # CDAB (word swap)
    ('big', 'little', [0x803F, 0x0000]),     # BADC (byte swap)
    ('little', 'little', [0x0000, 0x803F]),  # DCBA
])
def test_float32_one_in_every_order(word_order, byte_order, regs):
    f = f32(word_order, byte_order)
    assert f.encode(1.0) == regs
    assert f.decode(regs) == 1.0


@settings(deadline=None)
@given(st.floats(allow_nan=False, allow_infinity=False, width=32),
       st.sampled_from(['big', 'little']))
def test_float32_matches_pymodbus_and_round_trips(value, word_order):
    f = f32(word_order)
    regs = f.encode(value)
    assert regs == ModbusClientMixin.convert_to_registers(value, DT.FLOAT32, word_order)
    assert f.decode(regs) == value
    assert ModbusClientMixin.convert_from_registers(regs, DT.FLOAT32, word_order) == value


def test_float32_nan_survives_and_overflow_is_refused():
    f = f32()
    assert math.isnan(f.decode(f.encode(math.nan)))
    with pytest.raises(EncodeError, match='overflows float32'):
        f.encode(1e39)


@settings(deadline=None)
@given(st.integers(-2 ** 31, 2 ** 31 - 1), st.sampled_from(['big', 'little']))
def test_int32_matches_pymodbus(value, word_order):
    f = RegisterField('x', 0, 'int32', word_order=word_order)
    regs = f.encode(value)
    assert regs == ModbusClientMixin.convert_to_registers(value, DT.INT32, word_order)
    assert f.decode(regs) == value


def test_scaled_integers_round_and_check_their_range():
    f = RegisterField('speed', 4, 'uint16', scale=LinearScale(0.1))
    assert f.encode(45.06) == [451]
    assert f.decode([451]) == pytest.approx(45.1)
    with pytest.raises(EncodeError, match='does not fit uint16'):
        f.encode(-1.0)
    with pytest.raises(EncodeError, match='does not fit uint16'):
        f.encode(6553.6)
    g = RegisterField('t', 0, 'int16', scale=LinearScale(0.1, -50.0))
    assert g.encode(-60.0) == [(-100) & 0xFFFF]
    assert g.decode([(-100) & 0xFFFF]) == pytest.approx(-60.0)


def test_bits16():
    f = RegisterField('status', 8, 'bits16', bits={'running': 0, 'remote': 1, 'alarm': 15})
    regs = f.encode({'running': True, 'alarm': True})
    assert regs == [0x8001]
    assert f.decode([0x8002]) == {'running': False, 'remote': True, 'alarm': True}
    with pytest.raises(EncodeError, match='unknown bit'):
        f.encode({'door': True})


def test_decode_checks_the_register_count_and_values():
    with pytest.raises(ValueError, match='2 registers expected'):
        f32().decode([1])
    with pytest.raises(ValueError, match='outside 0..65535'):
        f32().decode([70000, 0])


def test_packaged_map_is_read_in_one_block():
    m = load_register_map()
    blocks = m.read_blocks()
    assert len(blocks) == 1 and (blocks[0].address, blocks[0].count) == (0, 10)
    regs = [0] * 10
    regs[0:2] = m.field('setpoint').encode(6.5)
    regs[2:4] = m.field('actual_feed_rate').encode(6.25)
    regs[4:5] = m.field('motor_speed').encode(31.3)
    regs[8:9] = m.field('status').encode({'running': True, 'remote': True})
    out = blocks[0].decode(regs)
    assert out['setpoint'] == 6.5 and out['actual_feed_rate'] == 6.25
    assert out['motor_speed'] == pytest.approx(31.3)
    assert out['status'] == {'running': True, 'remote': True, 'alarm': False,
                             'gravimetric': False}
    assert m.field('setpoint').word_order == 'little'
    assert [f.topic for f in m.topic_fields] == ['feeder/feed_rate']
    assert m.command.guard.rate_limit_per_s == 0.5


def test_read_blocks_split_on_gaps_tables_and_the_125_register_limit():
    fields = [
        {'name': 'a', 'address': 0, 'kind': 'float32'},
        {'name': 'b', 'address': 6, 'kind': 'uint16'},          # gap 4: same block
        {'name': 'c', 'address': 12, 'kind': 'uint16'},         # gap 5: new block
        {'name': 'd', 'address': 130, 'kind': 'uint16'},        # > 125 from c: new block
        {'name': 'e', 'address': 0, 'kind': 'uint16', 'table': 'input'},
    ]
    m = parse_register_map({'schema': 'tse-feeder-registers/1', 'max_block_gap': 4,
                            'fields': fields})
    got = [(b.table, b.address, b.count, [f.name for f in b.fields]) for b in m.read_blocks()]
    assert got == [('holding', 0, 7, ['a', 'b']), ('holding', 12, 1, ['c']),
                   ('holding', 130, 1, ['d']), ('input', 0, 1, ['e'])]


@pytest.fixture(scope='module')
def raw_map():
    return yaml.safe_load(load_register_map().source.read_text())


def _mutate(raw, path, value):
    data = copy.deepcopy(raw)
    node = data
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return data


@pytest.mark.parametrize('path, value, match', [
    (('fields', 1, 'address'), 1, "overlap at holding register 1"),
    (('fields', 0, 'kind'), 'float16', "kind 'float16' not one of"),
    (('fields', 0, 'word_order'), 'middle', "word_order must be 'big' or 'little'"),
    (('fields', 1, 'topic'), 'feeder/rate', 'not in the interface table'),
    (('fields', 1, 'unit'), 'g/s', "unit 'g/s' but feeder/feed_rate is in kg/h"),
    (('fields', 2, 'range'), [0.0, 7000.0], 'needs raw 70000, outside uint16'),
    (('fields', 3, 'bits'), {'a': 0, 'b': 0}, 'two bits share an index'),
    (('fields', 3, 'bits'), {'a': 16}, 'outside 0..15'),
    (('command', 'field'), 'actual_feed_rate', 'must be a numeric rw field'),
    (('command', 'topic'), 'feeder/feed_rate', 'not a command topic'),
    (('device_id',), 300, 'device_id 300 outside'),
    (('fields', 0, 'table'), 'input', 'input registers cannot be written'),
    (('command', 'setpoint_topic'), 'feeder/feed_rate', "already a topic of the map"),
    (('command', 'setpoint_topic'), 'feeder/feed rate', 'not a relative topic name'),
])
def test_bad_maps_are_refused_naming_the_field(raw_map, path, value, match):
    with pytest.raises(DriverConfigError, match=match):
        parse_register_map(_mutate(raw_map, path, value))


def test_set_point_read_back_topic_defaults_to_the_contract_and_is_configurable(raw_map):
    assert load_register_map().command.setpoint_topic == 'feeder/feed_rate/setpoint'
    data = copy.deepcopy(raw_map)
    del data['command']['setpoint_topic']
    assert parse_register_map(data).command.setpoint_topic == 'feeder/feed_rate/setpoint'
    other = parse_register_map(_mutate(raw_map, ('command', 'setpoint_topic'), 'feeder/sp'))
    assert other.command.setpoint_topic == 'feeder/sp'


def test_encode_raw_layout_is_big_endian_per_register():
    f = RegisterField('x', 0, 'uint32', word_order='big')
    assert f.encode_raw(0x12345678) == [0x1234, 0x5678]
    assert struct.pack('>HH', *f.encode_raw(0x12345678)) == bytes.fromhex('12345678')
    g = RegisterField('x', 0, 'float32', valid=ValidRange(0.0, 1.0))
    assert g.valid.contains(0.5)
