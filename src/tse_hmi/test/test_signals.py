"""Signal catalogue, quality and the trend frame buffer."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tse_hmi.signals import CATALOGUE, FrameBuffer, LatestTable, Quality, catalogue_topics, quality


def test_catalogue_has_every_line_signal_with_units():
    topics = catalogue_topics()
    assert len(topics) == len(set(topics)) == 42
    by = {s.topic: s for s in CATALOGUE}
    assert by['die/melt_temperature'].unit == 'degC'
    assert by['die/melt_pressure'].unit == 'psi'
    assert by['drive/torque'].unit == 'N·m'
    assert by['feeder/feed_rate/filtered'].unit == 'kg/h'
    for t in ('drive/screw_speed/command', 'feeder/feed_rate/command',
              'drive/screw_speed/setpoint', 'feeder/feed_rate/setpoint',
              'barrel/zone1/temperature', 'barrel/zone5/temperature/filtered'):
        assert t in by


def test_catalogue_has_the_quality_signals_with_their_ranges():
    from tse_bringup import lab_result as lr
    by = {s.topic: s for s in CATALOGUE}
    for topic in (lr.MELT_INDEX_TOPIC, lr.LAB_MELT_INDEX_TOPIC, lr.TRUE_MELT_INDEX_TOPIC,
                  'quality/melt_index/setpoint', 'quality/melt_index/reference'):
        assert (by[topic].unit, by[topic].lo, by[topic].hi) == ('g/10 min', 0.1, 20.0), topic
    for topic in (lr.VISCOSITY_TOPIC, lr.TRUE_VISCOSITY_TOPIC):
        assert (by[topic].unit, by[topic].lo, by[topic].hi) == ('Pa·s', 100.0, 10000.0)
    for topic in (lr.BLEND_TOPIC, lr.BLEND_COMMAND_TOPIC, 'quality/grade_change/progress'):
        assert (by[topic].lo, by[topic].hi) == (0.0, 1.0)
    assert by[lr.BLEND_COMMAND_TOPIC].group == 'command'
    assert by[lr.MELT_INDEX_STD_TOPIC].unit == 'g/10 min'
    assert quality(8.0, 0.1, 2.0, by[lr.MELT_INDEX_TOPIC].lo, by[lr.MELT_INDEX_TOPIC].hi) \
        == Quality.FRESH
    assert quality(25.0, 0.1, 2.0, by[lr.MELT_INDEX_TOPIC].lo, by[lr.MELT_INDEX_TOPIC].hi) \
        == Quality.RANGE


@pytest.mark.parametrize('value, age, expected', [
    (None, None, Quality.MISSING), (211.0, 0.1, Quality.FRESH), (211.0, 2.5, Quality.STALE),
    (math.nan, 0.1, Quality.NAN), (math.nan, 9.0, Quality.STALE), (99.0, 0.1, Quality.RANGE),
    (351.0, 0.1, Quality.RANGE), (350.0, 0.1, Quality.FRESH), (math.inf, 0.1, Quality.NAN),
])
def test_quality(value, age, expected):
    assert quality(value, age, 2.0, 100.0, 350.0) == expected


def test_latest_table():
    t = LatestTable(['a', 'b'])
    assert t.get('a') == (None, None, 0)
    assert t.newest_age(5.0) == math.inf
    t.put('a', 1.5, 10.0)
    t.put('a', 2.5, 11.0)
    assert t.get('a') == (2.5, 11.0, 2)
    assert t.fresh_value('a', 12.0, 2.0) == 2.5
    assert math.isnan(t.fresh_value('a', 14.0, 2.0))
    assert t.newest_age(12.0) == pytest.approx(1.0)
    with pytest.raises(KeyError, match='unknown topic'):
        t.put('c', 1.0, 1.0)


def test_frame_buffer_window_wraps_and_decimates():
    fb = FrameBuffer(['x', 'y'], capacity=100)
    for i in range(250):
        fb.append(i * 0.1, {'x': float(i), 'y': None if i % 2 else 2.0 * i})
    assert len(fb) == 100
    t, d = fb.window(5.0)
    np.testing.assert_allclose(t, np.arange(199, 250) * 0.1)
    np.testing.assert_allclose(d['x'], np.arange(199, 250))
    assert np.isnan(d['y'][0]) and d['y'][1] == 400.0
    t, d = fb.window(1000.0)
    assert t.size == 100 and t[0] == pytest.approx(15.0)
    t, _ = fb.window(1000.0, period_s=1.0)
    assert np.all(np.diff(t) >= 1.0 - 1e-9) and t.size == 10
    t, _ = fb.window(1000.0, max_points=7)
    assert t.size <= 7 and t[-1] == pytest.approx(24.9)


def test_frame_buffer_window_between_is_a_zoomed_range_inside_the_span():
    fb = FrameBuffer(['x'], capacity=100)
    for i in range(100):
        fb.append(i * 0.1, {'x': float(i)})
    t, d = fb.window(5.0, between=(3.0, 7.0))        # the span keeps 4.9 .. 9.9
    np.testing.assert_allclose(t, np.arange(49, 71) * 0.1)
    np.testing.assert_allclose(d['x'], np.arange(49, 71))
    assert fb.to_csv(100.0, between=(2.05, 2.25)) == 'time_s,x\n2.100,21\n2.200,22\n'
    assert fb.window(100.0, between=(20.0, 30.0))[0].size == 0
    for bad in ((2.0, 1.0), (1.0, 1.0), (math.nan, 2.0), (0.0, math.inf)):
        with pytest.raises(ValueError, match='t0 < t1'):
            fb.window(10.0, between=bad)


def test_frame_buffer_csv_and_errors():
    fb = FrameBuffer(['x', 'y'], capacity=10)
    fb.append(1.0, {'x': 1.25})
    fb.append(2.0, {'x': math.nan, 'y': 3.0, 'unknown': 7.0})
    assert fb.to_csv(10.0) == 'time_s,x,y\n1.000,1.25,\n2.000,,3\n'
    with pytest.raises(ValueError, match='span_s'):
        fb.window(0.0)
    with pytest.raises(KeyError, match='unknown column'):
        fb.window(1.0, columns=['z'])
    with pytest.raises(ValueError, match='unique'):
        FrameBuffer(['a', 'a'], 10)
    assert FrameBuffer(['a'], 5).window(1.0)[0].size == 0
