"""Validation of operator actions (no ROS): the page's JSON to a checked :class:`Action`.

Nothing reaches the plant unless it passes here: a JSON object of at most
:data:`MAX_BODY` bytes with a known ``action`` and only that action's fields, a known line,
controller, topic or parameter, and a finite number of sane size. The state-dependent checks
(the line must be fresh, a manual value needs MANUAL and must lie inside the controller's
bounds) are :func:`check_line_fresh` and :func:`check_manual`.

Each controller node is of a kind (:data:`CONTROLLER_KINDS`: its node's default name and the
names the shipped graphs give it, e.g. ``pi`` in ``closed_loop_pi``, ``mpc130`` an n-MPC node),
and each kind has its own set-points (:data:`KIND_SETPOINTS`) and tuning whitelist
(:data:`KIND_TUNING`): exactly the writable (not read-only) numeric parameters its node
declares, set-points aside (their own action, an operator's):

- every melt loop: the screw-speed bounds and rate, ``stale_timeout_s``, ``fault_timeout_s``,
  the T_m plausibility limits and signal checks (``tm_*``), the actuator following checks
  (``actuator_check.*``); the 2x2 loops (``mpc``, ``pi``) also the feed-rate bounds and rate
  and the P_m limits and checks (``pm_*``), the multimodel loops (``npi``, ``nmpc``)
  ``weights_timeout_s``;
- ``mpc``: the weights (``weights.*``), soft bounds (``soft.*``), reference time constants
  (``reference_time_constant.*``) and the Kalman ratios (``estimator.disturbance_ratio.*``);
- ``pi``: the SIMC closed-loop time constants ``tau_c.*``; ``npi``: ``setpoint_weight``;
  ``nmpc``: nothing more (its weights and horizons are read-only: a restart);
- ``quality``: :data:`QUALITY_TUNING_PARAMS`.

A parameter of another kind is refused with the kind it belongs to. The lists are typed here
(the nodes' ``ParamSpec`` lists live in modules that import rclpy);
``test/test_validation_specs.py`` builds each node and compares them with its declared
parameters, so they cannot drift.

Tuning values are numbers, except the boolean switches of :data:`BOOL_TUNING` (the quality
controller's ``grade_change.planned``: optimised plan or naive step), which take exactly
``true`` or ``false``. The two quality resets (:data:`RESETS`) are their own actions, so
each has its own role (:mod:`tse_hmi.auth`).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from typing import Any

__all__ = ['ActionError', 'Action', 'ManualTopic', 'parse_action', 'check_line_fresh',
           'check_manual', 'MAX_BODY', 'MAX_ABS_VALUE', 'CONTROLLER_KINDS', 'KIND_LABELS',
           'KIND_MODULES', 'CONTROLLERS', 'MELT_CONTROLLERS', 'QUALITY_CONTROLLERS',
           'SETPOINT_PARAMS', 'QUALITY_SETPOINT_PARAMS', 'KIND_SETPOINTS',
           'CONTROLLER_SETPOINTS', 'MANUAL_TOPICS', 'QUALITY_TUNING_PARAMS', 'KIND_TUNING',
           'KIND_BOOL_TUNING', 'CONTROLLER_TUNING', 'BOOL_TUNING', 'RESETS', 'Reset']

MAX_BODY = 4096
MAX_ABS_VALUE = 1e6
#: Controller node name -> its kind: each node's default name (``ros2 run``, the node tests)
#: and the names the shipped graphs give it (``tse_bringup/graphs``; a test checks them).
CONTROLLER_KINDS = {
    'mpc': 'mpc', 'mpc_tuned': 'mpc', 'mpc_robust': 'mpc',
    'pi_controller': 'pi', 'pi': 'pi',
    'npi_controller': 'npi', 'npi': 'npi',
    'nmpc_controller': 'nmpc', 'nmpc': 'nmpc', 'nmpc_blended': 'nmpc', 'nmpc_global': 'nmpc',
    'nmpc_tuned': 'nmpc', 'mpc130': 'nmpc',
    'quality_controller': 'quality',
}
#: kind -> what it is, for the operator
KIND_LABELS = {'mpc': 'the 2x2 MPC', 'pi': 'the 2x2 PI baseline', 'npi': 'the fuzzy n-PI',
               'nmpc': 'the fuzzy multimodel MPC', 'quality': 'the melt-index controller'}
#: kind -> the module of its node (named, never imported here: it imports rclpy)
KIND_MODULES = {'mpc': 'tse_mpc.mpc_node', 'pi': 'tse_mpc.pi_node', 'npi': 'tse_mpc.npi_node',
                'nmpc': 'tse_mpc.nmpc_node', 'quality': 'tse_mpc.quality_controller_node'}
_TWO_BY_TWO = ('mpc', 'pi')
#: The T_m / P_m loops (they move N, the 2x2 ones also F).
MELT_CONTROLLERS = tuple(n for n, k in CONTROLLER_KINDS.items() if k != 'quality')
#: The melt-index loop (it moves the blend; docs/quality.md).
QUALITY_CONTROLLERS = tuple(n for n, k in CONTROLLER_KINDS.items() if k == 'quality')
CONTROLLERS = MELT_CONTROLLERS + QUALITY_CONTROLLERS
SETPOINT_PARAMS = ('setpoint.melt_temperature', 'setpoint.melt_pressure')
QUALITY_SETPOINT_PARAMS = ('setpoint.melt_index',)
#: kind -> the set-points the station may write on it (the multimodel loops have no P_m one)
KIND_SETPOINTS = {'mpc': SETPOINT_PARAMS, 'pi': SETPOINT_PARAMS,
                  'npi': SETPOINT_PARAMS[:1], 'nmpc': SETPOINT_PARAMS[:1],
                  'quality': QUALITY_SETPOINT_PARAMS}


@dataclass(frozen=True)
class ManualTopic:
    """A command topic the operator may write in MANUAL.

    Parameters
    ----------
    lo_param, hi_param : str
        The owning controller's bound parameters (checked against its polled values).
    lo, hi : float
        The actuator's own range (unit of the topic); outside it the value is malformed.
    controllers : tuple of str
        Controllers that own the topic (their mode and bounds decide).
    """

    lo_param: str
    hi_param: str
    lo: float
    hi: float
    controllers: tuple[str, ...]


MANUAL_TOPICS = {
    'drive/screw_speed/command': ManualTopic('screw_speed.min_rpm', 'screw_speed.max_rpm',
                                             0.0, 250.0, MELT_CONTROLLERS),
    'feeder/feed_rate/command': ManualTopic(
        'feed_rate.min_kg_h', 'feed_rate.max_kg_h', 0.0, 30.0,
        tuple(n for n in MELT_CONTROLLERS if CONTROLLER_KINDS[n] in _TWO_BY_TWO)),
    'feeder/blend/command': ManualTopic('blend.min', 'blend.max', 0.0, 1.0,
                                        QUALITY_CONTROLLERS),
}


_SCREW_SPEED = ('screw_speed.min_rpm', 'screw_speed.max_rpm', 'screw_speed.rate_rpm_s')
_FEED_RATE = ('feed_rate.min_kg_h', 'feed_rate.max_kg_h', 'feed_rate.rate_kg_h_s')
_TIMEOUTS = ('stale_timeout_s', 'fault_timeout_s')
# tse_mpc.signal_check_params: plausibility limits, flat-line and rate-of-change checks
_TM_CHECKS = ('tm_plausible_min', 'tm_plausible_max', 'tm_flatline_timeout_s',
              'tm_flatline_band_c', 'tm_max_rate_c_s')
_PM_CHECKS = ('pm_plausible_min', 'pm_plausible_max', 'pm_flatline_timeout_s',
              'pm_flatline_band_psi', 'pm_max_rate_psi_s')
# tse_mpc.actuator_channel.actuator_specs: the following checks (the envelope is read-only)
_N_FOLLOW = ('actuator_check.screw_speed.tolerance_rpm', 'actuator_check.screw_speed.timeout_s',
             'actuator_check.screw_speed.lag_s')
_F_FOLLOW = ('actuator_check.feed_rate.tolerance_kg_h', 'actuator_check.feed_rate.timeout_s',
             'actuator_check.feed_rate.lag_s')
_ACTUATOR_TIMES = ('actuator_check.setpoint_max_age_s', 'actuator_check.foreign_alarm_s')
# tse_mpc.mpc_node.common_specs (mpc, pi_controller)
_TUNING_2X2 = (_SCREW_SPEED + _FEED_RATE + _TIMEOUTS + _TM_CHECKS + _PM_CHECKS + _N_FOLLOW
               + _F_FOLLOW + _ACTUATOR_TIMES)
# tse_mpc.multimodel_node.common_specs (npi_controller, nmpc_controller)
_TUNING_MULTIMODEL = (_SCREW_SPEED + _TIMEOUTS + ('weights_timeout_s',) + _TM_CHECKS
                      + _N_FOLLOW + _ACTUATOR_TIMES)
# tse_mpc.mpc_node.mpc_specs
_TUNING_MPC = (
    'weights.melt_temperature', 'weights.melt_pressure', 'weights.screw_speed_move',
    'weights.feed_rate_move', 'soft.melt_temperature_min_c', 'soft.melt_temperature_max_c',
    'soft.melt_pressure_min_psi', 'soft.melt_pressure_max_psi', 'soft.weight',
    'reference_time_constant.melt_temperature_s', 'reference_time_constant.melt_pressure_s',
    'setpoint_filter.melt_temperature_s', 'setpoint_filter.melt_pressure_s',
    'estimator.disturbance_ratio.melt_temperature', 'estimator.disturbance_ratio.melt_pressure')
QUALITY_TUNING_PARAMS = (
    'blend.min', 'blend.max', 'blend.rate_per_s', 'tuning.tau_c_s', 'tuning.kc',
    'tuning.tau_i_s', 'grade_change.band_pct', 'grade_change.band_margin',
    'grade_change.threshold_pct', 'follow.tolerance', 'follow.timeout_s', 'follow.lag_s',
    'stale_timeout_s', 'fault_timeout_s')
#: kind -> its boolean tuning parameters (true / false only, never a number)
KIND_BOOL_TUNING = {'quality': ('grade_change.planned',)}
#: kind -> the tuning parameters the station may write on it (numbers, and the switches of
#: :data:`KIND_BOOL_TUNING`)
KIND_TUNING = {
    'mpc': _TUNING_2X2 + _TUNING_MPC,
    'pi': _TUNING_2X2 + ('tau_c.melt_temperature_s', 'tau_c.melt_pressure_s'),
    'npi': _TUNING_MULTIMODEL + ('setpoint_weight',),
    'nmpc': _TUNING_MULTIMODEL,
    'quality': QUALITY_TUNING_PARAMS + KIND_BOOL_TUNING['quality'],
}
#: controller -> the set-point / tuning parameters the station may write on it
CONTROLLER_SETPOINTS = {n: KIND_SETPOINTS[k] for n, k in CONTROLLER_KINDS.items()}
CONTROLLER_TUNING = {n: KIND_TUNING[k] for n, k in CONTROLLER_KINDS.items()}
#: controller -> its boolean tuning parameters (true / false only, never a number)
BOOL_TUNING = {n: KIND_BOOL_TUNING[k] for n, k in CONTROLLER_KINDS.items()
               if k in KIND_BOOL_TUNING}


@dataclass(frozen=True)
class Reset:
    """A ``std_srvs/Trigger`` service of the quality loop the station may call.

    Parameters
    ----------
    node : str
        Node name relative to the line's namespace (``quality_controller``, ``soft_sensor``).
    service : str
        The node's private service (``reset``, ``reset_bias``).
    what : str
        What it does, for the operator.
    """

    node: str
    service: str
    what: str

    @property
    def path(self) -> str:
        """Service relative to the line's namespace."""
        return f'{self.node}/{self.service}'


#: action -> the Trigger service it calls. Roles (:data:`tse_hmi.auth.PERMISSIONS`):
#: ``reset_controller`` is an operator's (it clears the MI loop's error memory and following
#: timer, changes no setting: the confirmation that the blend follows again);
#: ``reset_bias`` an engineer's (it discards the lab calibration: the MI estimate, and with
#: the loop in AUTO the blend, jump by the bias until the next lab results).
RESETS = {
    'reset_controller': Reset('quality_controller', 'reset',
                              "forget the MI loop's error memory and its following timer"),
    'reset_bias': Reset('soft_sensor', 'reset_bias', "the soft sensor's lab bias back to 0"),
}

_FIELDS = {
    'mode': {'line', 'controller', 'auto'},
    'setpoint': {'line', 'controller', 'name', 'value'},
    'tune': {'line', 'controller', 'name', 'value'},
    'manual': {'line', 'topic', 'value'},
    'ack': {'key'},
    'ack_all': {'line'},
    'record': {'line', 'start'},
    'abort_excitation': {'line'},
    'reset_controller': {'line', 'controller'},
    'reset_bias': {'line'},
}


class ActionError(ValueError):
    """A rejected operator action; ``status`` is the HTTP status to answer with."""

    def __init__(self, message: str, status: int = 400) -> None:
        super().__init__(message)
        self.status = status


@dataclass(frozen=True)
class Action:
    """A well-formed operator action."""

    action: str
    line: str = ''
    controller: str = ''
    name: str = ''          # parameter, topic or alarm key
    value: Any = None

    def target(self) -> str:
        return '/'.join(x for x in (self.controller, self.name) if x)


def _number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ActionError(f'{what} must be a number, got {type(value).__name__}')
    v = float(value)
    if not math.isfinite(v):
        raise ActionError(f'{what} must be finite, got {value}')
    if abs(v) > MAX_ABS_VALUE:
        raise ActionError(f'{what}={v:g} is out of any sane range (|value| <= '
                          f'{MAX_ABS_VALUE:g})')
    return v


def _not_allowed(action: str, controller: str, name: Any, allowed: tuple[str, ...]) -> str:
    """Why ``name`` may not be written by ``action`` on ``controller``."""
    kind = CONTROLLER_KINDS[controller]
    what = f'{controller} ({KIND_LABELS[kind]})'
    table = KIND_SETPOINTS if action == 'setpoint' else KIND_TUNING
    owners = [k for k, names in table.items() if k != kind and name in names]
    if owners:
        whose = ', '.join(KIND_LABELS[k] for k in owners)
        return (f'{name!r} is a {action} parameter of {whose}, not of {what}; {controller} '
                f'takes one of {list(allowed)}')
    return f'unknown parameter {name!r} for {action} on {what}; one of {list(allowed)}'


def _reject_constant(name: str) -> float:
    raise ActionError(f'{name} is not a number: NaN and infinity are refused')


def parse_action(body: bytes | str, lines: set[str] | list[str],
                 controllers: dict[str, list[str]] | None = None) -> Action:
    """Parse and check the form of an operator action.

    Parameters
    ----------
    body : bytes or str
        The request body (JSON object).
    lines : set of str
        Namespaces the station serves (``/tse``, ``/line1/tse``).
    controllers : dict, optional
        Line -> names of the controller nodes present on it.

    Raises
    ------
    ActionError
        With the reason (status 400, 404 for an unknown line/controller/topic/parameter,
        413 for an oversized body).
    """
    if isinstance(body, str):
        body = body.encode('utf-8')
    if len(body) > MAX_BODY:
        raise ActionError(f'request too large ({len(body)} bytes > {MAX_BODY})', 413)
    try:
        data = json.loads(body, parse_constant=_reject_constant)
    except ActionError:
        raise
    except (ValueError, UnicodeDecodeError) as exc:
        raise ActionError(f'malformed JSON: {exc}') from None
    if not isinstance(data, dict):
        raise ActionError('the request must be a JSON object')
    kind = data.get('action')
    if kind not in _FIELDS:
        raise ActionError(f'unknown action {kind!r}; one of {sorted(_FIELDS)}')
    extra = set(data) - _FIELDS[kind] - {'action'}
    if extra:
        raise ActionError(f'unknown field(s) {sorted(extra)} for action {kind!r}')
    missing = _FIELDS[kind] - set(data)
    if missing:
        raise ActionError(f'missing field(s) {sorted(missing)} for action {kind!r}')
    line = data.get('line', '')
    if 'line' in _FIELDS[kind]:
        if not isinstance(line, str) or line not in lines:
            raise ActionError(f'unknown line {line!r}; served: {sorted(lines)}', 404)
    controller = data.get('controller', '')
    if 'controller' in _FIELDS[kind]:
        present = (controllers or {}).get(line, [])
        if controller not in CONTROLLERS:
            raise ActionError(f'unknown controller {controller!r}; one of {list(CONTROLLERS)}',
                              404)
        if controller not in present:
            raise ActionError(f'controller {controller!r} is not running on {line} '
                              f'(present: {present or "none"})', 404)
    if kind == 'mode':
        if not isinstance(data['auto'], bool):
            raise ActionError('auto must be true or false')
        return Action(kind, line, controller, value=data['auto'])
    if kind == 'reset_controller':
        if controller not in QUALITY_CONTROLLERS:
            raise ActionError(f'reset_controller is for the melt-index controller '
                              f'{list(QUALITY_CONTROLLERS)}, not {controller!r}', 404)
        return Action(kind, line, controller, RESETS[kind].service)
    if kind == 'reset_bias':
        return Action(kind, line, RESETS[kind].node, RESETS[kind].service)
    if kind in ('setpoint', 'tune'):
        name = data['name']
        table = CONTROLLER_SETPOINTS if kind == 'setpoint' else CONTROLLER_TUNING
        allowed = table[controller]
        if name not in allowed:
            raise ActionError(_not_allowed(kind, controller, name, allowed), 404)
        if name in BOOL_TUNING.get(controller, ()):
            if not isinstance(data['value'], bool):
                raise ActionError(f'{name} is a switch: value must be true or false, got '
                                  f'{type(data["value"]).__name__} {data["value"]!r}')
            return Action(kind, line, controller, name, data['value'])
        return Action(kind, line, controller, name, _number(data['value'], name))
    if kind == 'manual':
        topic = data['topic']
        if topic not in MANUAL_TOPICS:
            raise ActionError(f'unknown topic {topic!r} for a manual value; one of '
                              f'{list(MANUAL_TOPICS)}', 404)
        spec = MANUAL_TOPICS[topic]
        value = _number(data['value'], topic)
        if not spec.lo <= value <= spec.hi:
            raise ActionError(f'{topic}={value:g} outside the actuator\'s range '
                              f'[{spec.lo:g}, {spec.hi:g}]: nothing sent')
        return Action(kind, line, name=topic, value=value)
    if kind == 'ack':
        if not isinstance(data['key'], str) or not data['key'] or len(data['key']) > 300:
            raise ActionError('key must be an alarm key')
        return Action(kind, name=data['key'])
    if kind == 'record':
        if not isinstance(data['start'], bool):
            raise ActionError('start must be true or false')
        return Action(kind, line, value=data['start'])
    return Action(kind, line)


def check_line_fresh(newest_age_s: float, stale_after_s: float, line: str) -> str | None:
    """Reason to refuse a plant write on a line whose data is stale, or None."""
    if not math.isfinite(newest_age_s) or newest_age_s > stale_after_s:
        age = 'never' if not math.isfinite(newest_age_s) else f'{newest_age_s:.1f} s ago'
        return (f'line {line} is stale (last measurement {age}, limit {stale_after_s:g} s): '
                'nothing sent')
    return None


def check_manual(topic: str, value: float, mode: str | None,
                 bounds: dict[str, float]) -> str | None:
    """Reason to refuse a manual value, or None.

    Parameters
    ----------
    mode : str or None
        The controller's mode ('manual', 'auto') or None when no controller reports one.
    bounds : dict
        The owning controller's parameters (``screw_speed.min_rpm``, ``blend.min`` ...).
    """
    spec = MANUAL_TOPICS[topic]
    if mode != 'manual':
        return f'manual values are sent only in MANUAL (controller mode: {mode or "unknown"})'
    lo, hi = bounds.get(spec.lo_param), bounds.get(spec.hi_param)
    if lo is None or hi is None:
        return f'bounds of {spec.lo_param.split(".")[0]} unknown: nothing sent'
    if not lo <= value <= hi:
        return (f'{topic}={value:g} outside the controller\'s bounds [{lo:g}, {hi:g}]: '
                'nothing sent')
    return None
