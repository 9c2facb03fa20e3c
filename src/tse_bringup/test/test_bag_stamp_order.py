"""Stamps going backwards in a bag (two episodes interleaved): the reading tools say so.

A restarted simulator starts sim time at 0 again; ``rosbags`` hands the messages back sorted
by stamp, so the two episodes interleave silently. :func:`stamp_reversals` reads the stamps in
write order; ``tse export`` and ``tse bag-info`` warn.
"""
from __future__ import annotations

import argparse
import io
import json
import struct

import pytest

from tse_bringup.bag_export import export_csv
from tse_bringup.bag_reader import BagReadError, stamp_reversals
from tse_bringup.bag_writer import BagWriter
from tse_bringup.cli_bag import register_bag_info, register_export

S = 1_000_000_000


def f64(v: float) -> bytes:
    return b'\x00\x01\x00\x00' + struct.pack('<d', v)


def two_episodes(path, storage='mcap', back_s=20.0):
    """/tse/x from 0.1 to 30 s, then again from 30 - back_s; /tse/y always increasing."""
    w = BagWriter(path, storage=storage, fsync=False).open()
    x, y = w.add_topic('/tse/x', 'std_msgs/msg/Float64'), w.add_topic('/tse/y',
                                                                        'std_msgs/msg/Float64')
    for k in range(1, 301):
        w.write(x, k * S // 10, f64(k))
        w.write(y, k * S // 10, f64(k))
    for k in range(1, 51):
        w.write(x, round((30.0 - back_s) * S) + k * S // 10, f64(-k))
        w.write(y, 30 * S + k * S // 10, f64(k))
    w.close()
    return path


def cli(*argv: str) -> int:
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(required=True)
    register_bag_info(sub)
    register_export(sub)
    args = parser.parse_args(argv)
    return args.func(args)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_reversal_is_found_in_write_order(tmp_path, storage):
    rev = stamp_reversals(two_episodes(tmp_path / 'b', storage))
    assert set(rev) == {'/tse/x'}
    r = rev['/tse/x']
    assert (r.count, r.first_index, r.first_from_ns) == (1, 300, 30 * S)
    assert r.largest_back_s == pytest.approx(19.9)
    assert stamp_reversals(tmp_path / 'b', ['x']) == {'x': r}          # resolved names


def test_small_steps_back_are_within_the_tolerance(tmp_path):
    two_episodes(tmp_path / 'b', back_s=0.5)
    assert stamp_reversals(tmp_path / 'b') == {}                     # default 1 s
    assert stamp_reversals(tmp_path / 'b', tolerance_s=0.0)['/tse/x'].count == 1
    with pytest.raises(BagReadError, match='not a bag directory'):
        stamp_reversals(tmp_path / 'nothing')


def test_export_and_bag_info_warn(tmp_path, capsys):
    bag = two_episodes(tmp_path / 'b')
    report = export_csv(bag, io.StringIO())
    assert len(report.warnings) == 1 and '/tse/x: stamps go back 1 time(s)' in \
        report.warnings[0] and 'restarted simulator clock' in report.describe()
    assert cli('export', str(bag), '-o', str(tmp_path / 'o.csv')) == 0
    assert 'warning: /tse/x: stamps go back' in capsys.readouterr().err
    assert cli('bag-info', str(bag), '--json') == 0
    out = capsys.readouterr()
    assert json.loads(out.out)['stamps_go_back']['/tse/x']['count'] == 1
    assert 'warning: /tse/x' in out.err and '/tse/y' not in out.err
    # an export of the topic that does not go back says nothing
    assert export_csv(bag, io.StringIO(), topics=['/tse/y']).warnings == []
