"""Operator-action validation."""
from __future__ import annotations

import json
import math

import pytest

from tse_hmi.validation import (MAX_BODY, ActionError, check_line_fresh, check_manual,
                                parse_action)

LINES = {'/tse', '/line2/tse'}
CTRL = {'/tse': ['mpc', 'quality_controller'], '/line2/tse': ['npi_controller']}


def parse(obj):
    return parse_action(json.dumps(obj) if not isinstance(obj, (str, bytes)) else obj,
                        LINES, CTRL)


def test_good_actions():
    a = parse({'action': 'setpoint', 'line': '/tse', 'controller': 'mpc',
               'name': 'setpoint.melt_temperature', 'value': 212})
    assert (a.action, a.value, a.target()) == ('setpoint', 212.0, 'mpc/setpoint.melt_temperature')
    assert isinstance(a.value, float)
    assert parse({'action': 'mode', 'line': '/line2/tse', 'controller': 'npi_controller',
                  'auto': True}).value is True
    assert parse({'action': 'manual', 'line': '/tse', 'topic': 'feeder/feed_rate/command',
                  'value': 6.5}).name == 'feeder/feed_rate/command'
    assert parse({'action': 'ack', 'key': '/tse/mpc'}).name == '/tse/mpc'
    assert parse({'action': 'record', 'line': '/tse', 'start': False}).value is False
    assert parse({'action': 'tune', 'line': '/tse', 'controller': 'mpc',
                  'name': 'weights.melt_temperature', 'value': 2}).value == 2.0


@pytest.mark.parametrize('body, status, match', [
    ('{"action": ', 400, 'malformed JSON'),
    (b'\xff\xfe', 400, 'malformed JSON'),
    ('"mode"', 400, 'JSON object'),
    ('{"action": "setpoint", "line": "/tse", "controller": "mpc", "name": '
     '"setpoint.melt_temperature", "value": NaN}', 400, 'NaN'),
    ('{"action": "setpoint", "line": "/tse", "controller": "mpc", "name": '
     '"setpoint.melt_temperature", "value": Infinity}', 400, 'NaN'),
    ('{"action": "setpoint", "line": "/tse", "controller": "mpc", "name": '
     '"setpoint.melt_temperature", "value": 1e400}', 400, 'finite'),
    ('{"action": "setpoint", "line": "/tse", "controller": "mpc", "name": '
     '"setpoint.melt_temperature", "value": 2e6}', 400, 'sane range'),
    ('{"action": "setpoint", "line": "/tse", "controller": "mpc", "name": '
     '"setpoint.melt_temperature", "value": true}', 400, 'must be a number'),
    ('{"action": "setpoint", "line": "/tse", "controller": "mpc", "name": "x", "value": 1}',
     404, 'unknown parameter'),
    ('{"action": "tune", "line": "/tse", "controller": "mpc", "name": "model_file", '
     '"value": 1}', 404, 'unknown parameter'),
    ('{"action": "manual", "line": "/tse", "topic": "drive/torque", "value": 1}', 404,
     'unknown topic'),
    ('{"action": "manual", "line": "/x", "topic": "drive/torque", "value": 1}', 404,
     'unknown line'),
    ('{"action": "mode", "line": "/tse", "controller": "pi_controller", "auto": true}', 404,
     'not running'),
    ('{"action": "mode", "line": "/tse", "controller": "rogue", "auto": true}', 404,
     'unknown controller'),
    ('{"action": "mode", "line": "/tse", "controller": "mpc", "auto": 1}', 400, 'true or'),
    ('{"action": "mode", "line": "/tse", "controller": "mpc"}', 400, 'missing field'),
    ('{"action": "mode", "line": "/tse", "controller": "mpc", "auto": true, "p": 1}', 400,
     'unknown field'),
    ('{"action": "rm -rf"}', 400, 'unknown action'),
    ('{"action": "ack", "key": ""}', 400, 'alarm key'),
])
def test_bad_actions(body, status, match):
    with pytest.raises(ActionError, match=match) as info:
        parse(body)
    assert info.value.status == status


def test_oversized_body():
    with pytest.raises(ActionError, match='too large') as info:
        parse('{"action": "ack", "key": "' + 'x' * MAX_BODY + '"}')
    assert info.value.status == 413


def test_line_freshness():
    assert check_line_fresh(0.5, 2.0, '/tse') is None
    assert 'stale' in check_line_fresh(3.0, 2.0, '/tse')
    assert 'never' in check_line_fresh(math.inf, 2.0, '/tse')


def test_manual_checks():
    b = {'screw_speed.min_rpm': 110.0, 'screw_speed.max_rpm': 170.0}
    assert check_manual('drive/screw_speed/command', 140.0, 'manual', b) is None
    assert 'only in MANUAL' in check_manual('drive/screw_speed/command', 140.0, 'auto', b)
    assert 'unknown' in check_manual('drive/screw_speed/command', 140.0, None, b)
    assert 'bounds [110, 170]' in check_manual('drive/screw_speed/command', 171.0, 'manual', b)
    assert 'bounds of feed_rate unknown' in check_manual('feeder/feed_rate/command', 6.0,
                                                         'manual', b)


def test_quality_controller_actions():
    a = parse({'action': 'setpoint', 'line': '/tse', 'controller': 'quality_controller',
               'name': 'setpoint.melt_index', 'value': 3.21})
    assert (a.value, a.target()) == (3.21, 'quality_controller/setpoint.melt_index')
    assert parse({'action': 'mode', 'line': '/tse', 'controller': 'quality_controller',
                  'auto': False}).value is False
    assert parse({'action': 'manual', 'line': '/tse', 'topic': 'feeder/blend/command',
                  'value': 0.45}).value == 0.45
    assert parse({'action': 'tune', 'line': '/tse', 'controller': 'quality_controller',
                  'name': 'blend.rate_per_s', 'value': 0.01}).value == 0.01


@pytest.mark.parametrize('body, status, match', [
    # each controller writes only its own set-points and tuning
    ({'action': 'setpoint', 'line': '/tse', 'controller': 'quality_controller',
      'name': 'setpoint.melt_temperature', 'value': 212}, 404, 'unknown parameter'),
    ({'action': 'setpoint', 'line': '/tse', 'controller': 'mpc',
      'name': 'setpoint.melt_index', 'value': 3.0}, 404, 'unknown parameter'),
    ({'action': 'tune', 'line': '/tse', 'controller': 'quality_controller',
      'name': 'material.mi_hdpe1', 'value': 5.0}, 404, 'unknown parameter'),
    ({'action': 'setpoint', 'line': '/line2/tse', 'controller': 'quality_controller',
      'name': 'setpoint.melt_index', 'value': 3.0}, 404, 'not running'),
    ({'action': 'manual', 'line': '/tse', 'topic': 'feeder/blend/command', 'value': 1.5}, 400,
     r"actuator's range \[0, 1\]"),
    ({'action': 'manual', 'line': '/tse', 'topic': 'feeder/blend/command', 'value': -0.1},
     400, "actuator's range"),
    ({'action': 'manual', 'line': '/tse', 'topic': 'feeder/blend/command', 'value': '0.5'},
     400, 'must be a number'),
    ('{"action": "manual", "line": "/tse", "topic": "feeder/blend/command", "value": NaN}',
     400, 'NaN'),
    ({'action': 'manual', 'line': '/tse', 'topic': 'drive/screw_speed/command',
      'value': 300.0}, 400, "actuator's range"),
])
def test_quality_controller_bad_actions(body, status, match):
    with pytest.raises(ActionError, match=match) as info:
        parse(body)
    assert info.value.status == status


def test_manual_blend_checks_the_quality_controllers_bounds():
    from tse_hmi.validation import MANUAL_TOPICS
    assert MANUAL_TOPICS['feeder/blend/command'].controllers == ('quality_controller',)
    assert 'quality_controller' not in MANUAL_TOPICS['drive/screw_speed/command'].controllers
    b = {'blend.min': 0.2, 'blend.max': 0.8}
    assert check_manual('feeder/blend/command', 0.5, 'manual', b) is None
    assert 'bounds [0.2, 0.8]' in check_manual('feeder/blend/command', 0.9, 'manual', b)
    assert 'only in MANUAL' in check_manual('feeder/blend/command', 0.5, 'auto', b)
    assert 'bounds of blend unknown' in check_manual('feeder/blend/command', 0.5, 'manual',
                                                     {'screw_speed.min_rpm': 110.0})


def test_grade_change_planned_is_a_switch():
    """grade_change.planned takes exactly true or false; every other tuning value a number."""
    q = {'action': 'tune', 'line': '/tse', 'controller': 'quality_controller',
         'name': 'grade_change.planned'}
    for v in (True, False):
        a = parse({**q, 'value': v})
        assert a.value is v and a.target() == 'quality_controller/grade_change.planned'
    for v, what in ((1, 'int 1'), (0.0, 'float 0.0'), ('true', "str 'true'"), (None, 'NoneType')):
        with pytest.raises(ActionError, match='is a switch: value must be true or false, got '
                           + what) as info:
            parse({**q, 'value': v})
        assert info.value.status == 400
    # a bool is still refused for a number, and the switch is the quality controller's only
    with pytest.raises(ActionError, match='must be a number'):
        parse({**q, 'name': 'grade_change.band_pct', 'value': True})
    with pytest.raises(ActionError, match='unknown parameter'):
        parse({**q, 'controller': 'mpc', 'value': True})


def test_reset_actions():
    a = parse({'action': 'reset_controller', 'line': '/tse', 'controller': 'quality_controller'})
    assert (a.action, a.target()) == ('reset_controller', 'quality_controller/reset')
    a = parse({'action': 'reset_bias', 'line': '/tse'})
    assert (a.action, a.line, a.target()) == ('reset_bias', '/tse', 'soft_sensor/reset_bias')
    for body, status, match in (
            ({'action': 'reset_controller', 'line': '/tse', 'controller': 'mpc'}, 404,
             'melt-index controller'),
            ({'action': 'reset_controller', 'line': '/line2/tse',
              'controller': 'quality_controller'}, 404, 'not running'),
            ({'action': 'reset_bias', 'line': '/nowhere'}, 404, 'unknown line'),
            ({'action': 'reset_bias', 'line': '/tse', 'node': 'mpc'}, 400, 'unknown field'),
            ({'action': 'reset_controller', 'line': '/tse'}, 400, 'missing field')):
        with pytest.raises(ActionError, match=match) as info:
            parse(body)
        assert info.value.status == status
