"""Time base, zero-order hold and the CSV export (library and ``tse export``)."""
from __future__ import annotations

import argparse
import csv
import io

import numpy as np
import pytest

from tse_bringup.bag_export import ExportError, align_series, export_csv, time_base, zoh_align
from tse_bringup.bag_reader import BagReadError
from tse_bringup.bag_writer import BagWriter, default_typestore
from tse_bringup.cli_bag import register_export

TS = default_typestore()
F64 = 'std_msgs/msg/Float64'
STR = 'std_msgs/msg/String'
S = 1_000_000_000


def ser(msgtype: str, **fields) -> bytes:
    return bytes(TS.serialize_cdr(TS.types[msgtype](**fields), msgtype))


def test_time_base_ticks():
    np.testing.assert_array_equal(time_base(5, 5 + S, 10.0), 5 + np.arange(11) * S // 10)
    np.testing.assert_array_equal(time_base(0, S - 1, 10.0), np.arange(10) * S // 10)
    assert time_base(7, 7, 10.0).tolist() == [7]
    for rate in (0.0, -1.0, float('nan'), float('inf')):
        with pytest.raises(ExportError, match='rate_hz'):
            time_base(0, S, rate)
    with pytest.raises(ExportError, match='before start'):
        time_base(S, 0, 10.0)
    with pytest.raises(ExportError, match='exceed'):        # sim time 0 .. an epoch stamp
        time_base(0, 1_700_000_000 * S, 10.0)


def test_zoh_holds_the_last_sample_and_is_nan_before_the_first():
    t = np.array([50, 250, 250, 600])
    v = np.array([1.0, 2.0, 3.0, 4.0])
    ticks = np.arange(0, 800, 100)
    expected = [np.nan, 1.0, 1.0, 3.0, 3.0, 3.0, 4.0, 4.0]
    np.testing.assert_array_equal(zoh_align(t, v, ticks), expected)
    np.testing.assert_array_equal(zoh_align(np.array([], dtype=int), np.array([]), ticks),
                                  np.full(8, np.nan))
    with pytest.raises(ExportError, match='non-decreasing'):
        zoh_align(np.array([2, 1]), np.array([0.0, 1.0]), ticks)
    with pytest.raises(ExportError, match='equal 1-D'):
        zoh_align(np.array([1, 2]), np.array([0.0]), ticks)


def test_align_series_uses_the_earliest_sample_as_origin():
    series = {'a': (np.array([3 * S, 4 * S]), np.array([1.0, 2.0])),
              'b': (np.array([2 * S + S // 2]), np.array([9.0]))}
    ticks, table = align_series(series, 2.0)
    np.testing.assert_array_equal(ticks, [2.5 * S, 3 * S, 3.5 * S, 4 * S])
    np.testing.assert_array_equal(table[:, 0], [np.nan, 1.0, 1.0, 2.0])
    np.testing.assert_array_equal(table[:, 1], [9.0, 9.0, 9.0, 9.0])
    with pytest.raises(ExportError, match='no samples'):
        align_series({'a': (np.array([], dtype=int), np.array([]))}, 1.0)


def make_bag(path):
    """T_m at 10 Hz from t=100 s with value = 200 + t; F at 1 Hz from t=100.45 s; events."""
    with BagWriter(path) as w:
        tm = w.add_topic('/tse/die/melt_temperature', F64)
        f = w.add_topic('/tse/feeder/feed_rate', F64)
        ev = w.add_topic('/tse/events', STR)
        w.add_topic('/tse/unused', F64)
        for k in range(51):                      # 100.0 .. 105.0 s
            w.write(tm, 100 * S + k * S // 10, ser(F64, data=200.0 + k / 10))
        for k in range(5):                       # 100.45 .. 104.45 s
            w.write(f, 100 * S + 450_000_000 + k * S, ser(F64, data=6.0 + k))
        w.write(ev, 101 * S, ser(STR, data='{"kind": "step"}'))


def read_csv(text: str):
    rows = list(csv.reader(io.StringIO(text)))
    return rows[0], np.array([[float(x) for x in r] for r in rows[1:]])


def test_export_csv_on_a_common_time_base(tmp_path):
    make_bag(tmp_path / 'b')
    buf = io.StringIO()
    report = export_csv(tmp_path / 'b', buf, rate_hz=4.0)
    header, data = read_csv(buf.getvalue())
    assert header == ['time_s', 'stamp_ns', '/tse/die/melt_temperature', '/tse/feeder/feed_rate']
    assert report.skipped == {'/tse/events': 'type std_msgs/msg/String is not '
                              'std_msgs/msg/Float64', '/tse/unused': 'no messages'}
    assert report.rows == 21 == len(data)                    # 0 .. 5 s every 0.25 s
    t = np.arange(21) * 0.25
    np.testing.assert_allclose(data[:, 0], t)
    np.testing.assert_array_equal(data[:, 1], 100 * S + np.arange(21) * S // 4)
    # T_m sampled every 0.1 s: the hold gives the sample at floor(10 t) / 10
    np.testing.assert_allclose(data[:, 2], 200.0 + np.floor(10 * t + 1e-9) / 10)
    # F: NaN before 0.45 s, then 6 + floor(t - 0.45)
    assert np.isnan(data[:2, 3]).all()
    np.testing.assert_allclose(data[2:, 3], 6.0 + np.minimum(np.floor(t[2:] - 0.45), 4))


def test_export_window_topics_and_na_rep(tmp_path):
    make_bag(tmp_path / 'b')
    out = tmp_path / 'x.csv'
    report = export_csv(tmp_path / 'b', out, rate_hz=10.0, topics=['feeder/feed_rate'],
                        start_s=1.0, end_s=2.0, na_rep='')
    header, data = read_csv(out.read_text())
    assert header == ['time_s', 'stamp_ns', 'feeder/feed_rate']
    assert report.rows == 11
    np.testing.assert_array_equal(data[:, 1], 100 * S + 450_000_000 + S + np.arange(11) * S
                                  // 10)
    np.testing.assert_array_equal(data[:, 2], [7.0] * 10 + [8.0])
    with pytest.raises(BagReadError, match='not in the bag'):
        export_csv(tmp_path / 'b', io.StringIO(), topics=['nope'])


def test_tse_export_command(tmp_path, capsys):
    make_bag(tmp_path / 'b')
    parser = argparse.ArgumentParser()
    register_export(parser.add_subparsers(required=True))
    out = tmp_path / 'run.csv'
    args = parser.parse_args(['export', str(tmp_path / 'b'), '-o', str(out), '--rate', '10'])
    assert args.func(args) == 0
    assert 'wrote 51 rows x 2 topics' in capsys.readouterr().err
    header, data = read_csv(out.read_text())
    assert data.shape == (51, 4)
    args = parser.parse_args(['export', str(tmp_path / 'b'), '--rate', '0'])
    assert args.func(args) == 2
    assert 'rate_hz=0.0' in capsys.readouterr().err
