"""Recovery of interrupted bags: crash images, truncated files, a real kill -9, the CLI."""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from tse_bringup.bag_reader import BagIncompleteError, read_bag_series
from tse_bringup.bag_recover import (DAMAGED_SUFFIX, BagRecoveryError, PartialMcap, bag_status,
                                     recover_bag)
from tse_bringup.bag_writer import RECORDING_MARKER, BagWriter, default_typestore
from tse_bringup.cli_bag import register_bag_info, register_recover

TS = default_typestore()
F64 = 'std_msgs/msg/Float64'
STR = 'std_msgs/msg/String'


def f64(x: float) -> bytes:
    return bytes(TS.serialize_cdr(TS.types[F64](data=x), F64))


def crashed_bag(path, storage='mcap', flushed=40, unflushed=15):
    """A bag as a crash leaves it: ``flushed`` messages per topic flushed, more pending."""
    w = BagWriter(path, storage=storage, custom_data={'tse.stamps': 'test'}).open()
    a = w.add_topic('/tse/a', F64)
    s = w.add_topic('/tse/events', STR)
    for k in range(flushed):
        w.write(a, 1_000_000 + k * 100, f64(k))
        w.write(s, 1_000_050 + k * 100, bytes(TS.serialize_cdr(TS.types[STR](data=f'e{k}'),
                                                               STR)))
    w.flush()
    for k in range(flushed, flushed + unflushed):
        w.write(a, 1_000_000 + k * 100, f64(k))
    w.abort()                       # the pending chunk / transaction never reaches the disk
    return w


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_recover_rebuilds_what_was_flushed(tmp_path, storage):
    bag = tmp_path / 'run'
    w = crashed_bag(bag, storage)
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(BagIncompleteError, match='tse recover'):
        read_bag_series(bag)
    assert bag_status(bag).state == 'interrupted'
    report = recover_bag(bag)
    assert report.counts == {'/tse/a': 40, '/tse/events': 40}
    assert bag_status(bag).state == 'complete'
    assert not (bag / RECORDING_MARKER).exists()
    assert (bag / (w.storage_file.name + DAMAGED_SUFFIX)).exists()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['message_count'] == 80
    assert meta['storage_identifier'] == storage
    assert meta['custom_data']['tse.stamps'] == 'test'
    assert meta['starting_time']['nanoseconds_since_epoch'] == 1_000_000
    t, v = read_bag_series(bag)['/tse/a']
    np.testing.assert_array_equal(v, np.arange(40.0))
    np.testing.assert_array_equal(t, 1_000_000 + 100 * np.arange(40))
    with AnyReader([bag]) as r:
        texts = [r.deserialize(d, c.msgtype).data for c, _, d in r.messages()
                 if c.topic == '/tse/events']
    assert texts == [f'e{k}' for k in range(40)]


def test_recover_stops_at_a_truncated_chunk(tmp_path):
    bag = tmp_path / 'run'
    w = BagWriter(bag, fsync=False).open()
    h = w.add_topic('/x', F64)
    for chunk in range(3):
        for k in range(10):
            w.write(h, 1 + chunk * 10 + k, f64(chunk * 10 + k))
        w.flush()
    w.abort()
    size = w.storage_file.stat().st_size
    with open(w.storage_file, 'r+b') as fh:     # the last chunk only half on disk
        fh.truncate(size - 200)
    report = recover_bag(bag, keep_damaged=False)
    assert report.counts == {'/x': 20}
    assert report.discarded_bytes > 0
    assert 'truncated record' in report.problems[0]
    assert report.damaged_files == []
    assert not list(bag.glob('*' + DAMAGED_SUFFIX))
    np.testing.assert_array_equal(read_bag_series(bag)['/x'][1], np.arange(20.0))


def test_recover_keeps_custom_types_readable(tmp_path):
    bag = tmp_path / 'run'
    store = get_typestore(Stores.EMPTY)
    text = 'float64 a\nstring note\n'
    store.register(get_types_from_msg(text, 'tse_test/msg/Note'))
    w = BagWriter(bag).open()
    h = w.add_topic('/note', 'tse_test/msg/Note', msgdef=text,
                    rihs01=store.hash_rihs01('tse_test/msg/Note'))
    w.write(h, 5, bytes(store.serialize_cdr(store.types['tse_test/msg/Note'](a=2.5, note='hi'),
                                            'tse_test/msg/Note')))
    w.flush()
    w.abort()
    recover_bag(bag)
    with AnyReader([bag]) as r:
        (c, t, d), = list(r.messages())
        m = r.deserialize(d, c.msgtype)
    assert (c.msgtype, t, m.a, m.note) == ('tse_test/msg/Note', 5, 2.5, 'hi')


def test_recover_refuses_complete_bags_and_live_recorders(tmp_path):
    bag = tmp_path / 'done'
    with BagWriter(bag) as w:
        w.write(w.add_topic('/x', F64), 1, f64(1.0))
    with pytest.raises(BagRecoveryError, match='complete'):
        recover_bag(bag)
    assert recover_bag(bag, force=True).counts == {'/x': 1}

    live = tmp_path / 'live'
    crashed_bag(live)
    sleeper = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])
    try:
        marker = json.loads((live / RECORDING_MARKER).read_text())
        marker['pid'] = sleeper.pid
        (live / RECORDING_MARKER).write_text(json.dumps(marker))
        with pytest.raises(BagRecoveryError, match=f'pid {sleeper.pid}'):
            recover_bag(live)
    finally:
        sleeper.kill()
        sleeper.wait()
    assert recover_bag(live).message_count == 80     # dead now: recoverable
    with pytest.raises(BagRecoveryError, match='not a bag directory'):
        recover_bag(tmp_path / 'nothing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagRecoveryError, match='no .mcap or .db3'):
        recover_bag(tmp_path / 'empty')


def test_partial_mcap_reports_complete_files_and_foreign_ones(tmp_path):
    bag = tmp_path / 'b'
    with BagWriter(bag) as w:
        w.write(w.add_topic('/x', F64), 1, f64(1.0))
    reader = PartialMcap(w.storage_file)
    kinds = [k for k, _ in reader.records()]
    assert kinds.count('message') == 1 and 'channel' in kinds and 'schema' in kinds
    assert reader.complete and reader.valid_end < reader.size   # summary + footer follow
    other = tmp_path / 'x.mcap'
    other.write_bytes(b'not an mcap file at all')
    bad = PartialMcap(other)
    assert list(bad.records()) == []
    assert 'bad magic' in bad.problem


_CHILD = textwrap.dedent('''
    import sys, time
    from tse_bringup.bag_writer import BagWriter, BagRecorder, default_typestore
    ts = default_typestore()
    F64 = 'std_msgs/msg/Float64'
    w = BagWriter(sys.argv[1], storage=sys.argv[2]).open()
    rec = BagRecorder(w, flush_period_s=0.1)
    a, b = rec.add_topic('/a', F64), rec.add_topic('/b', F64)
    k = 0
    while True:
        for h in (a, b):
            rec.record(h, bytes(ts.serialize_cdr(ts.types[F64](data=float(k)), F64)),
                       time.time_ns())
        k += 1
        if rec.maybe_flush():
            print('flushed', k, flush=True)
        time.sleep(0.0005)
''')


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_kill9_of_a_writing_process_loses_only_the_last_flush_period(tmp_path, storage):
    bag = tmp_path / 'killed'
    child = subprocess.Popen([sys.executable, '-c', _CHILD, str(bag), storage],
                             stdout=subprocess.PIPE, text=True)
    try:
        flushed = []
        for line in child.stdout:
            flushed.append(int(line.split()[1]))
            if len(flushed) >= 4:
                break
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    report = recover_bag(bag)
    series = read_bag_series(bag)
    for topic in ('/a', '/b'):
        t, v = series[topic]
        n = len(v)
        np.testing.assert_array_equal(v, np.arange(n, dtype=float))   # a prefix, no holes
        assert n >= flushed[-1]              # everything reported flushed survived
        assert np.all(np.diff(t) >= 0)
    assert report.message_count == 2 * len(series['/a'][1])


def _cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(required=True)
    register_recover(sub)
    register_bag_info(sub)
    args = parser.parse_args(argv)
    return args.func(args)


def test_cli_recover_and_bag_info(tmp_path, capsys):
    bag = tmp_path / 'run'
    crashed_bag(bag)
    assert _cli('bag-info', str(bag)) == 1
    out = capsys.readouterr().out
    assert 'tse recover' in out and 'on disk: /tse/a: 40' in out
    assert _cli('recover', str(bag)) == 0
    assert 'recovered' in capsys.readouterr().out
    assert _cli('recover', str(bag)) == 0
    assert 'nothing to recover' in capsys.readouterr().out
    assert _cli('bag-info', str(bag), '--json') == 0
    info = yaml.safe_load(capsys.readouterr().out)
    assert info['message_count'] == 80
    assert {t['name']: t['count'] for t in info['topics']} == {'/tse/a': 40, '/tse/events': 40}
    assert _cli('recover', str(tmp_path / 'missing')) == 1
    assert 'not a bag directory' in capsys.readouterr().err
