"""ROS 2 node ``quality_controller``: melt-index control by the blend, optimised grade changes.

A thin adapter around :class:`tse_mpc.quality_control.QualityController` (the PI on ln MI,
bumpless MANUAL/AUTO, tracking, hold, grade-change plans of :mod:`tse_mpc.grade_transition`)
and the controller's material model :class:`tse_mpc.blend_model.BlendModel`.

Topics (relative; namespace ``/tse``; ``std_msgs/Float64`` unless said; names from
:mod:`tse_bringup.lab_result`)
    Subscribed: ``quality/melt_index`` (soft-sensed MI at the die, g/10 min, 1 Hz),
    ``quality/soft_sensor/status`` (``std_msgs/String``; the MI is used only while it reads
    ``ok``), ``feeder/blend`` (measured blend, HDPE1 mass fraction), ``feed_rate_topic``
    (``feeder/feed_rate``, kg/h: schedules the integral time and the plans).
    Published every ``ts_s`` of ROS time (so ``use_sim_time`` works):
    ``feeder/blend/command`` (``COMMAND_QOS``) **only in AUTO**, always inside the bounds and
    the rate limit; ``quality/controller/status`` (``std_msgs/String``, ``'<status>'`` or
    ``'<status>: <reason>'``; status ok, transition, manual, waiting, hold_measurement,
    tracking, returning, degraded); ``quality/melt_index/setpoint`` (the operator's MI
    set-point, g/10 min); ``quality/melt_index/reference`` (the loop's reference: the plan's
    predicted die MI during a grade change, else the set-point); ``quality/grade_change/
    progress`` (normalised material transition of the running plan, 0..1; NaN without one:
    for a downstream controller's set-points, :func:`~tse_mpc.grade_transition.
    setpoint_trajectory`).

Services
    ``~/enable`` (``std_srvs/SetBool``): true = AUTO, bumpless from the measured blend (the
    first command is that blend); refused with a reason when it is missing, stale or outside
    the bounds. false = MANUAL (also acknowledges a drop to tracking). ``~/reset``
    (``std_srvs/Trigger``): forget the error memory and the following check's timer.

Parameters
    Live: ``setpoint.melt_index`` (g/10 min; refused with the reason when not finite, outside
    [0.1, 100] or outside what the blend reaches with the model and the bounds),
    ``blend.min``, ``blend.max``, ``blend.rate_per_s``, ``tuning.*``, ``grade_change.*``,
    ``follow.*``, ``stale_timeout_s``, ``fault_timeout_s``.
    Read-only: ``ts_s``, ``material.*`` (the controller's model), ``start_auto``,
    ``feed_rate_topic``.
"""
from __future__ import annotations

import math
import sys
from typing import Any

from std_msgs.msg import Float64, String
from std_srvs.srv import SetBool, Trigger

from tse_bringup.base_node import DiagLevel, ParamSpec, TseNode, scheduling_specs
from tse_bringup.lab_result import (BLEND_COMMAND_TOPIC, BLEND_TOPIC, MELT_INDEX_TOPIC,
                                    QUALITY_STATUS_TOPIC, SOFT_SENSOR_STATUS_TOPIC)
from tse_bringup.node_main import run_node
from tse_bringup.qos import COMMAND_QOS, MEASUREMENT_SUB_QOS
from tse_mpc.actuator_supervision import FollowSettings
from tse_mpc.blend_model import BlendModel
from tse_mpc.control_move import Mode
from tse_mpc.quality_control import QualityController, QualityMove, QualitySettings

__all__ = ['QualityControllerNode', 'main', 'SETPOINT_TOPIC', 'REFERENCE_TOPIC',
           'PROGRESS_TOPIC']

#: The operator's MI set-point, g/10 min.
SETPOINT_TOPIC = 'quality/melt_index/setpoint'
#: The loop's reference (the plan's predicted die MI during a grade change), g/10 min.
REFERENCE_TOPIC = 'quality/melt_index/reference'
#: Normalised material transition of the running grade change, 0..1 (NaN: none).
PROGRESS_TOPIC = 'quality/grade_change/progress'


def _specs() -> list[ParamSpec]:
    return [*scheduling_specs(),
        ParamSpec('setpoint.melt_index', 1.83, 'melt-index set-point at the die (must lie '
                  'within what the blend reaches: 1.2-4.9 with the default model and bounds)',
                  'g/10 min', 0.1, 100.0),
        ParamSpec('blend.min', 0.0, 'lowest blend command (HDPE1 mass fraction)', '', 0.0,
                  1.0),
        ParamSpec('blend.max', 1.0, 'highest blend command (HDPE1 mass fraction)', '', 0.0,
                  1.0),
        ParamSpec('blend.rate_per_s', 0.02, 'largest |d blend/dt| of the command '
                  '(assumption: the feeders ramp 40 % in 20 s)', '1/s', 1e-5, 1.0),
        ParamSpec('tuning.tau_c_s', 0.0, 'SIMC closed-loop time constant at the nominal feed '
                  "(0 = the FOPDT's dead time, SIMC's tight rule)", 's', 0.0, 3600.0),
        ParamSpec('tuning.kc', 0.0, 'explicit PI gain, blend fraction per unit ln MI error '
                  '(0 = SIMC)', '1/ln(g/10 min)', -100.0, 100.0),
        ParamSpec('tuning.tau_i_s', 0.0, 'explicit integral time at the nominal feed, scaled '
                  'with F0/F (0 = SIMC)', 's', 0.0, 36000.0),
        ParamSpec('ts_s', 2.0, 'controller sample time (ROS time)', 's', 0.1, 60.0,
                  read_only=True),
        ParamSpec('grade_change.planned', True, 'a grade change plays the optimised plan '
                  '(false: the naive step)'),
        ParamSpec('grade_change.band_pct', 5.0, 'on-spec band: +- this percentage of the '
                  "grade's melt index", '%', 0.1, 49.0),
        ParamSpec('grade_change.band_margin', 0.8, 'fraction of the band the plan keeps free '
                  'for model errors (scored on the full band)', '', 0.0, 0.99),
        ParamSpec('grade_change.threshold_pct', 5.0, 'a set-point change larger than this is '
                  'a grade change (smaller: a plain set-point step)', '%', 0.1, 1000.0),
        ParamSpec('material.mi_hdpe1', 4.9, 'melt index of HDPE1 (SCLAIR 2907) in the '
                  "controller's model", 'g/10 min', 0.01, 1000.0, read_only=True),
        ParamSpec('material.mi_hdpe2', 1.2, 'melt index of HDPE2 (SCLAIR 19G) in the '
                  "controller's model", 'g/10 min', 0.01, 1000.0, read_only=True),
        ParamSpec('material.dead_time_s', 30.0, 'feed-to-die dead time at the nominal feed '
                  '(scales with F0/F)', 's', 0.0, 3600.0, read_only=True),
        ParamSpec('material.mean_residence_s', 98.0, 'feed-to-die mean residence time at the '
                  'nominal feed: dead time + two equal lags (scales with F0/F)', 's', 0.01,
                  7200.0, read_only=True),
        ParamSpec('material.nominal_feed_kg_h', 6.0, 'feed rate the residence times hold at',
                  'kg/h', 0.01, 1000.0, read_only=True),
        ParamSpec('follow.tolerance', 0.05, 'largest |measured - expected| blend of feeders '
                  'that follow the command', '', 1e-4, 1.0),
        ParamSpec('follow.timeout_s', 10.0, 'a blend discrepancy longer than this drops AUTO '
                  'to tracking (0 = check off)', 's', 0.0, 3600.0),
        ParamSpec('follow.lag_s', 2.0, "first-order lag of the feeders' blend", 's', 0.0,
                  600.0),
        ParamSpec('stale_timeout_s', 3.0, 'an input older than this is stale (the soft sensor '
                  'publishes at 1 Hz)', 's', 0.05, 600.0),
        ParamSpec('fault_timeout_s', 30.0, 'a hold of the feedback (invalid MI) longer than '
                  'this is an ERROR', 's', 0.0, 3600.0),
        ParamSpec('start_auto', False, 'go to AUTO as soon as a valid blend is measured '
                  '(else MANUAL until ~/enable), as the other controllers', read_only=True),
        ParamSpec('feed_rate_topic', 'feeder/feed_rate', 'measured feed rate topic (kg/h)',
                  read_only=True),
    ]


def model_from(p: dict[str, Any]) -> BlendModel:
    """The controller's material model of the parameter set ``p`` (raises ValueError)."""
    return BlendModel(p['material.mi_hdpe1'], p['material.mi_hdpe2'],
                      p['material.dead_time_s'], p['material.mean_residence_s'],
                      p['material.nominal_feed_kg_h'])


def settings_from(p: dict[str, Any]) -> QualitySettings:
    """The loop's settings of the parameter set ``p`` (raises ValueError)."""
    def zero_none(key: str) -> float | None:
        return None if p[key] == 0.0 else p[key]

    return QualitySettings(
        ts_s=p['ts_s'], blend_min=p['blend.min'], blend_max=p['blend.max'],
        rate_per_s=p['blend.rate_per_s'], tau_c_s=zero_none('tuning.tau_c_s'),
        kc=zero_none('tuning.kc'), tau_i_s=zero_none('tuning.tau_i_s'),
        planned=p['grade_change.planned'], band=p['grade_change.band_pct'] / 100.0,
        band_margin=p['grade_change.band_margin'],
        threshold=p['grade_change.threshold_pct'] / 100.0,
        follow=FollowSettings(p['follow.tolerance'], p['follow.timeout_s'], p['follow.lag_s'],
                              offset_time_constant_s=0.0, max_offset=0.0),
        fault_timeout_s=p['fault_timeout_s'])


class QualityControllerNode(TseNode):
    """The ``quality_controller`` node."""

    def __init__(self, **kwargs: Any) -> None:
        self.controller: QualityController | None = None
        super().__init__('quality_controller', param_specs=_specs(), **kwargs)
        p = self.params
        reason = self.validate_parameters(p)
        if reason:
            raise ValueError(reason)
        self.model = model_from(p)
        self.controller = QualityController(self.model, settings_from(p),
                                            p['setpoint.melt_index'])
        self._latest: dict[str, tuple[Any, float]] = {}
        self._cmd_pub = self.create_publisher(Float64, BLEND_COMMAND_TOPIC, COMMAND_QOS)
        self._status_pub = self.create_publisher(String, QUALITY_STATUS_TOPIC, 10)
        self._sp_pub = self.create_publisher(Float64, SETPOINT_TOPIC, 10)
        self._ref_pub = self.create_publisher(Float64, REFERENCE_TOPIC, 10)
        self._progress_pub = self.create_publisher(Float64, PROGRESS_TOPIC, 10)
        for key, topic, kind in (('mi', MELT_INDEX_TOPIC, Float64),
                                 ('mi_status', SOFT_SENSOR_STATUS_TOPIC, String),
                                 ('blend', BLEND_TOPIC, Float64),
                                 ('feed', p['feed_rate_topic'], Float64)):
            self.create_subscription(kind, topic, lambda msg, k=key: self._on_value(k, msg),
                                     MEASUREMENT_SUB_QOS)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self._want_auto = bool(p['start_auto'])
        self._plan_seen = None
        self.last_move: QualityMove | None = None
        self.steps = 0
        t = self.controller.tuning
        self.get_logger().info(
            f'MI loop: FOPDT K={t.fopdt.gain:.4g} ln(MI)/fraction, theta={t.fopdt.theta_s:.1f} '
            f's, tau={t.fopdt.tau_s:.1f} s at {self.model.nominal_feed_kg_h:g} kg/h; SIMC '
            f'tau_c={t.tau_c_s:.1f} s -> Kc={t.kc:.4g}, tau_I={t.tau_i_s:.1f} s (x F0/F); '
            f'set-point {self.controller.setpoint:g} g/10 min, '
            f'{"auto" if p["start_auto"] else "manual"} start')
        self._timer = self.create_timer(p['ts_s'], self._on_step)
        self.apply_realtime_priority()

    # -- parameters -------------------------------------------------------------------------
    def validate_parameters(self, proposed: dict[str, Any]) -> str | None:
        try:
            model = model_from(proposed)
            settings = settings_from(proposed)
            QualityController(model, settings, proposed['setpoint.melt_index'])
        except ValueError as exc:
            return f'setpoint.melt_index: {exc}' if 'set-point' in str(exc) else str(exc)
        return None

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if self.controller is None:
            return
        others = sorted(k for k in changed if k != 'setpoint.melt_index')
        if others:
            self.controller.update_settings(settings_from(self.params))
            self.get_logger().info(f'settings changed: {others}')
        if 'setpoint.melt_index' in changed:
            self.controller.set_setpoint(self.params['setpoint.melt_index'])
            self.get_logger().info(f'MI set-point {self.controller.setpoint:g} g/10 min')

    # -- inputs -----------------------------------------------------------------------------
    def now_s(self) -> float:
        """ROS time (sim time under ``use_sim_time``), s."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_value(self, key: str, msg: Any) -> None:
        self._latest[key] = (msg.data, self.now_s())

    def _fresh(self, key: str, now: float) -> tuple[Any, str]:
        """``(value, '')`` or ``(None, why)`` for a missing or stale input."""
        item = self._latest.get(key)
        limit = self.params['stale_timeout_s']
        if item is None:
            return None, f'no {key} received'
        age = now - item[1]
        if age > limit or age < 0.0:
            return None, f'{key} stale ({age:.1f} s old > {limit:g} s)'
        return item[0], ''

    def _inputs(self, now: float) -> tuple[float, bool, float, float, str]:
        mi, why_mi = self._fresh('mi', now)
        status, why_status = self._fresh('mi_status', now)
        blend, _ = self._fresh('blend', now)
        feed, _ = self._fresh('feed', now)
        ok = status is not None and str(status).split(':')[0].strip() == 'ok'
        reason = why_mi or why_status or ('' if ok else f'soft-sensor status {status!r}')
        return (math.nan if mi is None else float(mi), ok,
                math.nan if blend is None else float(blend),
                math.nan if feed is None else float(feed), reason)

    # -- services ---------------------------------------------------------------------------
    def _on_enable(self, req: SetBool.Request, res: SetBool.Response) -> SetBool.Response:
        blend, why = self._fresh('blend', self.now_s())
        if not req.data:
            res.success, res.message = self.controller.set_auto(False, blend)
        elif blend is None and self.controller.mode is not Mode.AUTO:
            res.success = False
            res.message = (f'measured blend on {BLEND_TOPIC} missing or older than '
                           f'{self.params["stale_timeout_s"]:g} s ({why}): staying in MANUAL')
        else:
            res.success, res.message = self.controller.set_auto(True, blend)
        return self.log_answer(f'enable={req.data}', res)

    def _on_reset(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        self.controller.reset()
        res.success, res.message = True, 'error memory and following timer cleared'
        self.get_logger().info(f'reset: {res.message}')
        return res

    # -- step -------------------------------------------------------------------------------
    def _on_step(self) -> None:
        now = self.now_s()
        mi, ok, blend, feed, reason = self._inputs(now)
        move = self.controller.step(now, mi, ok, blend, feed, mi_reason=reason)
        if self._want_auto and self.controller.mode is Mode.MANUAL and math.isfinite(blend):
            done, message = self.controller.set_auto(True, blend)
            if done:
                self._want_auto = False
                self.get_logger().info(f'start_auto: {message}')
        self.last_move = move
        self.steps += 1
        if move.send and math.isfinite(move.command):
            self._cmd_pub.publish(Float64(data=float(move.command)))
        text = move.status + (f': {move.message}' if move.message else '')
        self._status_pub.publish(String(data=text))
        self._sp_pub.publish(Float64(data=float(move.setpoint_mi)))
        self._ref_pub.publish(Float64(data=float(move.reference_mi)))
        self._progress_pub.publish(Float64(data=float(move.progress)))
        plan = self.controller.last_plan
        if plan is not None and plan is not self._plan_seen:
            self._plan_seen = plan
            self.get_logger().info(self.controller.plan_message)
        if int(move.level) >= DiagLevel.WARN:
            self.log_once(f'status:{move.status}', text)
        for key in ('hold_measurement', 'tracking', 'returning', 'degraded', 'waiting'):
            if key != move.status:
                self.end_episode(f'status:{key}', f'{key} cleared')

    # -- diagnostics ------------------------------------------------------------------------
    def diagnostics(self):
        c = self.controller
        t = c.tuning
        f = c.feed_kg_h
        values: dict[str, Any] = {
            'mode': c.mode.value, 'steps': self.steps, 'setpoint_mi': c.setpoint,
            'kc': t.kc, 'tau_c_s': t.tau_c_s, 'tau_i_s_at_feed': t.tau_i_at(f),
            'fopdt_theta_s': t.fopdt.theta_s, 'fopdt_tau_s': t.fopdt.tau_s,
            'grade_change_active': c.plan is not None}
        now = self.now_s()
        for key, (value, stamp) in self._latest.items():
            values[f'{key}'] = value
            values[f'{key} age_s'] = now - stamp
        if c.last_plan is not None:
            o = c.last_plan.off_spec
            values.update({'plan_method': c.last_plan.method,
                           'plan_offspec_s': o.duration_s, 'plan_offspec_kg': o.mass_kg,
                           'plan_literal_s': o.literal_s,
                           'plan_solve_ms': c.last_plan.solve_time_s * 1e3})
        if c.last_naive is not None:
            values['naive_offspec_s'] = c.last_naive.off_spec.duration_s
            values['naive_offspec_kg'] = c.last_naive.off_spec.mass_kg
        if c.tracking_reason:
            values['tracking'] = c.tracking_reason
        move = self.last_move
        if move is None:
            return [self.make_status(DiagLevel.WARN, 'no step yet', values)]
        values.update({'status': move.status, 'command': move.command,
                       'reference_mi': move.reference_mi, 'feedforward': move.feedforward,
                       'feedback': move.feedback, 'error_ln': move.error_ln})
        return [self.make_status(int(move.level), move.message or move.status, values)]


def main(args=None) -> int:
    return run_node(QualityControllerNode, args)


if __name__ == '__main__':
    sys.exit(main())
