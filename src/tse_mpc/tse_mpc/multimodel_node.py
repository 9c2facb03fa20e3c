"""ROS plumbing shared by the multimodel controller nodes (T_m by N, thesis ch. 7).

:class:`MultimodelControllerNode` is the base of ``npi_controller``
(:mod:`tse_mpc.npi_node`) and ``nmpc_controller`` (:mod:`tse_mpc.nmpc_node`): parameters
(:func:`common_specs`), topics, services, the freshness and plausibility of the inputs, the
actuator supervision and the diagnostics. The per-tick logic (AUTO/MANUAL, the controller
sample, the ramped command) is :class:`tse_mpc.multimodel_loop.MultimodelLoop`, the same code
the pure-Python closed loop (:mod:`tse_mpc.closed_loop`) runs; a subclass supplies the
controller (:meth:`MultimodelControllerNode.make_controller`).

Topics (relative; namespace ``/tse``)
    Subscribed (``std_msgs/Float64`` unless said): ``measurement_topic`` (default
    ``die/melt_temperature``, degC), ``speed_topic`` (``drive/screw_speed``, rpm: compared
    with the command), ``screw_speed_setpoint_topic`` (``drive/screw_speed/setpoint``, the
    drive's read-back of the set-point it holds: the bumpless start), ``drive/screw_speed/
    command`` (the operator's command in MANUAL, also a start; a foreign writer's in AUTO),
    ``weights_topic`` (``scheduler/weights``,
    ``std_msgs/Float64MultiArray`` labelled with the regime names; matched by name).
    Published: ``drive/screw_speed/command`` (rpm) in AUTO only, ramped every
    ``publish_period_s`` towards the controller's latest command within the rate limit (the
    actuator never jumps): each value that moved, an unchanged one again every
    ``command_refresh_s`` (a bridge's command watchdog stays fed). The feed rate is not
    touched (F stays at its set-point). ``<node name>/step_time`` (ms): the compute time of
    every controller step that computed a move (wall clock; what a scenario report takes
    percentiles of);
    ``<node name>/step_cpu_time`` (ms): the CPU time of the control thread over the same step
    (the n-MPC; the difference is time spent waiting for a core).
    ``<node name>/status`` (``std_msgs/String``): ``status`` or ``status: message`` at every
    controller tick, in MANUAL too (a run checks its steps on it, like ``mpc/status``).

Services
    ``~/enable`` (``std_srvs/SetBool``): true = AUTO (bumpless from the set-point the drive
    holds, never the measured speed), false = MANUAL (no command published; the controller
    tracks the applied speed). ``~/reset`` (``std_srvs/Trigger``): clear the T_m checks'
    timers and latches (the operator confirms a T_m after an implausible jump).

Safety
    T_m or N older than ``stale_timeout_s``, NaN, or outside ``tm_plausible_*``: the command
    is held (WARN), for longer than ``fault_timeout_s`` it is an ERROR; weights older than
    ``weights_timeout_s`` or labelled with other regimes: held (WARN); a frozen T_m or one
    that jumped faster than ``tm_max_rate_c_s`` is invalid the same way. Bounds and rate
    limits (``screw_speed.*``, live, only inside the read-only ``envelope.screw_speed.*``)
    apply to every command; a tightening below the command is accepted and the command
    returns at the rate limit. A drive that does not follow its command (``actuator_check.
    screw_speed.*``) drops AUTO to tracking (ERROR, no command) until ``~/enable true``; a
    foreign command in AUTO is an ERROR ``foreign_writer``.

Parameters (common)
    ``model_file`` (read-only, ``thesis_ch7``), ``ts_s`` (read-only, 4 s),
    ``setpoint.melt_temperature`` (live, degC; 0 = hold the first valid T_m), ``start_auto``
    (read-only), the topics (read-only), the timeouts, ``screw_speed.min_rpm/max_rpm/
    rate_rpm_s`` (live), ``tm_plausible_min/max`` (live), the T_m checks ``tm_*`` (live),
    ``publish_period_s``, ``command_refresh_s`` (read-only).
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np
from rclpy.parameter import Parameter
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger

from tse_bringup.base_node import DiagLevel, ParamSpec, TseNode, scheduling_specs
from tse_bringup.realtime import MAX_PRIORITY, FifoWhile
from tse_bringup.qos import MEASUREMENT_SUB_QOS
from tse_mpc.actuator_channel import (SCREW_SPEED, ActuatorChannel, actuator_specs,
                                      live_limits_reason)
from tse_mpc.loop_controllers import LoopController
from tse_mpc.measurement_guard import SignalChecks
from tse_mpc.multimodel import MultimodelSpec, load_multimodel
from tse_mpc.multimodel_loop import MultimodelLoop
from tse_mpc.npi_control import SpeedLimits
from tse_mpc.signal_check_params import MELT_TEMPERATURE

__all__ = ['MultimodelControllerNode', 'common_specs', 'map_weights', 'speed_limits']


def _setpoint_reason(value: float) -> str | None:
    if value != 0.0 and not 100.0 <= value <= 350.0:
        return (f'setpoint.melt_temperature={value} degC: must be 0 (hold the first T_m) or in '
                '[100, 350] degC')
    return None


def common_specs() -> list[ParamSpec]:
    """Parameters shared by the n-PI and n-MPC nodes."""
    return actuator_specs((SCREW_SPEED,)) + [*scheduling_specs(),
        ParamSpec('model_file', 'thesis_ch7', "tse-multimodel/1 file ('thesis_ch7' or a path)",
                  read_only=True),
        ParamSpec('ts_s', 4.0, 'controller sample time', 's', 0.1, 60.0, read_only=True),
        ParamSpec('setpoint.melt_temperature', 0.0, 'T_m set-point (0: hold the first valid '
                  'T_m)', 'degC', 0.0, 350.0, validator=_setpoint_reason),
        ParamSpec('start_auto', False, 'start in AUTO (else MANUAL until ~/enable)',
                  read_only=True),
        ParamSpec('measurement_topic', 'die/melt_temperature', 'controlled variable topic',
                  read_only=True),
        ParamSpec('speed_topic', 'drive/screw_speed', 'measured screw speed topic',
                  read_only=True),
        ParamSpec('weights_topic', 'scheduler/weights', 'scheduler weights topic '
                  '(Float64MultiArray, labelled)', read_only=True),
        ParamSpec('stale_timeout_s', 2.0, 'T_m or N older than this is stale', 's', 0.05,
                  600.0),
        ParamSpec('weights_timeout_s', 2.0, 'weights older than this are stale', 's', 0.05,
                  600.0),
        ParamSpec('fault_timeout_s', 10.0, 'invalid T_m for longer than this is an ERROR', 's',
                  0.0, 3600.0),
        ParamSpec('tm_plausible_min', 100.0, 'lowest plausible T_m', 'degC', 0.0, 1000.0),
        ParamSpec('tm_plausible_max', 350.0, 'highest plausible T_m', 'degC', 0.0, 1000.0),
        *MELT_TEMPERATURE.specs(),
        ParamSpec('screw_speed.min_rpm', 95.0, 'lowest screw-speed command', 'rpm', 0.0,
                  1200.0),
        ParamSpec('screw_speed.max_rpm', 165.0, 'highest screw-speed command', 'rpm', 0.0,
                  1200.0),
        ParamSpec('screw_speed.rate_rpm_s', 5.0, 'largest |dN/dt| of the command', 'rpm/s',
                  0.01, 100.0),
        ParamSpec('publish_period_s', 0.1, 'command publication period (ramped)', 's', 0.01,
                  10.0, read_only=True),
        ParamSpec('step_priority', 0, 'SCHED_FIFO priority of the executor thread while it '
                  'computes a control step only, the normal policy between steps (0: off; '
                  'needs CAP_SYS_NICE or an rtprio limit, else a warning and off)', '', 0,
                  MAX_PRIORITY, read_only=True),
        ParamSpec('command_refresh_s', 1.0, 'an unchanged command is sent again after this '
                  '(keep below the bridge\'s watchdog_timeout_s, 3 s shipped)', 's', 0.01,
                  10.0, read_only=True),
    ]


def speed_limits(p: dict[str, Any]) -> SpeedLimits:
    """The screw-speed bounds and rate limit of a multimodel node's parameters."""
    return SpeedLimits(p['screw_speed.min_rpm'], p['screw_speed.max_rpm'],
                       p['screw_speed.rate_rpm_s'])


def map_weights(msg: Float64MultiArray, names: tuple[str, ...]) -> tuple[np.ndarray | None, str]:
    """Reorder a labelled weights message to ``names``; ``(None, reason)`` when it does not fit.

    The layout label is the comma-separated regime names of the scheduler
    (:func:`tse_mpc.scheduler_node.weights_message`).
    """
    if not msg.layout.dim:
        return None, 'weights message has no layout (no regime labels)'
    labels = [s.strip() for s in msg.layout.dim[0].label.split(',')]
    data = np.asarray(msg.data, dtype=float)
    if len(labels) != data.size:
        return None, f'weights message: {len(labels)} labels for {data.size} values'
    missing = [n for n in names if n not in labels]
    if missing or len(labels) != len(names):
        return None, (f'weights labelled {labels} do not match the controller regimes '
                      f'{list(names)}')
    return data[[labels.index(n) for n in names]], ''


class MultimodelControllerNode(TseNode):
    """Plumbing of a multimodel controller node (subclasses supply the controller).

    Subclasses implement :meth:`make_controller` and may extend
    :meth:`on_parameters_changed` for their own parameters.
    """

    def __init__(self, node_name: str, extra_specs: list[ParamSpec], **kwargs: Any) -> None:
        super().__init__(node_name, param_specs=common_specs() + extra_specs, **kwargs)
        p = self.params
        reason = self.validate_parameters(p)
        if reason:
            raise ValueError(reason)
        self.spec: MultimodelSpec = load_multimodel(p['model_file'])
        self._y: float | None = None
        self._t_y: float | None = None
        self._n: float | None = None
        self._t_n: float | None = None
        self._h: np.ndarray | None = None
        self._t_h: float | None = None
        self._h_reason = 'no weights yet'
        self.tracking: str | None = None      # why AUTO dropped to tracking (until ~/enable)
        self.level, self.status, self.message = DiagLevel.WARN, 'waiting', 'no data yet'
        self.details: dict[str, Any] = {}
        self.steps = 0
        limits = self._limits(p)
        self.loop = MultimodelLoop(self.make_controller(limits), limits)
        self.actuator = ActuatorChannel(self, SCREW_SPEED, lambda: self.loop.auto)
        self.create_subscription(Float64, p['measurement_topic'], self._on_y,
                                 MEASUREMENT_SUB_QOS)
        self.create_subscription(Float64, p['speed_topic'], self._on_n, MEASUREMENT_SUB_QOS)
        self.create_subscription(Float64MultiArray, p['weights_topic'], self._on_h,
                                 MEASUREMENT_SUB_QOS)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self._step_time_pub = self.create_publisher(Float64, f'{self.get_name()}/step_time', 10)
        self._step_cpu_pub = self.create_publisher(Float64, f'{self.get_name()}/step_cpu_time',
                                                   10)
        self._status_pub = self.create_publisher(String, f'{self.get_name()}/status', 10)
        self._want_auto = bool(p['start_auto'])
        self._control_timer = self.create_timer(p['ts_s'], self._on_control)
        self._publish_timer = self.create_timer(p['publish_period_s'], self._on_publish)
        self.apply_realtime_priority()
        self._step_fifo = FifoWhile(p['step_priority'])
        self.log_scheduling(self._step_fifo.outcome, granted=self._step_fifo.outcome.realtime)

    # -- subclass interface -----------------------------------------------------------------
    def make_controller(self, limits: SpeedLimits) -> LoopController:
        """The controller from the parameters and :attr:`spec`, within ``limits``."""
        raise NotImplementedError

    @property
    def limits(self) -> SpeedLimits:
        """The screw-speed bounds and rate limit in force."""
        return self.loop.limits

    def regime_names(self) -> tuple[str, ...]:
        """Regimes whose weights the controller takes, in its order."""
        return self.loop.names

    def tm_checks(self) -> SignalChecks:
        """The flat-line and rate-of-change checks of T_m from the parameters."""
        return MELT_TEMPERATURE.checks(self.params)

    def _on_reset(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        self.loop.controller.reset()
        res.success = True
        res.message = ('measurement checks reset: the next T_m is accepted as it is (clears '
                       'a jump latch)')
        self.get_logger().info(f'reset: {res.message}')
        return res

    # -- parameters -------------------------------------------------------------------------
    @staticmethod
    def _limits(p: dict[str, Any]) -> SpeedLimits:
        return speed_limits(p)

    def validate_parameters(self, proposed: dict[str, Any]) -> str | None:
        try:
            self._limits(proposed)
        except ValueError as exc:
            return f'screw_speed limits: {exc}'
        if proposed['tm_plausible_min'] >= proposed['tm_plausible_max']:
            return 'tm_plausible_min must be below tm_plausible_max'
        sp = proposed['setpoint.melt_temperature']
        if sp != 0.0 and not proposed['tm_plausible_min'] <= sp <= proposed['tm_plausible_max']:
            return (f'setpoint.melt_temperature={sp} degC lies outside the plausible T_m range '
                    f'[{proposed["tm_plausible_min"]}, {proposed["tm_plausible_max"]}]')
        return live_limits_reason(SCREW_SPEED, proposed)

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        self.actuator.apply_parameters(self.params)
        if any(k.startswith('screw_speed.') for k in changed):
            self.loop.set_limits(self._limits(self.params))
            self.get_logger().info(
                f'screw-speed limits now [{self.limits.u_min_rpm}, {self.limits.u_max_rpm}] '
                f'rpm, {self.limits.rate_rpm_s} rpm/s')
        if 'setpoint.melt_temperature' in changed:
            self.get_logger().info(
                f'T_m set-point {changed["setpoint.melt_temperature"]:.3f} degC')

    # -- inputs -----------------------------------------------------------------------------
    def now_s(self) -> float:
        """ROS time (sim time under ``use_sim_time``), s."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_y(self, msg: Float64) -> None:
        self._y, self._t_y = float(msg.data), self.now_s()

    def _on_n(self, msg: Float64) -> None:
        self._n, self._t_n = float(msg.data), self.now_s()

    def _on_h(self, msg: Float64MultiArray) -> None:
        h, reason = map_weights(msg, self.regime_names())
        self._h, self._h_reason = h, reason
        self._t_h = self.now_s() if h is not None else None

    def _on_enable(self, req: SetBool.Request, res: SetBool.Response) -> SetBool.Response:
        if req.data and not self.loop.auto:
            u, source = self.actuator.reference()
            if u is None:
                res.success, res.message = False, f'{source}: staying in MANUAL'
            elif self.actuator.not_following:
                res.success = False
                res.message = f'{self.actuator.not_following}: staying in MANUAL'
            elif self._valid_y() is None:
                res.success, res.message = False, 'no valid T_m yet: staying in MANUAL'
            else:
                self._go_auto(u)
                res.success, res.message = True, f'AUTO from {u:.2f} rpm ({source})'
        elif not req.data and (self.loop.auto or self.tracking):
            self.loop.disengage()
            self.tracking = None
            self.actuator.restart()
            self.status, self.message = 'manual', 'switched to MANUAL'
            res.success, res.message = True, 'MANUAL'
        else:
            res.success, res.message = True, 'already ' + ('AUTO' if self.loop.auto
                                                           else 'MANUAL')
        return self.log_answer(f'enable={req.data}', res)

    # -- helpers ----------------------------------------------------------------------------
    def fresh(self, value: float | None, t: float | None, timeout: float) -> float | None:
        """``value`` when received within ``timeout`` and finite, else None."""
        if value is None or t is None or self.now_s() - t > timeout or not math.isfinite(value):
            return None
        return value

    def _applied(self) -> float | None:
        """The command the actuator holds (read-back set-point or last command sent), never
        the measured speed (the ZSK-25 drive turns about 1 rpm above its command)."""
        return self.actuator.reference()[0]

    def measured_speed(self) -> float:
        """Fresh measured screw speed (rpm), NaN when stale or missing."""
        n = self.fresh(self._n, self._t_n, self.params['stale_timeout_s'])
        return math.nan if n is None else n

    def current_weights(self) -> np.ndarray | None:
        """Weights if fresh and well-labelled (always [1] for a single regime)."""
        if len(self.regime_names()) == 1:
            return np.ones(1)
        if self._h is None or self._t_h is None:
            return None
        if self.now_s() - self._t_h > self.params['weights_timeout_s']:
            self._h_reason = f'weights stale (> {self.params["weights_timeout_s"]} s)'
            return None
        return self._h

    def weights_reason(self) -> str:
        """Why the weights are not usable."""
        return self._h_reason

    def _current_setpoint(self) -> float | None:
        """The T_m set-point (degC), None while it is 0 (not taken yet)."""
        sp = self.params['setpoint.melt_temperature']
        return None if sp == 0.0 else sp

    def _go_auto(self, u: float) -> None:
        self.loop.engage(self.now_s(), self._valid_y(), self._valid_y_or_nan(), u,
                         self.current_weights(), self._current_setpoint(),
                         self.measured_speed())
        self.tracking = None
        self.actuator.restart()
        self.status, self.message = 'auto', f'AUTO from {u:.2f} rpm'

    def _valid_y(self) -> float | None:
        y = self.fresh(self._y, self._t_y, self.params['stale_timeout_s'])
        p = self.params
        if y is None or not p['tm_plausible_min'] <= y <= p['tm_plausible_max']:
            return None
        return y

    def _valid_y_or_nan(self) -> float:
        y = self.fresh(self._y, self._t_y, self.params['stale_timeout_s'])
        return math.nan if y is None else y

    def _setpoint(self, y: float | None) -> float | None:
        sp = self.params['setpoint.melt_temperature']
        if sp == 0.0:
            if y is None:
                return None
            self.set_parameters([Parameter('setpoint.melt_temperature', value=float(y))])
            self.get_logger().info(f'set-point taken from the measured T_m: {y:.3f} degC')
            return float(y)
        return sp

    # -- timers -----------------------------------------------------------------------------
    def _on_control(self) -> None:
        try:
            self._control_tick()
        finally:
            text = self.status + (f': {self.message}' if self.message else '')
            self._status_pub.publish(String(data=text))

    def _control_tick(self) -> None:
        now = self.now_s()
        y_valid = self._valid_y()
        r = self._setpoint(y_valid)
        h = self.current_weights()
        loop = self.loop
        if not loop.initialised:
            u = self._applied()
            if u is None or y_valid is None:
                self.level, self.status = DiagLevel.WARN, 'waiting'
                self.message = 'waiting for valid T_m and screw speed'
                return
            loop.initialise(y_valid, u)
            if self._want_auto:
                self._want_auto = False
                self._go_auto(u)
                return
        if not loop.auto:
            u = self._applied()
            if u is not None:
                loop.track(now, self._valid_y_or_nan(), u, h, self._current_setpoint(),
                           self.measured_speed())
            if self.tracking:
                self.level, self.status = DiagLevel.ERROR, 'tracking'
                self.message = (f'tracking the actuator: {self.tracking}; ~/enable true to '
                                'resume')
            else:
                self.level, self.status = DiagLevel.OK, 'manual'
                self.message = 'MANUAL: tracking the applied speed'
            return
        if r is None:
            self.level, self.status, self.message = DiagLevel.WARN, 'waiting', 'no set-point'
            return
        with self._step_fifo:
            res = loop.control(now, self._valid_y_or_nan(), r, h, self.measured_speed(),
                               self.weights_reason())
        if res.details is not None:
            self.details = res.details
        if math.isfinite(res.step_time_s):
            self._step_time_pub.publish(Float64(data=1e3 * res.step_time_s))
        if math.isfinite(res.step_cpu_time_s):
            self._step_cpu_pub.publish(Float64(data=1e3 * res.step_cpu_time_s))
        level, status, message = int(res.level), res.status, res.message
        foreign = self.actuator.foreign_alarm()
        if foreign and level < DiagLevel.ERROR:
            level, status, message = DiagLevel.ERROR, 'foreign_writer', foreign
        self.level, self.status, self.message = level, status, message
        self.steps += 1
        if level >= DiagLevel.WARN and message:
            self.log_once(f'status:{status}', f'{status}: {message}')
        else:
            for key in ('hold_measurement', 'hold_weights', 'hold_solver', 'degraded',
                        'returning', 'foreign_writer'):
                self.end_episode(f'status:{key}', f'{key} cleared')

    def _on_publish(self) -> None:
        measured = self.fresh(self._n, self._t_n, self.params['stale_timeout_s'])
        if not self.loop.auto:
            self.actuator.check(self._applied(), measured)
            return
        why = self.actuator.check(self.loop.output, measured)
        if why:
            self._drop_to_tracking(why)
            return
        now = self.now_s()
        out = self.loop.ramp(self.params['publish_period_s'], now)
        if out is not None and self.loop.send_due(out, now, self.params['command_refresh_s']):
            self.actuator.publish(out)

    def _drop_to_tracking(self, why: str) -> None:
        """The drive does not follow: MANUAL with an ERROR until ~/enable (no wind-up)."""
        self.loop.disengage()
        self.tracking = why        # the monitor keeps its 'not following' until it follows
        self.level, self.status = DiagLevel.ERROR, 'tracking'
        self.message = f'tracking the actuator: {why}; ~/enable true to resume'
        self.get_logger().error(f'AUTO -> tracking (MANUAL, no command sent): {why}')

    # -- diagnostics ------------------------------------------------------------------------
    def diagnostics(self):
        values: dict[str, Any] = {'mode': 'auto' if self.loop.auto else 'manual',
                                  'status': self.status, 'steps': self.steps,
                                  'setpoint_c': self.params['setpoint.melt_temperature']}
        if self.loop.target is not None:
            values['command_target_rpm'] = self.loop.target
        if self.loop.output is not None:
            values['command_published_rpm'] = self.loop.output
        if self._y is not None:
            values['melt_temperature_c'] = self._y
        h = self.current_weights()
        if h is not None:
            values.update({f'h.{n}': float(v) for n, v in zip(self.regime_names(), h)})
        else:
            values['weights'] = self.weights_reason()
        values.update(self.details)
        values.update(self.actuator.values())
        return [self.make_status(int(self.level), self.message or self.status, values)]
