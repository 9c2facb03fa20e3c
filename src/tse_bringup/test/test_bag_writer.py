"""BagWriter / BagRecorder / TopicSelection: bags that rosbags reads, flush on disk, policies."""
from __future__ import annotations

import sqlite3
from datetime import datetime

import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from tse_bringup.bag_recover import count_mcap_messages
from tse_bringup.bag_writer import (CLOCK_TYPE, RECORDING_MARKER, BagRecorder, BagWriteError,
                                    BagWriter, PublishTimeStamper, SimClockMap, TopicSelection,
                                    UnknownMessageType, decode_clock, default_bag_name,
                                    default_typestore, subscription_qos, validate_bag_name)

TS = default_typestore()
F64 = 'std_msgs/msg/Float64'
S_NS = 1_000_000_000


def f64(x: float) -> bytes:
    return bytes(TS.serialize_cdr(TS.types[F64](data=x), F64))


def qos(rel: QosReliability, dur: QosDurability) -> Qos:
    t = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, 10, rel, dur, t, t, QosLiveliness.AUTOMATIC, t, False)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_closed_bag_reads_back_with_counts_stamps_and_payloads(tmp_path, storage):
    bag = tmp_path / 'b'
    with BagWriter(bag, storage=storage, custom_data={'k': 'v'}) as w:
        assert (bag / RECORDING_MARKER).exists()
        a = w.add_topic('/tse/a', F64, offered_qos=[qos(QosReliability.RELIABLE,
                                                        QosDurability.VOLATILE)])
        b = w.add_topic('/tse/b', F64)
        for k in range(50):
            w.write(a, 1_000 + 10 * k, f64(k))
        for k in range(7):
            w.write(b, 1_005 + 100 * k, f64(-k))
    assert not (bag / RECORDING_MARKER).exists()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 57
    assert meta['storage_identifier'] == storage
    assert meta['custom_data'] == {'k': 'v'}
    with AnyReader([bag]) as r:
        got = {c.topic: c.msgcount for c in r.connections}
        assert got == {'/tse/a': 50, '/tse/b': 7}
        rows = [(c.topic, t, r.deserialize(d, c.msgtype).data) for c, t, d in r.messages()]
    a_rows = [(t, v) for topic, t, v in rows if topic == '/tse/a']
    assert a_rows == [(1_000 + 10 * k, float(k)) for k in range(50)]
    assert [v for topic, _, v in rows if topic == '/tse/b'] == [-float(k) for k in range(7)]


def test_flush_puts_exactly_the_messages_written_so_far_on_disk(tmp_path):
    w = BagWriter(tmp_path / 'b').open()
    h = w.add_topic('/x', F64)
    for k in range(30):
        w.write(h, k + 1, f64(k))
    assert count_mcap_messages(w.storage_file) == {}        # still in the pending chunk
    w.flush()
    assert count_mcap_messages(w.storage_file) == {'/x': 30}
    for k in range(5):
        w.write(h, 100 + k, f64(k))
    assert count_mcap_messages(w.storage_file) == {'/x': 30}
    w.flush()
    w.flush()                                               # nothing pending: no empty chunk
    assert count_mcap_messages(w.storage_file) == {'/x': 35}
    assert w.close().counts == {'/x': 35}


def test_sqlite_flush_commits(tmp_path):
    w = BagWriter(tmp_path / 'b', storage='sqlite3').open()
    h = w.add_topic('/x', F64)
    for k in range(12):
        w.write(h, k + 1, f64(k))
    w.flush()
    con = sqlite3.connect(w.storage_file)
    assert con.execute('SELECT COUNT(*) FROM messages').fetchone()[0] == 12
    con.close()
    w.close()


def test_writer_refuses_existing_bag_and_double_topic(tmp_path):
    (tmp_path / 'b').mkdir()
    with pytest.raises(BagWriteError, match='exists already'):
        BagWriter(tmp_path / 'b').open()
    w = BagWriter(tmp_path / 'c').open()
    w.add_topic('/x', F64)
    with pytest.raises(BagWriteError, match='added to .* already'):
        w.add_topic('/x', F64)
    w.close()
    with pytest.raises(BagWriteError, match='not open'):
        w.write(0, 1, f64(1.0))
    with pytest.raises(ValueError, match='storage'):
        BagWriter(tmp_path / 'd', storage='rosbag1')


def test_unknown_type_needs_its_definition(tmp_path):
    w = BagWriter(tmp_path / 'b').open()
    with pytest.raises(UnknownMessageType, match='not in the typestore'):
        w.add_topic('/pair', 'tse_test/msg/Pair')
    store = get_typestore(Stores.EMPTY)
    text = 'float64 a\nfloat64 b\n'
    store.register(get_types_from_msg(text, 'tse_test/msg/Pair'))
    h = w.add_topic('/pair', 'tse_test/msg/Pair', msgdef=text,
                    rihs01=store.hash_rihs01('tse_test/msg/Pair'))
    msg = store.types['tse_test/msg/Pair'](a=1.5, b=-2.0)
    w.write(h, 10, bytes(store.serialize_cdr(msg, 'tse_test/msg/Pair')))
    w.close()
    with AnyReader([tmp_path / 'b']) as r:
        (c, t, d), = list(r.messages())
        m = r.deserialize(d, c.msgtype)
    assert (t, m.a, m.b) == (10, 1.5, -2.0)


@pytest.mark.parametrize('name, ok', [('', True), ('run_3.a-b', True), ('a/b', False),
                                      ('..', False), ('.hidden', False), ('x y', False)])
def test_validate_bag_name(name, ok):
    assert (validate_bag_name(name) is None) == ok


def test_default_bag_name_is_timestamped():
    assert default_bag_name(datetime(2024, 3, 5, 7, 8, 9)) == 'tse_20240305_070809'


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_recorder_holds_messages_until_the_clock_starts(tmp_path):
    w = BagWriter(tmp_path / 'b').open()
    rec = BagRecorder(w, flush_period_s=0.5, monotonic=FakeClock())
    a = rec.add_topic('/a', F64)
    b = rec.add_topic('/b', F64)
    rec.record(a, f64(1.0), 0)
    rec.record(a, f64(2.0), 0)         # supersedes 1.0: the state at sim start is 2.0
    rec.record(b, f64(7.0), 0)
    assert rec.held == 2
    rec.record(a, f64(3.0), 5_000)
    assert rec.held == 0
    st = rec.stats()
    assert (st.messages, st.superseded, st.per_topic['/a'].superseded) == (3, 1, 1)
    rec.close()
    with AnyReader([tmp_path / 'b']) as r:
        rows = [(c.topic, t, r.deserialize(d, c.msgtype).data) for c, t, d in r.messages()]
    assert sorted(rows) == [('/a', 5_000, 2.0), ('/a', 5_000, 3.0), ('/b', 5_000, 7.0)]


def test_held_messages_go_at_the_clock_start_when_a_later_stamp_comes_first(tmp_path):
    w = BagWriter(tmp_path / 'b').open()
    rec = BagRecorder(w, monotonic=FakeClock())
    a = rec.add_topic('/a', F64)
    b = rec.add_topic('/b', F64)
    rec.record(a, f64(1.0), 0)                # the state at sim start, held
    rec.clock_seen(0)                         # not started yet: ignored
    rec.clock_seen(100_000_000)               # the clock starts at 0.1 s
    rec.clock_seen(200_000_000)
    rec.record(b, f64(9.0), 200_000_000)      # /b's 0.2 s sample is recorded first
    rec.record(a, f64(2.0), 100_000_000)      # then /a's 0.1 s one
    rec.close()
    with AnyReader([tmp_path / 'b']) as r:
        stamps = [t for c, t, _ in r.messages() if c.topic == '/a']
    assert stamps == [100_000_000, 100_000_000]    # not 0.2 s then 0.1 s


def test_recorder_writes_held_messages_at_zero_when_the_clock_never_started(tmp_path):
    w = BagWriter(tmp_path / 'b').open()
    rec = BagRecorder(w, monotonic=FakeClock())
    a = rec.add_topic('/a', F64)
    rec.record(a, f64(4.0), 0)
    assert rec.close().counts == {'/a': 1}
    with AnyReader([tmp_path / 'b']) as r:
        assert [t for _, t, _ in r.messages()] == [0]


def test_recorder_counts_sequence_gaps_of_single_publishers(tmp_path):
    w = BagWriter(tmp_path / 'b').open()
    rec = BagRecorder(w, monotonic=FakeClock())
    a = rec.add_topic('/a', F64)
    b = rec.add_topic('/b', F64, publishers=2)
    for seq in (1, 2, 5, 6, 9):        # 3, 4, 7, 8 never arrived
        rec.record(a, f64(0.0), 10 + seq, seq)
    for seq in (1, 1, 2, 7, 3):        # two publishers interleave: no gap counting
        rec.record(b, f64(0.0), 20, seq)
    rec.record(a, f64(0.0), 30, 1)     # publisher restarted: not a loss
    st = rec.stats()
    assert (st.per_topic['/a'].lost, st.per_topic['/b'].lost, st.lost) == (4, 0, 4)
    rec.set_publisher_count(b, 1)
    rec.record(b, f64(0.0), 40, 10)
    rec.record(b, f64(0.0), 41, 12)
    assert rec.stats().per_topic['/b'].lost == 1
    rec.close()


def test_recorder_flushes_on_its_period(tmp_path):
    clock = FakeClock()
    w = BagWriter(tmp_path / 'b', fsync=False).open()
    rec = BagRecorder(w, flush_period_s=0.25, monotonic=clock)
    h = rec.add_topic('/a', F64)
    rec.record(h, f64(1.0), 1)
    clock.t = 0.2
    assert not rec.maybe_flush()
    assert rec.flush_due() == pytest.approx(0.05)
    clock.t = 0.26
    assert rec.maybe_flush()
    assert count_mcap_messages(w.storage_file) == {'/a': 1}
    assert rec.stats().flushes == 1
    with pytest.raises(ValueError, match='flush_period_s'):
        rec.flush_period_s = 1.5
    with pytest.raises(ValueError, match='flush_period_s'):
        rec.flush_period_s = 0.0
    rec.close()


@pytest.mark.parametrize('topic, msgtype, expected', [
    ('/tse/die/melt_temperature', F64, True),
    ('/tse/drive/screw_speed/command', F64, True),
    ('/tse/events', 'std_msgs/msg/String', True),
    ('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', True),
    ('/rosout', 'rcl_interfaces/msg/Log', True),
    ('/line2/die/melt_temperature', F64, False),
    ('/clock', CLOCK_TYPE, False),
    ('/tse/clock', CLOCK_TYPE, False),
    ('/tse/_hidden/x', F64, False),
])
def test_default_selection_is_the_namespace_plus_diagnostics(topic, msgtype, expected):
    assert TopicSelection(namespace='/tse').selects(topic, msgtype) is expected


def test_selection_patterns_exclusions_and_clock():
    sel = TopicSelection(('*', '!drive/*'), '/tse')
    assert not sel.selects('/tse/drive/torque')
    assert sel.selects('/tse/die/melt_pressure')
    later = TopicSelection(('!drive/*', '*'), '/tse')    # the last match decides
    assert later.selects('/tse/drive/torque')
    assert TopicSelection(('*',), '/', record_clock=True).selects('/clock', CLOCK_TYPE)
    assert TopicSelection(('/tse/_hidden/x',), '/').selects('/tse/_hidden/x')
    assert TopicSelection(('die/*',), '/tse').absolute('die/*') == '/tse/die/*'
    assert TopicSelection(('x',), '/').absolute('x') == '/x'


@pytest.mark.parametrize('patterns, match', [((), 'at least one'), (('!x',), 'only exclusions'),
                                             (('a b',), 'without spaces'), (('!',), 'non-empty')])
def test_selection_rejects_bad_patterns(patterns, match):
    assert match in TopicSelection.check_patterns(patterns)
    with pytest.raises(ValueError, match=match):
        TopicSelection(patterns)


def test_subscription_qos_matches_every_publisher():
    rel, be = QosReliability.RELIABLE, QosReliability.BEST_EFFORT
    tl, vol = QosDurability.TRANSIENT_LOCAL, QosDurability.VOLATILE
    assert subscription_qos([qos(rel, tl), qos(rel, tl)]) == (rel, tl)
    assert subscription_qos([qos(rel, tl), qos(be, vol)]) == (be, vol)
    assert subscription_qos([qos(rel, vol)]) == (rel, vol)
    assert subscription_qos([]) == (be, vol)


def clock_cdr(sim_ns: int, little_endian: bool = True) -> bytes:
    from rosbags.typesys.stores.ros2_jazzy import builtin_interfaces__msg__Time as Time
    msg = TS.types[CLOCK_TYPE](clock=Time(sec=sim_ns // 10**9, nanosec=sim_ns % 10**9))
    return bytes(TS.serialize_cdr(msg, CLOCK_TYPE, little_endian=little_endian))


@pytest.mark.parametrize('little_endian', [True, False])
def test_decode_clock(little_endian):
    assert decode_clock(clock_cdr(123_456_789_012, little_endian)) == 123_456_789_012
    with pytest.raises(ValueError, match='need 12'):
        decode_clock(b'\x00\x01\x00\x00')


def test_clock_map_gives_the_latest_clock_published_before():
    cmap = SimClockMap(history=3)
    assert (cmap.sim_at(5), cmap.last_source_ns) == (0, -1)
    for src, sim in [(10, 100), (20, 200), (30, 300)]:
        cmap.add(src, sim)
    cmap.add(25, 250)                      # out of order: inserted in place
    assert [cmap.sim_at(w) for w in (9, 10, 19, 24, 25, 29, 31)] == [0, 100, 100, 200, 250,
                                                                     250, 300]
    for k in range(4, 9):                  # the history keeps between 3 and 6 samples
        cmap.add(k * 10, k * 100)
    assert cmap.sim_at(85) == 800 and cmap.last_source_ns == 80
    assert cmap.sim_at(15) == 0            # forgotten
    with pytest.raises(ValueError, match='history'):
        SimClockMap(0)


def test_stamper_waits_for_the_clock_keeps_order_and_times_out(tmp_path):
    w = BagWriter(tmp_path / 'b', fsync=False).open()
    rec = BagRecorder(w, monotonic=FakeClock())
    a, b = rec.add_topic('/a', F64), rec.add_topic('/b', F64)
    st = PublishTimeStamper(rec, max_wait_s=0.1)
    st.submit(a, f64(-1.0), 500, None, now=0.0)       # no clock publisher yet: waits,
    st.clock_idle(0.2)                                  # then goes as sim time 0 (held),
    assert (st.pending, st.uncovered, rec.held) == (0, 0, 1)   # not counted as uncovered
    st.submit(a, f64(0.0), 1_000, None, now=0.0)      # before any clock: waits
    st.clock(2_000, 5 * S_NS)                           # clock 5 s published at w=2000
    assert st.pending == 0 and rec.held == 1            # sim time 0 at w=1000: held
    assert rec.stats().superseded == 1                  # -1.0 replaced by 0.0
    st.submit(a, f64(1.0), 2_500, None, now=0.0)      # not covered: clock seen up to 2000
    st.submit(b, f64(2.0), 2_200, None, now=0.0)      # covered, but waits behind /a
    assert st.pending == 2 and st.next_deadline() == pytest.approx(0.1)
    st.clock_idle(0.05)                                 # not overdue yet
    assert st.pending == 2
    st.clock(3_000, 6 * S_NS)                           # covers 2500: both released
    assert st.pending == 0
    st.submit(a, f64(3.0), 9_000, None, now=0.2)      # the simulator paused
    assert st.release() == 0
    st.clock_idle(0.25)
    assert st.pending == 1                              # 0.1 s not over
    assert st.release() == 0                            # a late recorder: not released
    st.clock_idle(0.31)                                 # overdue and no clock waiting
    assert (st.pending, st.uncovered) == (0, 1)
    st.submit(b, f64(4.0), 9_500, None, now=0.4)
    assert st.release(everything=True) == 1
    st.clock(10_000, 7 * S_NS)
    st.clock(10_500, 7 * S_NS)                          # paused at 7 s: no waiting
    assert st.clock_map.paused
    st.submit(a, f64(5.0), 10_600, None, now=0.5)
    assert st.pending == 0 and st.uncovered == 2
    rec.close()
    with AnyReader([tmp_path / 'b']) as r:
        rows = [(c.topic, t, r.deserialize(d, c.msgtype).data) for c, t, d in r.messages()]
    assert sorted(rows) == sorted([('/a', 5 * S_NS, 0.0), ('/a', 5 * S_NS, 1.0),
                                   ('/b', 5 * S_NS, 2.0), ('/a', 6 * S_NS, 3.0),
                                   ('/b', 6 * S_NS, 4.0), ('/a', 7 * S_NS, 5.0)])
    with pytest.raises(ValueError, match='max_wait_s'):
        PublishTimeStamper(rec, max_wait_s=6.0)
