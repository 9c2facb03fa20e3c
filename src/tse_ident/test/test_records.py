"""Records: CSV and rosbag2 readers, alignment onto one time base, and every data error."""

import json

import numpy as np
import pytest
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from tse_ident.errors import (GapError, MissingChannelError, NaNRunError,
                              NonMonotonicTimeError, RecordTooShortError)
from tse_ident.records import (IdData, Series, align, bag_topics, load_series, read_bag,
                               read_bag_strings, read_csv, resolve_channel, write_bag)

STORE = get_typestore(Stores.ROS2_JAZZY)
F64 = 'std_msgs/msg/Float64'


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_bag_round_trip_and_alignment(tmp_path, storage):
    t = 100.0 + np.arange(200) * 0.1
    jitter = np.random.default_rng(0).uniform(0, 0.02, t.size)
    speed = 140 + 10 * np.sign(np.sin(t / 3))
    temp = 211 + 0.01 * np.arange(t.size)
    path = tmp_path / 'run'
    meta = json.dumps({'kind': 'rbs', 'n_values': 3})
    write_bag(path, {'/tse/drive/screw_speed': (t + jitter, speed),
                     '/tse/die/melt_temperature': (t + 0.05, temp)}, storage=storage,
              strings={'/tse/excitation/metadata': [(100.0, meta)]})
    assert bag_topics(path)['/tse/drive/screw_speed'] == F64
    raw = read_bag(path, ['drive/screw_speed', 'die/melt_temperature'])
    np.testing.assert_allclose(raw['drive/screw_speed'].t, t + jitter, atol=1e-9)
    np.testing.assert_array_equal(raw['drive/screw_speed'].values, speed)
    data = align(raw, 0.1)
    # common span starts at the later first stamp; ZOH takes the last value at/before
    assert data.t0 == pytest.approx(100.05)
    np.testing.assert_allclose(data['die/melt_temperature'], temp[:data.n])
    # the single-file path (.mcap / .db3) works too
    f = next(p for p in path.iterdir() if p.suffix in ('.mcap', '.db3'))
    assert set(load_series(f)) == {'/tse/drive/screw_speed', '/tse/die/melt_temperature'}
    assert json.loads(read_bag_strings(path, 'excitation/metadata')[0][1]) == json.loads(meta)


def test_big_endian_float64_messages_are_read(tmp_path):
    path = write_bag(tmp_path / 'be', {'/tse/x': ([1.0, 2.0, 3.0], [1.5, -2.25, 1e300])},
                     little_endian=False)
    s = read_bag(path)['/tse/x']
    np.testing.assert_array_equal(s.values, [1.5, -2.25, 1e300])
    np.testing.assert_array_equal(s.t, [1.0, 2.0, 3.0])


def test_bags_written_by_rosbags_writer_directly_are_read(tmp_path):
    """The recorder's own layout: Writer + typestore serialisation (not our helper)."""
    cls = STORE.types[F64]
    path = tmp_path / 'direct'
    with Writer(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        c = w.add_connection('/tse/feeder/feed_rate', F64, typestore=STORE)
        for i in range(20):
            w.write(c, 5 * 10 ** 8 * i, STORE.serialize_cdr(cls(data=6.0 + i), F64))
    s = read_bag(path, ['feeder/feed_rate'])['feeder/feed_rate']
    np.testing.assert_allclose(s.t, 0.5 * np.arange(20))
    np.testing.assert_array_equal(s.values, 6.0 + np.arange(20))
    with pytest.raises(ValueError, match='storage'):
        write_bag(tmp_path / 'x', {}, storage='rosbag1')


def test_a_sim_time_bag_with_bursts_of_equal_stamps_is_read_and_says_what_it_re_timed(tmp_path):
    """A recorder on sim time: the samples before the first /clock share the first stamp,
    and after a clock stall a burst shares the last known one (gap after it)."""
    t = list(5.0 + 0.1 * np.arange(10))          # 5.0 ... 5.9
    stamps = [5.0, 5.0, 5.0] + t[1:5] + [5.5] * 3 + t[8:]   # held start; burst at 5.5
    values = np.arange(len(stamps), dtype=float)
    path = write_bag(tmp_path / 'sim', {'/tse/die/melt_temperature': (stamps, values)})
    s = read_bag(path, ['die/melt_temperature'])['die/melt_temperature']
    assert np.all(np.diff(s.t) > 0)
    # the held start does not fit before 5.1: only its last sample is kept
    assert s.dropped == 2
    np.testing.assert_allclose(s.t[:5], [5.0, 5.1, 5.2, 5.3, 5.4])
    # the burst at 5.5 fits into the gap before 5.8: spread at the 0.1 s median interval
    np.testing.assert_allclose(s.t[5:8], [5.5, 5.6, 5.7])
    assert s.retimed == 2
    np.testing.assert_array_equal(s.values, values[2:])
    # a clean bag reports nothing
    clean = write_bag(tmp_path / 'clean', {'/tse/x': (t, np.zeros(10))})
    c = read_bag(clean)['/tse/x']
    assert (c.retimed, c.dropped) == (0, 0)
    one = write_bag(tmp_path / 'one', {'/tse/x': ([1.0, 1.0], [0.0, 1.0])})
    with pytest.raises(NonMonotonicTimeError, match='share one time stamp'):
        read_bag(one)


def test_bag_missing_topic_is_named(tmp_path):
    path = tmp_path / 'b'
    write_bag(path, {'/tse/die/melt_pressure': ([1.0, 2.0], [1.0, 2.0])})
    with pytest.raises(MissingChannelError, match="feeder/feed_rate.*available.*melt_pressure"):
        read_bag(path, ['feeder/feed_rate'])


def test_resolve_channel_suffix_and_ambiguity():
    names = ['/tse/die/melt_pressure', '/tse/zone_a/melt_pressure', '/tse/feeder/feed_rate']
    assert resolve_channel('feed_rate', names) == '/tse/feeder/feed_rate'
    assert resolve_channel('die/melt_pressure', names) == '/tse/die/melt_pressure'
    with pytest.raises(MissingChannelError, match='ambiguous'):
        resolve_channel('melt_pressure', names)


def test_csv_reader_and_missing_column(tmp_path):
    p = tmp_path / 'r.csv'
    p.write_text('t,N,Tm\n0,140,211\n1,150,\n2,150,212\n')
    s = read_csv(p)
    np.testing.assert_array_equal(s['N'].values, [140, 150, 150])
    assert np.isnan(s['Tm'].values[1])
    with pytest.raises(MissingChannelError, match="'Pm' not found"):
        load_series(p, ['Pm'])
    q = tmp_path / 'no_time.csv'
    q.write_text('a,b\n1,2\n')
    with pytest.raises(MissingChannelError, match='no time column'):
        read_csv(q)


def test_non_monotonic_time_is_rejected(tmp_path):
    p = tmp_path / 'r.csv'
    p.write_text('t,N\n0,1\n1,2\n0.5,3\n')
    with pytest.raises(NonMonotonicTimeError, match='sample 2'):
        read_csv(p)
    with pytest.raises(NonMonotonicTimeError, match='strictly increase'):
        Series('x', [0.0, 1.0, 1.0], [1.0, 2.0, 3.0])


def _series(t, v, name='y'):
    return {name: Series(name, np.asarray(t, float), np.asarray(v, float))}


def test_short_nan_runs_are_bridged_long_ones_raise():
    t = np.arange(100) * 0.1
    v = np.arange(100, dtype=float)
    v[40:43] = np.nan                                  # 0.3 s run: bridged
    d = align(_series(t, v), 0.1, method='linear', max_nan_s=1.0)
    np.testing.assert_allclose(d['y'], np.arange(100.0))
    v[40:70] = np.nan                                  # 3 s run: refused
    with pytest.raises(NaNRunError, match=r"'y': 30 non-finite samples from 4 s"):
        align(_series(t, v), 0.1, max_nan_s=1.0)
    with pytest.raises(NaNRunError, match='non-finite'):
        align(_series(t, np.full(100, np.inf)), 0.1)


def test_gap_is_reported_with_its_time():
    t = np.concatenate([np.arange(50) * 0.1, 10.0 + np.arange(50) * 0.1])
    with pytest.raises(GapError, match=r'between 4.9 s and 10 s'):
        align(_series(t, np.ones(t.size)), 0.1)
    # a window outside the common span is a gap as well
    with pytest.raises(GapError, match='not covered'):
        align(_series(np.arange(10.0), np.ones(10)), 1.0, t_end=20.0)


def test_too_short_record():
    with pytest.raises(RecordTooShortError, match='need at least 10'):
        align(_series(np.arange(5.0), np.ones(5)), 1.0)
    with pytest.raises(RecordTooShortError, match='1 samples'):
        align(_series([0.0], [1.0]), 1.0)


def test_zoh_and_linear_sampling():
    s = _series([0.0, 1.0, 2.0, 3.0], [0.0, 10.0, 20.0, 30.0])
    np.testing.assert_allclose(align(s, 0.5, min_samples=2)['y'], [0, 0, 10, 10, 20, 20, 30])
    np.testing.assert_allclose(align(s, 0.5, method='linear', min_samples=2)['y'],
                               [0, 5, 10, 15, 20, 25, 30])


def test_iddata_checks_and_split(tmp_path):
    d = IdData(1.0, {'u': np.arange(10.0), 'y': np.ones(10)}, t0=5.0)
    a, b = d.split(0.5)
    assert (a.n, b.n, b.t0) == (5, 5, 10.0)
    with pytest.raises(MissingChannelError, match="no signal 'z'"):
        d['z']
    with pytest.raises(NaNRunError, match="'y' has 1 non-finite"):
        IdData(1.0, {'y': [1.0, np.nan]})
    with pytest.raises(ValueError, match='equal lengths'):
        IdData(1.0, {'u': [1.0], 'y': [1.0, 2.0]})
    d.to_csv(tmp_path / 'd.csv')
    back = read_csv(tmp_path / 'd.csv')
    np.testing.assert_allclose(back['u'].t, d.t)
    np.testing.assert_allclose(back['u'].values, d['u'])
