"""Operator-action validation."""
from __future__ import annotations

import json
import math

import pytest

from tse_hmi.validation import (CONTROLLER_KINDS, CONTROLLER_SETPOINTS, CONTROLLER_TUNING,
                                CONTROLLERS, KIND_BOOL_TUNING, KIND_LABELS, KIND_MODULES,
                                KIND_SETPOINTS, KIND_TUNING, MANUAL_TOPICS, MAX_BODY,
                                MELT_CONTROLLERS, ActionError, check_line_fresh, check_manual,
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
      'name': 'setpoint.melt_temperature', 'value': 212}, 404,
     'is a setpoint parameter of the 2x2 MPC, .*not of quality_controller'),
    ({'action': 'setpoint', 'line': '/tse', 'controller': 'mpc',
      'name': 'setpoint.melt_index', 'value': 3.0}, 404,
     'is a setpoint parameter of the melt-index controller, not of mpc'),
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
    with pytest.raises(ActionError, match='of the melt-index controller, not of mpc'):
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


# -- per-controller tables ----------------------------------------------------------------------
EVERY = {'/tse': list(CONTROLLERS)}


def parse_on_every(obj):
    return parse_action(json.dumps(obj), {'/tse'}, EVERY)


def tune(controller, name, value=1.0):
    return parse_on_every({'action': 'tune', 'line': '/tse', 'controller': controller,
                           'name': name, 'value': value})


def test_tables_cover_every_kind():
    kinds = set(CONTROLLER_KINDS.values())
    for table in (KIND_LABELS, KIND_MODULES, KIND_SETPOINTS, KIND_TUNING):
        assert set(table) == kinds
    assert set(CONTROLLER_TUNING) == set(CONTROLLER_SETPOINTS) == set(CONTROLLERS)
    for kind, names in KIND_TUNING.items():
        assert len(set(names)) == len(names), f'{kind}: a name listed twice'
        assert not set(names) & set(KIND_SETPOINTS[kind]), 'set-points have their own action'
        assert set(KIND_BOOL_TUNING.get(kind, ())) <= set(names)


@pytest.mark.parametrize('controller, name', [
    ('mpc', 'weights.melt_temperature'), ('mpc', 'soft.melt_pressure_max_psi'),
    ('mpc_tuned', 'reference_time_constant.melt_temperature_s'),
    ('mpc_robust', 'setpoint_filter.melt_temperature_s'),
    ('mpc', 'estimator.disturbance_ratio.melt_pressure'), ('mpc', 'feed_rate.rate_kg_h_s'),
    ('mpc', 'pm_flatline_band_psi'), ('mpc', 'actuator_check.feed_rate.timeout_s'),
    ('pi_controller', 'tau_c.melt_temperature_s'), ('pi', 'tau_c.melt_pressure_s'),
    ('pi', 'pm_plausible_max'), ('pi_controller', 'stale_timeout_s'),
    ('npi_controller', 'setpoint_weight'), ('npi', 'weights_timeout_s'),
    ('npi', 'tm_max_rate_c_s'), ('nmpc_controller', 'screw_speed.rate_rpm_s'),
    ('nmpc_global', 'fault_timeout_s'), ('mpc130', 'tm_plausible_min'),
    ('nmpc_tuned', 'actuator_check.screw_speed.tolerance_rpm'),
    ('quality_controller', 'tuning.tau_c_s'),
])
def test_each_controller_takes_its_own_tuning(controller, name):
    a = tune(controller, name, 2)
    assert (a.value, a.target()) == (2.0, f'{controller}/{name}')


@pytest.mark.parametrize('controller, name, match', [
    # another kind's parameter: refused with the kind it belongs to
    ('pi_controller', 'weights.melt_temperature', r"'weights.melt_temperature' is a tune "
     r"parameter of the 2x2 MPC, not of pi_controller \(the 2x2 PI baseline\)"),
    ('pi', 'soft.weight', 'of the 2x2 MPC, not of pi'),
    ('npi_controller', 'feed_rate.max_kg_h', 'of the 2x2 MPC, the 2x2 PI baseline, not of '
     r'npi_controller \(the fuzzy n-PI\)'),
    ('nmpc_global', 'pm_max_rate_psi_s', 'of the 2x2 MPC, the 2x2 PI baseline, not of '
     'nmpc_global'),
    ('mpc', 'tau_c.melt_temperature_s', 'of the 2x2 PI baseline, not of mpc'),
    ('mpc', 'setpoint_weight', 'of the fuzzy n-PI, not of mpc'),
    ('nmpc_controller', 'setpoint_weight', 'of the fuzzy n-PI, not of nmpc_controller'),
    ('mpc', 'weights_timeout_s', 'of the fuzzy n-PI, the fuzzy multimodel MPC, not of mpc'),
    ('mpc', 'tuning.kc', 'of the melt-index controller, not of mpc'),
    ('quality_controller', 'screw_speed.max_rpm', 'not of quality_controller'),
    # names no node has, and the n-MPC's read-only weights and horizons
    ('mpc', 'kc', r"unknown parameter 'kc' for tune on mpc \(the 2x2 MPC\)"),
    ('pi_controller', 'tau_i_s', 'unknown parameter'),
    ('nmpc_controller', 'move_weight', 'unknown parameter'),
    ('mpc130', 'output_weight', 'unknown parameter'),
    ('mpc', 'prediction_horizon', 'unknown parameter'),
    ('mpc', 'envelope.screw_speed.max_rpm', 'unknown parameter'),
    ('npi', 'setpoint.melt_temperature', 'unknown parameter'),
])
def test_other_kinds_tuning_is_refused(controller, name, match):
    with pytest.raises(ActionError, match=match) as info:
        tune(controller, name)
    assert info.value.status == 404
    assert name not in CONTROLLER_TUNING[controller]


def test_setpoints_per_kind():
    for c in ('mpc', 'mpc_tuned', 'pi', 'pi_controller'):
        assert CONTROLLER_SETPOINTS[c] == ('setpoint.melt_temperature', 'setpoint.melt_pressure')
    for c in ('npi', 'nmpc_controller', 'mpc130', 'nmpc_global'):
        assert parse_on_every({'action': 'setpoint', 'line': '/tse', 'controller': c,
                               'name': 'setpoint.melt_temperature', 'value': 212}).value == 212
        with pytest.raises(ActionError, match="'setpoint.melt_pressure' is a setpoint parameter"
                           ' of the 2x2 MPC, the 2x2 PI baseline, not of ' + c) as info:
            parse_on_every({'action': 'setpoint', 'line': '/tse', 'controller': c,
                            'name': 'setpoint.melt_pressure', 'value': 350})
        assert info.value.status == 404


def test_manual_feed_rate_is_the_2x2_loops():
    owners = MANUAL_TOPICS['feeder/feed_rate/command'].controllers
    assert {CONTROLLER_KINDS[n] for n in owners} == {'mpc', 'pi'}
    assert set(MANUAL_TOPICS['drive/screw_speed/command'].controllers) == set(MELT_CONTROLLERS)


def test_every_shipped_graph_controller_is_known():
    """The station finds a controller by its node name: each name a shipped graph gives a
    controller node has the kind of that node's module."""
    from tse_bringup.graph_description import (CONTROLLER_MODULES, GraphDescription,
                                               shipped_graphs)
    assert set(KIND_MODULES.values()) == set(CONTROLLER_MODULES)
    kind_of_module = {m: k for k, m in KIND_MODULES.items()}
    seen = set()
    for graph, path in shipped_graphs().items():
        for node in GraphDescription.load(path).nodes:
            if node.module in CONTROLLER_MODULES:
                assert CONTROLLER_KINDS.get(node.name) == kind_of_module[node.module], (
                    f'graph {graph}: controller node {node.name} ({node.module})')
                seen.add(node.name)
    assert {'mpc', 'pi', 'npi', 'nmpc', 'mpc130', 'quality_controller'} <= seen
