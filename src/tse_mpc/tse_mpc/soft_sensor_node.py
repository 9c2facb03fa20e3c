"""ROS 2 node ``soft_sensor``: melt index and viscosity at the die from T_m, P_m, N and F.

A thin adapter around :class:`tse_mpc.soft_sensor.SoftSensor` (process-model residuals,
regression, lab bias aligned to the sample window; see that module for the method).

Topics (relative; namespace ``/tse``)
    Subscribed: ``melt_temperature_topic`` (``die/melt_temperature``, degC) and
    ``melt_pressure_topic`` (``die/melt_pressure``, psi, raw): every sample
    (``STREAM_SUB_QOS``), averaged per tick; ``screw_speed_topic`` (``drive/screw_speed``,
    rpm) and ``feed_rate_topic`` (``feeder/feed_rate``, kg/h): the latest value
    (``MEASUREMENT_SUB_QOS``); ``lab_result_topic`` (``quality/lab/result``,
    ``std_msgs/Float64MultiArray`` of :mod:`tse_bringup.lab_result`, ``LATCHED_QOS``).
    Published every ``ts_s`` of ROS time (``use_sim_time`` works), ``std_msgs/Float64``:
    ``quality/melt_index`` (g/10 min), ``quality/melt_index/std`` (1-sigma, g/10 min),
    ``quality/viscosity`` (Pa*s at 48 s^-1; only when the soft-sensor file has a viscosity
    regression): these three not before the first estimate (no NaN is published);
    every tick ``quality/melt_index/bias`` (ln units) and ``quality/soft_sensor/status``
    (``std_msgs/String``): ``ok``, ``warmup: ...``, ``suspect: ...`` or
    ``hold: <input>: <why>[; <input>: <why>]``.

Services
    ``~/reset_bias`` (``std_srvs/Trigger``): the lab bias back to 0.

Diagnostics
    OK while ``ok``; WARN on a hold (with the reason), in warm-up and when suspect; values:
    estimate, sigma, bias, residuals, the lab results applied / rejected (by kind) and the
    last rejection.

Parameters
    Read-only: ``soft_sensor_file`` (``tse-soft-sensor/1``, shipped name or path; default
    the shipped fit ``soft_sensor_thesis_ch6``), ``model_file`` (``tse-model/1`` process
    model; empty = the one the soft-sensor file names; its name must match), ``ts_s``
    (1.0 s, must equal the file's), ``history_s`` and the topics. Live: ``bias_gain``,
    ``outlier_limit_ln``, ``stale_timeout_s``, ``hold_sigma_growth_per_min``,
    ``residual_filter_tau_s``, ``warmup_s`` and the plausibility bands ``*_plausible_*``.
"""
from __future__ import annotations

import math
import sys
from typing import Any

from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import Trigger

from tse_bringup.base_node import DiagLevel, ParamSpec, TseNode
from tse_bringup.lab_result import (LAB_RESULT_TOPIC, MELT_INDEX_STD_TOPIC, MELT_INDEX_TOPIC,
                                    SOFT_SENSOR_STATUS_TOPIC, VISCOSITY_TOPIC)
from tse_bringup.node_main import run_node
from tse_bringup.qos import (LATCHED_QOS, MEASUREMENT_PUB_QOS, MEASUREMENT_SUB_QOS,
                             STREAM_SUB_QOS)
from tse_mpc.soft_sensor import (DEFAULT_SOFT_SENSOR_FILE, load_process_model,
                                 load_soft_sensor_file, SoftSensor, SoftSensorEstimate,
                                 SoftSensorSettings, TickAverager)

__all__ = ['SoftSensorNode', 'main', 'settings_from', 'BIAS_TOPIC']

#: The lab bias of the soft sensor (``std_msgs/Float64``, ln units).
BIAS_TOPIC = 'quality/melt_index/bias'

_BANDS = (('tm', 'T_m', 'degC', 100.0, 350.0, -50.0, 1000.0),
          ('pm', 'P_m', 'psi', 0.0, 5000.0, -100.0, 20000.0),
          ('n', 'screw speed N', 'rpm', 1.0, 1200.0, 0.001, 5000.0),
          ('f', 'feed rate F', 'kg/h', 0.05, 100.0, 0.0001, 1000.0))


def settings_from(p: dict[str, Any]) -> SoftSensorSettings:
    """``SoftSensorSettings`` of the parameter set ``p`` (raises ValueError)."""
    return SoftSensorSettings(
        bias_gain=p['bias_gain'], outlier_limit_ln=p['outlier_limit_ln'],
        stale_timeout_s=p['stale_timeout_s'], history_s=p['history_s'],
        hold_sigma_growth_per_min=p['hold_sigma_growth_per_min'],
        residual_filter_tau_s=p['residual_filter_tau_s'], warmup_s=p['warmup_s'],
        plausible_min=tuple(p[f'{k}_plausible_min'] for k, *_ in _BANDS),
        plausible_max=tuple(p[f'{k}_plausible_max'] for k, *_ in _BANDS))


def _specs() -> list[ParamSpec]:
    specs = [
        ParamSpec('soft_sensor_file', DEFAULT_SOFT_SENSOR_FILE, 'tse-soft-sensor/1 file '
                  '(shipped name or path); the shipped one was fitted on a simulated '
                  'training day (bench/bench_soft_sensor.py)', read_only=True),
        ParamSpec('model_file', '', "tse-model/1 process model ('thesis_ch6' or a path); "
                  'empty = the one the soft-sensor file names', read_only=True),
        ParamSpec('ts_s', 1.0, 'soft-sensor tick (ROS time); must equal the file\'s', 's',
                  0.05, 60.0, read_only=True),
        ParamSpec('bias_gain', 0.5, 'share of a lab error taken into the bias', '', 0.0, 1.0),
        ParamSpec('outlier_limit_ln', 0.25, 'a lab error |ln MI_lab - estimate| above this is '
                  'rejected', 'ln units', 0.001, 10.0),
        ParamSpec('stale_timeout_s', 3.0, 'an input older than this holds the estimate', 's',
                  0.05, 600.0),
        ParamSpec('history_s', 7200.0, 'estimate history for aligning lab results to their '
                  'sample window (lab delay + container + margin)', 's', 60.0, 86400.0,
                  read_only=True),
        ParamSpec('hold_sigma_growth_per_min', 0.02, 'growth of the 1-sigma during a hold',
                  'ln units/min', 0.0, 10.0),
        ParamSpec('residual_filter_tau_s', 10.0, 'first-order filter of the residuals of the '
                  'published estimate (0 = none)', 's', 0.0, 3600.0),
        ParamSpec('warmup_s', 300.0, 'estimates flagged (warmup) for this long after the '
                  'process model starts', 's', 0.0, 7200.0),
    ]
    for key, label, unit, lo, hi, rmin, rmax in _BANDS:
        specs.append(ParamSpec(f'{key}_plausible_min', lo, f'lowest plausible {label}', unit,
                               rmin, rmax))
        specs.append(ParamSpec(f'{key}_plausible_max', hi, f'highest plausible {label}', unit,
                               rmin, rmax))
    for key, default, what in (
            ('melt_temperature_topic', 'die/melt_temperature', 'T_m input (every sample)'),
            ('melt_pressure_topic', 'die/melt_pressure', 'P_m input, raw (every sample)'),
            ('screw_speed_topic', 'drive/screw_speed', 'measured screw speed input'),
            ('feed_rate_topic', 'feeder/feed_rate', 'measured feed rate input'),
            ('lab_result_topic', LAB_RESULT_TOPIC, 'lab results (Float64MultiArray)'),
            ('melt_index_topic', MELT_INDEX_TOPIC, 'melt index estimate output'),
            ('melt_index_std_topic', MELT_INDEX_STD_TOPIC, 'its 1-sigma output'),
            ('viscosity_topic', VISCOSITY_TOPIC, 'viscosity estimate output'),
            ('bias_topic', BIAS_TOPIC, 'lab bias output (ln units)'),
            ('status_topic', SOFT_SENSOR_STATUS_TOPIC, 'status output (String)')):
        specs.append(ParamSpec(key, default, f'topic: {what}', read_only=True))
    return specs


class SoftSensorNode(TseNode):
    """The ``soft_sensor`` node."""

    def __init__(self, **kwargs: Any) -> None:
        self.sensor: SoftSensor | None = None
        super().__init__('soft_sensor', param_specs=_specs(), **kwargs)
        p = self.params
        reason = self.validate_parameters(p)
        if reason:
            raise ValueError(reason)
        try:
            model = load_soft_sensor_file(p['soft_sensor_file'])
            process = load_process_model(model, p['model_file'])
        except FileNotFoundError as exc:
            raise ValueError(str(exc)) from None
        self.sensor = SoftSensor(model, process, settings_from(p), ts_s=p['ts_s'])
        self._tm, self._pm = TickAverager(), TickAverager()
        self._latest: dict[str, tuple[float, float]] = {}
        self.last: SoftSensorEstimate | None = None
        self.ticks = 0
        self._pubs = {key: self.create_publisher(Float64, p[f'{key}_topic'],
                                                 MEASUREMENT_PUB_QOS)
                      for key in ('melt_index', 'melt_index_std', 'bias')}
        if model.viscosity is not None:
            self._pubs['viscosity'] = self.create_publisher(Float64, p['viscosity_topic'],
                                                            MEASUREMENT_PUB_QOS)
        self._status_pub = self.create_publisher(String, p['status_topic'], 10)
        self.create_subscription(Float64, p['melt_temperature_topic'],
                                 lambda m: self._tm.add(m.data, self.now_s()), STREAM_SUB_QOS)
        self.create_subscription(Float64, p['melt_pressure_topic'],
                                 lambda m: self._pm.add(m.data, self.now_s()), STREAM_SUB_QOS)
        for key in ('screw_speed', 'feed_rate'):
            self.create_subscription(Float64, p[f'{key}_topic'],
                                     lambda m, k=key: self._on_input(k, m),
                                     MEASUREMENT_SUB_QOS)
        self.create_subscription(Float64MultiArray, p['lab_result_topic'], self._on_lab,
                                 LATCHED_QOS)
        self.create_service(Trigger, '~/reset_bias', self._on_reset_bias)
        c = model.melt_index.coefficients
        self.get_logger().info(
            f'soft sensor {model.name} on process model {process.name}: ln MI = {c[0]:.4g} '
            f'{c[1]:+.4g} r_T {c[2]:+.4g} r_P (+ bias), {model.melt_index.samples} lab '
            f'samples, R^2 {model.melt_index.r_squared:.3f}; tick {self.sensor.ts_s:g} s')
        self._timer = self.create_timer(p['ts_s'], self._on_tick)

    def now_s(self) -> float:
        """ROS time (sim time under ``use_sim_time``), s."""
        return self.get_clock().now().nanoseconds * 1e-9

    # -- parameters ---------------------------------------------------------------------
    def validate_parameters(self, proposed: dict[str, Any]) -> str | None:
        try:
            settings_from(proposed)
        except ValueError as exc:
            return str(exc)
        return None

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if self.sensor is not None:
            self.sensor.update_settings(settings_from(self.params))
            self.get_logger().info(f'settings changed: {sorted(changed)}')

    # -- inputs -------------------------------------------------------------------------
    def _on_input(self, key: str, msg: Float64) -> None:
        self._latest[key] = (float(msg.data), self.now_s())

    def _on_lab(self, msg: Float64MultiArray) -> None:
        upd = self.sensor.apply_lab_array(list(msg.data))
        if upd.accepted:
            r = upd.result
            self.get_logger().info(
                f'lab result [{r.sample_start_s:.1f}, {r.sample_end_s:.1f}] s, MI '
                f'{r.melt_index_g_10min:.4g}: error {upd.error_ln:+.4f} ln, bias '
                f'{upd.bias_before:+.4f} -> {upd.bias_after:+.4f}')
        else:
            self.get_logger().warn(f'lab result rejected ({upd.kind}): {upd.reason}')

    def _on_reset_bias(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        old = self.sensor.reset_bias()
        res.success, res.message = True, f'bias {old:+.6g} -> 0 (ln units)'
        self.get_logger().info(f'reset_bias: {res.message}')
        return res

    # -- the tick -----------------------------------------------------------------------
    def _on_tick(self) -> None:
        now = self.now_s()
        tm, tm_st = self._tm.take()
        pm, pm_st = self._pm.take()
        n, n_st = self._latest.get('screw_speed', (math.nan, None))
        f, f_st = self._latest.get('feed_rate', (math.nan, None))
        est = self.sensor.step(now, [tm, pm, n, f], [tm_st, pm_st, n_st, f_st])
        self.last = est
        self.ticks += 1
        if math.isfinite(est.melt_index):
            self._pubs['melt_index'].publish(Float64(data=est.melt_index))
            self._pubs['melt_index_std'].publish(Float64(data=est.melt_index_std))
            if 'viscosity' in self._pubs and math.isfinite(est.viscosity):
                self._pubs['viscosity'].publish(Float64(data=est.viscosity))
        self._pubs['bias'].publish(Float64(data=est.bias))
        self._status_pub.publish(String(data=est.status))
        kind = est.status.split(':')[0]
        if kind != 'ok':
            self.log_once(f'status:{kind}', f'soft sensor: {est.status}')
        for other in ('hold', 'warmup', 'suspect'):
            if other != kind:
                self.end_episode(f'status:{other}', f'soft sensor: {other} cleared')

    # -- diagnostics --------------------------------------------------------------------
    def diagnostics(self):
        s = self.sensor
        values: dict[str, Any] = {'soft_sensor': s.model.name,
                                  'process_model': s.model.process_model_name,
                                  'ticks': self.ticks, 'bias_ln': s.bias}
        values.update(s.counters())
        est = self.last
        if est is None:
            return [self.make_status(DiagLevel.WARN, 'no tick yet', values)]
        values.update({'melt_index_g_10min': est.melt_index,
                       'melt_index_std_g_10min': est.melt_index_std, 'sigma_ln': est.sigma_ln,
                       'viscosity_pa_s': est.viscosity,
                       'residual_tm_c': est.residuals.r_tm, 'residual_pm_psi': est.residuals.r_pm,
                       'model_tm_c': est.residuals.model_tm,
                       'model_pm_psi': est.residuals.model_pm, 'hold_s': est.hold_s,
                       'status': est.status})
        upd = s.last_update
        if upd is not None and upd.accepted:
            values['last_lab_error_ln'] = upd.error_ln
        level = DiagLevel.OK if est.status == 'ok' else DiagLevel.WARN
        return [self.make_status(level, est.status, values)]


def main(args=None) -> int:
    return run_node(SoftSensorNode, args)


if __name__ == '__main__':
    sys.exit(main())
