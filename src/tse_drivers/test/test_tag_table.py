"""Tag table parsing and validation, node ids, scaling and the value screen."""
from __future__ import annotations

import copy
import math

import pytest
import yaml

from tse_drivers.interface import MEASUREMENT_TOPICS, DriverConfigError
from tse_drivers.sample_screen import ScreenSettings, screen_value, status_severity
from tse_drivers.scaling import LinearScale, Reject, ValidRange, check_value
from tse_drivers.tag_table import OpcNodeId, load_tag_table, parse_tag_table


@pytest.fixture(scope='module')
def raw_table():
    table = load_tag_table()
    return yaml.safe_load(table.source.read_text())


def test_packaged_table_covers_every_plc_topic():
    t = load_tag_table()
    plc_topics = [x for x in MEASUREMENT_TOPICS if x != 'feeder/feed_rate']
    assert list(t.topics) == plc_topics
    assert [c.topic for c in t.commands] == ['drive/screw_speed/command']
    assert t.namespace_uri == 'urn:tse:zsk25:plc'
    torque = t.tag('drive/torque')
    assert torque.node_id == OpcNodeId(2, 2002) and torque.node_id.is_numeric
    assert torque.data_type == 'Int16'
    assert t.tag('barrel/zone3/temperature').scale == LinearScale(0.1, 0.0)


@pytest.mark.parametrize('text, ns, ident', [
    ('ns=2;s=ZSK25.Die.MeltTemperature', 2, 'ZSK25.Die.MeltTemperature'),
    ('ns=3;i=2001', 3, 2001),
    ('i=85', 0, 85),
    ('s=A;B', 0, 'A;B'),
])
def test_node_id_forms(text, ns, ident):
    n = OpcNodeId.parse(text)
    assert (n.namespace, n.identifier) == (ns, ident)
    assert OpcNodeId.parse(str(n)) == n


@pytest.mark.parametrize('text, match', [
    ('ns=2;g=09087e75-8e5e-499b-954f-f2a9603db28a', 'not of the form'),
    ('ns=2;i=12x', 'numeric identifier expected'),
    ('ns=70000;i=1', 'namespace index 70000'),
    ('ns=1;i=4294967296', 'outside 0..2\\^32-1'),
    ('Die.MeltTemperature', 'not of the form'),
])
def test_bad_node_ids_are_refused(text, match):
    with pytest.raises(DriverConfigError, match=match):
        OpcNodeId.parse(text)


def _mutate(raw, path, value):
    data = copy.deepcopy(raw)
    node = data
    for key in path[:-1]:
        node = node[key]
    if value is KeyError:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return data


@pytest.mark.parametrize('path, value, match', [
    (('tags', 0, 'topic'), 'die/melt_temp', "not in the interface table"),
    (('tags', 0, 'colour'), 'red', "unknown key"),
    (('tags', 1, 'node_id'), 'ns=2;s=ZSK25.Die.MeltTemperature', 'duplicate node id'),
    (('tags', 2, 'topic'), 'die/melt_temperature', 'duplicate topic'),
    (('tags', 0, 'unit'), 'K', "unit 'K' but topic die/melt_temperature is in 'degC'"),
    (('tags', 0, 'range'), [300.0, 200.0], 'range low 300.0 is above high 200.0'),
    (('tags', 0, 'data_type'), 'Int8', "data_type 'Int8' not one of"),
    (('tags', 7, 'scale'), 0.001, 'outside Int16'),
    (('tags', 0, 'scale'), 0.0, 'scale must be finite and non-zero'),
    (('tags', 0, 'range'), KeyError, "missing key"),
    (('commands', 0, 'measured_topic'), 'feeder/feed_rate', 'not a topic of the tags'),
    (('commands', 0, 'guard', 'low'), 300.0, 'guard.low 300.0 must be below'),
    (('commands', 0, 'topic'), 'drive/screw_speed', 'not in the interface table'),
    (('schema',), 'tse-plc-tags/0', 'schema must be'),
    (('commands', 0, 'setpoint_topic'), '/tse/drive/sp', 'not a relative topic name'),
    (('commands', 0, 'setpoint_topic'), 'drive//sp', 'not a relative topic name'),
    (('commands', 0, 'setpoint_topic'), 'drive/screw_speed', 'duplicate topic'),
])
def test_bad_tables_are_refused_naming_the_entry(raw_table, path, value, match):
    with pytest.raises(DriverConfigError, match=match):
        parse_tag_table(_mutate(raw_table, path, value))


def test_set_point_read_back_topic_defaults_to_the_contract_and_is_configurable(raw_table):
    assert load_tag_table().commands[0].setpoint_topic == 'drive/screw_speed/setpoint'
    implicit = parse_tag_table(_mutate(raw_table, ('commands', 0, 'setpoint_topic'), KeyError))
    assert implicit.commands[0].setpoint_topic == 'drive/screw_speed/setpoint'
    other = parse_tag_table(_mutate(raw_table, ('commands', 0, 'setpoint_topic'),
                                    'drive/screw_speed/active_setpoint'))
    assert other.commands[0].setpoint_topic == 'drive/screw_speed/active_setpoint'


def test_raw_values_are_scaled_and_rounded_into_the_data_type():
    t = load_tag_table()
    zone = t.tag('barrel/zone1/temperature')
    assert zone.raw_for(210.04) == 2100 and isinstance(zone.raw_for(210.04), int)
    assert zone.raw_for(1e6) == 2 ** 15 - 1            # saturates at the Int16 limit
    assert zone.scale.to_engineering(2100) == pytest.approx(210.0)
    assert t.tag('die/melt_temperature').raw_for(211.123) == 211.123


def test_linear_scale_round_trip():
    s = LinearScale(0.164, -3.0)
    assert s.to_engineering(s.to_raw(65.5)) == pytest.approx(65.5)
    assert s.to_engineering(1000) == pytest.approx(161.0)


@pytest.mark.parametrize('value, reason', [
    (math.nan, Reject.NAN), (math.inf, Reject.INFINITE), (-math.inf, Reject.INFINITE),
    (True, Reject.NOT_A_NUMBER), ('211', Reject.NOT_A_NUMBER), (None, Reject.NOT_A_NUMBER),
    (401.0, Reject.OUT_OF_RANGE), (-0.5, Reject.OUT_OF_RANGE),
])
def test_check_value_rejects_with_a_reason(value, reason):
    assert check_value(value, ValidRange(0.0, 400.0)) == (None, reason)


def test_check_value_accepts_bounds_and_ints():
    assert check_value(400, ValidRange(0.0, 400.0)) == (400.0, None)
    assert check_value(0.0, ValidRange(0.0, 400.0)) == (0.0, None)


@pytest.mark.parametrize('code, severity', [
    (0, 'good'), (0x00A00000, 'good'), (0x40900000, 'uncertain'), (0x808C0000, 'bad'),
    (0x80310000, 'bad'), (0xC0000000, 'bad'),
])
def test_status_severity(code, severity):
    assert status_severity(code) == severity


SCREEN = ScreenSettings(max_clock_skew_s=1.0, max_age_s=2.0)
ZONE = (LinearScale(0.1), ValidRange(0.0, 400.0))


@pytest.mark.parametrize('raw, code, src, last, reason', [
    (2100, 0x808C0000, 100.0, None, Reject.BAD_STATUS),
    (2100, 0x40900000, 100.0, None, Reject.UNCERTAIN_STATUS),
    (2100, 0, None, None, Reject.NO_TIMESTAMP),
    (2100, 0, 101.5, None, Reject.FUTURE_TIMESTAMP),
    (2100, 0, 97.5, None, Reject.OLD_TIMESTAMP),
    (2100, 0, 99.9, 99.9, Reject.REPEATED_TIMESTAMP),
    (2100, 0, 99.8, 99.9, Reject.REPEATED_TIMESTAMP),
    (math.nan, 0, 100.0, None, Reject.NAN),
    (5000, 0, 100.0, None, Reject.OUT_OF_RANGE),
    (None, 0, 100.0, None, Reject.NOT_A_NUMBER),
])
def test_screen_drops_with_the_reason(raw, code, src, last, reason):
    assert screen_value(raw, code, src, 100.0, last, *ZONE, SCREEN) == (None, None, reason)


def test_screen_accepts_scales_and_returns_the_source_time():
    v, t, reason = screen_value(2105, 0, 99.95, 100.0, 99.85, *ZONE, SCREEN)
    assert reason is None and v == pytest.approx(210.5) and t == 99.95


def test_screen_options():
    lax = ScreenSettings(require_source_timestamp=False, accept_uncertain=True)
    v, t, reason = screen_value(2100, 0x40900000, None, 100.0, None, *ZONE, lax)
    assert reason is None and v == pytest.approx(210.0) and t == 100.0
    with pytest.raises(DriverConfigError, match='max_age_s'):
        ScreenSettings(max_age_s=0.0)
