"""Validation of operator actions (no ROS): the page's JSON to a checked :class:`Action`.

Nothing reaches the plant unless it passes here: a JSON object of at most
:data:`MAX_BODY` bytes with a known ``action`` and only that action's fields, a known line,
controller, topic or parameter, and a finite number of sane size. The state-dependent checks
(the line must be fresh, a manual value needs MANUAL and must lie inside the controller's
bounds) are :func:`check_line_fresh` and :func:`check_manual`.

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
           'check_manual', 'MAX_BODY', 'MAX_ABS_VALUE', 'CONTROLLERS', 'MELT_CONTROLLERS',
           'QUALITY_CONTROLLERS', 'SETPOINT_PARAMS', 'QUALITY_SETPOINT_PARAMS',
           'CONTROLLER_SETPOINTS', 'MANUAL_TOPICS', 'TUNING_PARAMS', 'QUALITY_TUNING_PARAMS',
           'CONTROLLER_TUNING', 'BOOL_TUNING', 'RESETS', 'Reset']

MAX_BODY = 4096
MAX_ABS_VALUE = 1e6
#: The T_m / P_m loops (they move N and F).
MELT_CONTROLLERS = ('mpc', 'pi_controller', 'npi_controller', 'nmpc_controller')
#: The melt-index loop (it moves the blend; docs/quality.md).
QUALITY_CONTROLLERS = ('quality_controller',)
CONTROLLERS = MELT_CONTROLLERS + QUALITY_CONTROLLERS
SETPOINT_PARAMS = ('setpoint.melt_temperature', 'setpoint.melt_pressure')
QUALITY_SETPOINT_PARAMS = ('setpoint.melt_index',)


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
    'feeder/feed_rate/command': ManualTopic('feed_rate.min_kg_h', 'feed_rate.max_kg_h',
                                            0.0, 30.0, MELT_CONTROLLERS),
    'feeder/blend/command': ManualTopic('blend.min', 'blend.max', 0.0, 1.0,
                                        QUALITY_CONTROLLERS),
}
TUNING_PARAMS = (
    'screw_speed.min_rpm', 'screw_speed.max_rpm', 'screw_speed.rate_rpm_s',
    'feed_rate.min_kg_h', 'feed_rate.max_kg_h', 'feed_rate.rate_kg_h_s',
    'weights.melt_temperature', 'weights.melt_pressure', 'weights.screw_speed_move',
    'weights.feed_rate_move', 'soft.melt_temperature_min_c', 'soft.melt_temperature_max_c',
    'soft.melt_pressure_min_psi', 'soft.melt_pressure_max_psi', 'soft.weight',
    'reference_time_constant.melt_temperature_s', 'reference_time_constant.melt_pressure_s',
    'kc', 'tau_i_s', 'stale_timeout_s', 'fault_timeout_s')
QUALITY_TUNING_PARAMS = (
    'blend.min', 'blend.max', 'blend.rate_per_s', 'tuning.tau_c_s', 'tuning.kc',
    'tuning.tau_i_s', 'grade_change.band_pct', 'grade_change.band_margin',
    'grade_change.threshold_pct', 'follow.tolerance', 'follow.timeout_s', 'follow.lag_s',
    'stale_timeout_s', 'fault_timeout_s')
#: controller -> the set-point / tuning parameters the station may write on it
CONTROLLER_SETPOINTS = {**{n: SETPOINT_PARAMS for n in MELT_CONTROLLERS},
                        **{n: QUALITY_SETPOINT_PARAMS for n in QUALITY_CONTROLLERS}}
#: controller -> its boolean tuning parameters (true / false only, never a number)
BOOL_TUNING = {n: ('grade_change.planned',) for n in QUALITY_CONTROLLERS}
CONTROLLER_TUNING = {**{n: TUNING_PARAMS for n in MELT_CONTROLLERS},
                     **{n: QUALITY_TUNING_PARAMS + BOOL_TUNING[n] for n in QUALITY_CONTROLLERS}}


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
            raise ActionError(f'unknown parameter {name!r} for {kind} on {controller}; one '
                              f'of {list(allowed)}', 404)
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
