"""Lab records: lab results and outputs read from real bags written by the project's writer."""

import math
import struct

import numpy as np
import pytest
from tse_bringup.bag_writer import BagWriter, default_typestore
from tse_bringup.lab_result import LAB_RESULT_LABEL, LabResult

from tse_ident.errors import DataError, MissingChannelError, RecordTooShortError
from tse_ident.lab_records import (LAB_RESULT_TYPE, SKIP_REASONS, SkippedLabMessage,
                                   find_lab_topics, lab_namespace, lab_result_cdr,
                                   namespaced_topic, read_lab_results, read_outputs,
                                   write_quality_bag)

STORE = default_typestore()
F64 = 'std_msgs/msg/Float64'


def _f64(v):
    return bytes(STORE.serialize_cdr(STORE.types[F64](data=float(v)), F64))


def same(results, expected):
    """Lab results equal field by field (NaN == NaN: 'not measured' on both sides)."""
    np.testing.assert_array_equal([r.to_array() for r in results],
                                  [r.to_array() for r in expected])


GOOD = [LabResult(300.0, 350.0, 1.83, 1570.0), LabResult(100.0, 150.0, 2.42, math.nan),
        LabResult(200.0, 250.0, math.nan, 1155.0)]


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_results_and_bad_messages_from_a_bag_of_the_bag_writer(tmp_path, storage):
    """BagWriter directly, as the recorder uses it: every kind of bad message is counted."""
    path = tmp_path / 'run'
    with BagWriter(path, storage=storage, fsync=False) as w:
        h = w.add_topic('/tse/quality/lab/result', LAB_RESULT_TYPE)
        m = w.add_topic('/tse/die/melt_pressure', F64)
        for i in range(5):
            w.write(m, i * 10 ** 9, _f64(500.0 + i))
        stamp = iter(range(1400, 1500))

        def put(data):
            w.write(h, next(stamp) * 10 ** 9, data)
        for r in GOOD:
            put(lab_result_cdr(r))
        put(lab_result_cdr([1.0, 2.0, 3.0]))                     # wrong length
        put(lab_result_cdr([1.0, 2.0, 3.0, 4.0, 5.0]))           # wrong length
        put(lab_result_cdr([50.0, 0.0, 3.2, 1000.0]))            # reversed window
        put(lab_result_cdr([math.nan, 50.0, 3.2, 1000.0]))       # NaN start
        put(lab_result_cdr([0.0, math.inf, 3.2, 1000.0]))        # inf end
        put(lab_result_cdr([0.0, 50.0, -1.0, 1000.0]))           # MI < 0
        put(lab_result_cdr([0.0, 50.0, 3.2, 0.0]))               # viscosity 0
        put(b'\x00\x01\x00\x00\xff\xff')                         # no valid CDR
        put(lab_result_cdr(GOOD[0]))                             # the same result again
        put(lab_result_cdr(GOOD[0], little_endian=False))        # and big-endian
    lab = read_lab_results(path)
    assert lab.namespace == '/tse'
    same(lab.results, [GOOD[1], GOOD[2], GOOD[0]])               # by sample start
    assert [r.stamp_s for r in lab.records] == [1401.0, 1402.0, 1400.0]
    assert {r.topic for r in lab.records} == {'/tse/quality/lab/result'}
    assert lab.skip_counts == {'wrong length': 2, 'bad values': 5, 'undecodable': 1,
                               'duplicate': 2}
    details = [s.detail for s in lab.skipped]
    assert details[0] == f'3 values, expected 4 ({LAB_RESULT_LABEL})'
    assert 'window' in details[2] and 'melt_index_g_10min' in details[5]
    assert 'viscosity_pa_s' in details[6]
    assert [s.stamp_s for s in lab.skipped] == [1403.0 + i for i in range(10)]
    assert lab.describe() == ('3 lab results in namespace /tse from 1 bag; skipped 10 '
                              'message(s): 5 bad values, 2 duplicate, 1 undecodable, '
                              '2 wrong length')
    # the single storage file works as well as the directory
    f = next(p for p in path.iterdir() if p.suffix in ('.mcap', '.db3'))
    same(read_lab_results(f).results, lab.results)


def test_a_lab_topic_of_another_type_is_skipped_as_wrong_type(tmp_path):
    path = tmp_path / 'str'
    with BagWriter(path, fsync=False) as w:
        h = w.add_topic('/tse/quality/lab/result', 'std_msgs/msg/String')
        msg = STORE.types['std_msgs/msg/String'](data='MI 2.4')
        raw = bytes(STORE.serialize_cdr(msg, 'std_msgs/msg/String'))
        for i in range(3):
            w.write(h, (10 + i) * 10 ** 9, raw)
    lab = read_lab_results(path)
    assert lab.records == ()
    assert lab.skip_counts == {'wrong type': 3}
    assert 'std_msgs/msg/String' in lab.skipped[0].detail


def _two_lines(path):
    """One bag, two lines: /tse and /line2 each with lab results and a die pressure."""
    t = np.arange(0.0, 100.0, 0.5)
    with BagWriter(path, fsync=False) as w:
        a = w.add_topic('/tse/quality/lab/result', LAB_RESULT_TYPE)
        b = w.add_topic('/line2/quality/lab/result', LAB_RESULT_TYPE)
        p1 = w.add_topic('/tse/die/melt_pressure', F64)
        p2 = w.add_topic('/line2/die/melt_pressure', F64)
        for ti in t:
            w.write(p1, int(ti * 1e9), _f64(500.0))
            w.write(p2, int(ti * 1e9), _f64(800.0))
        w.write(a, 60 * 10 ** 9, lab_result_cdr(LabResult(10.0, 20.0, 2.0)))
        w.write(b, 61 * 10 ** 9, lab_result_cdr(LabResult(30.0, 40.0, 3.0)))
        w.write(b, 62 * 10 ** 9, lab_result_cdr(LabResult(50.0, 60.0, 3.5)))
    return path


def test_several_namespaces_need_a_choice(tmp_path):
    path = _two_lines(tmp_path / 'two')
    assert set(find_lab_topics(path)) == {'/tse', '/line2'}
    with pytest.raises(DataError, match=r'2 namespaces: /line2, /tse .*--namespace'):
        read_lab_results(path)
    lab = read_lab_results(path, namespace='line2')
    assert lab.namespace == '/line2'
    assert [r.melt_index_g_10min for r in lab.results] == [3.0, 3.5]
    same(read_lab_results(path, namespace='/tse/').results, [LabResult(10.0, 20.0, 2.0)])
    with pytest.raises(MissingChannelError, match=r'namespace /nope .* /line2, /tse'):
        read_lab_results(path, namespace='nope')
    # the outputs come from the chosen namespace, not the other line's
    out = read_outputs(path, ['die/melt_pressure'], '/line2')
    np.testing.assert_array_equal(out['die/melt_pressure'].values, 800.0)


def test_root_namespace_and_several_bags(tmp_path):
    t = np.arange(0.0, 60.0, 1.0)
    a = write_quality_bag(tmp_path / 'a', channels={'/die/melt_pressure': (t, 1.0 + 0 * t)},
                          lab=[(30.0, LabResult(0.0, 10.0, 2.0))],
                          lab_topic='/quality/lab/result')
    b = write_quality_bag(tmp_path / 'b', channels={'/die/melt_pressure': (t, 2.0 + 0 * t)},
                          lab=[(40.0, LabResult(0.0, 10.0, 2.0)),      # same as in a
                               (41.0, LabResult(20.0, 30.0, 2.5))],
                          lab_topic='/quality/lab/result')
    c = write_quality_bag(tmp_path / 'c', channels={'/die/melt_pressure': (t, 3.0 + 0 * t)})
    lab = read_lab_results([a, b, c])
    assert lab.namespace == '/'
    same(lab.results, [LabResult(0.0, 10.0, 2.0), LabResult(20.0, 30.0, 2.5)])
    assert [r.bag for r in lab.records] == [str(a), str(b)]
    assert lab.skip_counts == {'duplicate': 1}
    assert dict(lab.topics) == {str(a): '/quality/lab/result', str(b): '/quality/lab/result'}
    assert read_outputs(c, ['die/melt_pressure'], '/')['die/melt_pressure'].values[0] == 3.0


@pytest.mark.parametrize('topic, ns', [
    ('/tse/quality/lab/result', '/tse'), ('/quality/lab/result', '/'),
    ('quality/lab/result', '/'), ('/a/b/quality/lab/result', '/a/b'),
    ('/tse/myquality/lab/result', None), ('/tse/quality/lab/result/x', None),
    ('/tse/quality/lab/melt_index', None),
])
def test_lab_namespace_needs_the_suffix_at_a_name_boundary(topic, ns):
    assert lab_namespace(topic) == ns


def test_namespaced_topic_resolution():
    avail = ['/tse/die/melt_pressure', '/line2/die/melt_pressure', '/tse/x/die/melt_pressure',
             '/tse/drive/torque']
    assert namespaced_topic('die/melt_pressure', '/tse', avail) == '/tse/die/melt_pressure'
    assert namespaced_topic('torque', 'tse', avail) == '/tse/drive/torque'
    assert namespaced_topic('/line2/die/melt_pressure', '/tse', avail) == \
        '/line2/die/melt_pressure'
    with pytest.raises(MissingChannelError, match='namespace /line2: channel .drive/torque. '
                       'not found'):
        namespaced_topic('drive/torque', '/line2', avail)
    with pytest.raises(MissingChannelError, match='ambiguous'):
        namespaced_topic('melt_pressure', '/tse', avail)
    with pytest.raises(MissingChannelError, match='not found'):
        namespaced_topic('/tse/nothing', '/tse', avail)


def test_read_outputs_keeps_nan_and_equal_stamps_and_reads_optional_channels(tmp_path):
    t = [1.0, 1.0, 1.0, 1.5, 2.0]                    # a sim-time burst shares one stamp
    v = [1.0, 2.0, np.nan, 4.0, 5.0]
    path = write_quality_bag(tmp_path / 'r', channels={'/tse/die/melt_temperature': (t, v)},
                             lab=[(9.0, LabResult(1.0, 2.0, 2.0))])
    out = read_outputs(path, ['die/melt_temperature'], '/tse',
                       optional=['feeder/blend', 'die/melt_temperature'])
    assert set(out) == {'die/melt_temperature'}
    np.testing.assert_array_equal(out['die/melt_temperature'].t, t)
    np.testing.assert_array_equal(out['die/melt_temperature'].values, v)
    with pytest.raises(MissingChannelError, match=r'r: namespace /tse: channel '
                       r"'drive/torque' not found; available: \['/tse/die/melt_temperature'"):
        read_outputs(path, ['drive/torque'], '/tse')
    with pytest.raises(MissingChannelError, match='not std_msgs/msg/Float64'):
        read_outputs(path, ['quality/lab/result'], '/tse')


def test_a_channel_without_messages_is_an_error(tmp_path):
    path = tmp_path / 'empty'
    with BagWriter(path, fsync=False) as w:
        w.add_topic('/tse/drive/torque', F64)
        h = w.add_topic('/tse/quality/lab/result', LAB_RESULT_TYPE)
        w.write(h, 10 ** 9, lab_result_cdr(LabResult(0.0, 1.0, 2.0)))
    with pytest.raises(RecordTooShortError, match='no messages'):
        read_outputs(path, ['drive/torque'], '/tse')


def test_missing_incomplete_and_lab_less_bags_are_clear_errors(tmp_path):
    with pytest.raises(DataError, match='no such file'):
        read_lab_results(tmp_path / 'nothing')
    with pytest.raises(DataError, match='no bag'):
        read_lab_results([])
    w = BagWriter(tmp_path / 'cut', fsync=False).open()
    h = w.add_topic('/tse/quality/lab/result', LAB_RESULT_TYPE)
    w.write(h, 10 ** 9, lab_result_cdr(LabResult(0.0, 1.0, 2.0)))
    w.flush()
    w.abort()                                       # what kill -9 leaves
    with pytest.raises(DataError, match='tse recover'):
        read_lab_results(tmp_path / 'cut')
    t = np.arange(5.0)
    plain = write_quality_bag(tmp_path / 'plain', channels={'/tse/drive/torque': (t, t)})
    with pytest.raises(MissingChannelError, match='no lab-result topic'):
        read_lab_results(plain)


def test_lab_result_cdr_is_what_the_typestore_writes():
    raw = lab_result_cdr(GOOD[0])
    msg = STORE.deserialize_cdr(raw, LAB_RESULT_TYPE)
    np.testing.assert_array_equal(msg.data, GOOD[0].to_array())
    assert msg.layout.dim[0].label == LAB_RESULT_LABEL and msg.layout.dim[0].size == 4
    # write_quality_bag's Float64 bytes equal the typestore's
    assert b'\x00\x01\x00\x00' + struct.pack('<d', 2.5) == _f64(2.5)


def test_skipped_message_reason_is_checked():
    assert set(SKIP_REASONS) >= {'wrong length', 'bad values'}
    with pytest.raises(ValueError, match='reason'):
        SkippedLabMessage('b', '/t', 0.0, 'odd', '')
