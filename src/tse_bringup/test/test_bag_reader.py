"""read_bag_series / read_bag_strings / bag_info on bags written by BagWriter."""
from __future__ import annotations

import numpy as np
import pytest

from tse_bringup.bag_reader import (BagIncompleteError, BagReadError, bag_info, decode_float64,
                                    read_bag_series, read_bag_strings, resolve_topic)
from tse_bringup.bag_writer import BagWriter, default_typestore

TS = default_typestore()
F64 = 'std_msgs/msg/Float64'
STR = 'std_msgs/msg/String'


def ser(msgtype: str, little_endian: bool = True, **fields) -> bytes:
    return bytes(TS.serialize_cdr(TS.types[msgtype](**fields), msgtype,
                                  little_endian=little_endian))


def make_bag(path, storage='mcap'):
    rng = np.random.default_rng(3)
    temp = 200.0 + rng.normal(size=30)
    with BagWriter(path, storage=storage) as w:
        t_h = w.add_topic('/tse/die/melt_temperature', F64)
        p_h = w.add_topic('/tse/die/melt_pressure', F64)
        e_h = w.add_topic('/tse/events', STR)
        w.add_topic('/tse/empty', F64)
        for k in range(30):
            w.write(t_h, 10_000_000_000 + k * 100_000_000, ser(F64, data=float(temp[k])))
            if k % 3 == 0:
                w.write(p_h, 10_050_000_000 + k * 100_000_000, ser(F64, data=350.0 + k))
        w.write(e_h, 11_000_000_000, ser(STR, data='{"kind": "start"}'))
        w.write(e_h, 12_000_000_000, ser(STR, data='{"kind": "stop"}'))
    return temp


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_read_bag_series_returns_stamps_and_values(tmp_path, storage):
    temp = make_bag(tmp_path / 'b', storage)
    s = read_bag_series(tmp_path / 'b')
    assert set(s) == {'/tse/die/melt_temperature', '/tse/die/melt_pressure', '/tse/empty'}
    t, v = s['/tse/die/melt_temperature']
    assert t.dtype == np.int64 and v.dtype == np.float64
    np.testing.assert_array_equal(t, 10_000_000_000 + 100_000_000 * np.arange(30))
    np.testing.assert_array_equal(v, temp)
    t, v = s['/tse/die/melt_pressure']
    np.testing.assert_array_equal(v, 350.0 + np.arange(0, 30, 3))
    assert s['/tse/empty'][0].size == 0


def test_topics_resolve_relative_names_and_keep_the_callers_keys(tmp_path):
    make_bag(tmp_path / 'b')
    s = read_bag_series(tmp_path / 'b', ['die/melt_pressure', '/tse/die/melt_temperature',
                                         'zone_a/melt_pressure'])
    assert set(s) == {'die/melt_pressure', '/tse/die/melt_temperature'}   # absent: left out
    with pytest.raises(BagReadError, match='zone_a/melt_pressure is not in the bag'):
        read_bag_series(tmp_path / 'b', ['zone_a/melt_pressure'], strict=True)
    with pytest.raises(BagReadError, match='not std_msgs/msg/Float64'):
        read_bag_series(tmp_path / 'b', ['events'])
    names = ['/tse/die/melt_pressure', '/line2/die/melt_pressure', '/x']
    assert resolve_topic('x', names) == '/x'
    assert resolve_topic('die/melt_pressure', names) is None              # ambiguous
    assert resolve_topic('tse/die/melt_pressure', names) == '/tse/die/melt_pressure'


def test_read_bag_strings(tmp_path):
    make_bag(tmp_path / 'b')
    (t, texts), = read_bag_strings(tmp_path / 'b').values()
    np.testing.assert_array_equal(t, [11_000_000_000, 12_000_000_000])
    assert texts == ['{"kind": "start"}', '{"kind": "stop"}']
    assert list(read_bag_strings(tmp_path / 'b', ['events'])) == ['events']


def test_bag_info(tmp_path):
    make_bag(tmp_path / 'b', 'sqlite3')
    info = bag_info(tmp_path / 'b')
    assert info.storage == 'sqlite3'
    assert info.message_count == 42
    assert {t.name: t.count for t in info.topics}['/tse/die/melt_pressure'] == 10
    assert info.start_ns == 10_000_000_000
    assert info.end_ns == 12_900_000_000
    assert info.duration_s == pytest.approx(2.9)
    assert '/tse/events' in info.describe()


def test_incomplete_and_missing_bags_are_named(tmp_path):
    w = BagWriter(tmp_path / 'open').open()
    w.add_topic('/x', F64)
    with pytest.raises(BagIncompleteError, match='interrupted recording.*tse recover'):
        bag_info(tmp_path / 'open')
    w.close()
    with pytest.raises(BagReadError, match='does not exist'):
        read_bag_series(tmp_path / 'nope')


@pytest.mark.parametrize('little_endian', [True, False])
@pytest.mark.parametrize('value', [0.0, -1.25, 1e300, float('inf')])
def test_decode_float64_matches_the_cdr_serialiser(value, little_endian):
    assert decode_float64(ser(F64, little_endian, data=value)) == value
    assert np.isnan(decode_float64(ser(F64, little_endian, data=float('nan'))))
    with pytest.raises(BagReadError, match='need 12'):
        decode_float64(b'\x00\x01\x00\x00')
