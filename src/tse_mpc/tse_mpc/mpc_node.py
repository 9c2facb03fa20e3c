"""ROS 2 node ``mpc``: the offset-free 2x2 MPC of thesis ch. 6 (T_m, P_m by N, F).

Also home of :class:`ControllerNodeBase`, the plumbing shared with ``pi_controller``
(:mod:`tse_mpc.pi_node`): a thin adapter around a controller with the
``step(measurement, time_s, measured_inputs) -> ControlMove`` verb.

Topics (relative; namespace ``/tse``; ``std_msgs/Float64`` unless said)
    Subscribed: ``melt_temperature_topic`` (``die/melt_temperature``, degC: the thesis leaves
    T_m unfiltered), ``melt_pressure_topic`` (``die/melt_pressure/filtered``, psi, from
    ``ewma_filter``), ``screw_speed_topic`` (``drive/screw_speed``, rpm) and
    ``feed_rate_topic`` (``feeder/feed_rate``, kg/h): the measured inputs, used in MANUAL as
    the applied inputs of the estimator and compared in AUTO with the commands;
    ``drive/screw_speed/setpoint`` and ``feeder/feed_rate/setpoint`` (the actuators'
    read-back of the set-point they hold: the bumpless start) and the node's own command
    topics (the operator's command in MANUAL; a foreign writer's in AUTO).
    Published every ``ts_s`` of ROS time (so ``use_sim_time`` works): in AUTO
    ``drive/screw_speed/command`` (rpm) and ``feeder/feed_rate/command`` (kg/h), always inside
    the bounds and rate limits; ``mpc/predicted_outputs`` and ``mpc/planned_moves``
    (``std_msgs/Float64MultiArray``, layout ``[step (P) x 'melt_temperature,melt_pressure']``
    and ``[move (M) x 'screw_speed,feed_rate']``, engineering units), ``mpc/solve_time`` (ms,
    QP only) and ``mpc/status`` (``std_msgs/String``, ``'<status>'`` or
    ``'<status>: <reason>'``; status is ok, manual, waiting, degraded, hold_measurement,
    hold_solver, returning, tracking or foreign_writer).

Services
    ``~/enable`` (``std_srvs/SetBool``): true = AUTO, bumpless from the commands the
    actuators hold (their fresh read-back set-point, else the last command seen on the
    command topic; never a measurement); refused with a reason when one is unknown, outside
    the bounds, an actuator does not follow it, the measured inputs are stale, or a
    measurement fault is active. false = MANUAL. ``~/reset`` (``std_srvs/Trigger``):
    re-initialise the estimator from the next valid measurement and clear the measurement
    latches (a T_m the operator confirms after an implausible jump).

Safety
    A controlled variable older than ``stale_timeout_s``, NaN, outside its plausibility band,
    frozen (``*_flatline_*``) or arrived through an impossible jump (``*_max_rate_*``, latched
    until it returns or ``~/reset``) is predicted through; for longer than ``fault_timeout_s``
    the inputs are held and the status is an ERROR until it is valid again (then bumpless
    resume). In AUTO each actuator must follow its command (through its lag, plus its learnt
    offset, within ``actuator_check.*``): a tripped drive, a stalled feeder or a winning
    second writer drops the node to tracking (MANUAL, no command, estimator on the measured
    inputs, ERROR) until ``~/enable true``. A command on its command topics that the node did
    not send, in AUTO, is an ERROR ``foreign_writer`` naming the writers. The live limits
    ``screw_speed.*`` and ``feed_rate.*`` may move only inside the read-only engineering
    envelope ``envelope.*`` (machine data); a tightening below the current command is always
    accepted and the command returns inside at the rate limit (status ``returning``).

Parameters
    Read-only: ``model_file``, ``ts_s``, ``prediction_horizon``, ``control_horizon``,
    ``realisation`` (``check`` | ``reduce``), ``start_auto``, the topics.
    Live: ``setpoint.melt_temperature`` (degC), ``setpoint.melt_pressure`` (psi),
    ``weights.*``, ``screw_speed.*``, ``feed_rate.*``, ``soft.*`` (0 = no bound),
    ``reference_time_constant.*``, ``setpoint_filter.*`` (a filter on set-point changes
    only), ``estimator.*``, the plausibility bands and timeouts.
    Defaults are the robust tuning, chosen on the model-mismatch set (bench/bench_mismatch.py:
    every tm_step, pm_step and pp_disturbance target on every plant of the set): model
    ``thesis_ch6_coupled``, P = 300, M = 1, Q = diag(3, 0.05), R = diag(0.001, 0.1) on
    [u1 = N^1.8, F], a 120 s filter on T_m set-point changes; N 110-170 rpm at 5 rpm/s,
    F 2-10 kg/h at 0.1 kg/h/s. The thesis's own tuning (model ``thesis_ch6``, P = 70,
    Q = diag(3, 1), R = diag(0.01, 0.1)) is ``tse_mpc/config/mpc_node.thesis.params.yaml``
    (graph ``closed_loop_mpc``, the ch. 6 reproduction).
"""
from __future__ import annotations

import dataclasses
import math
import sys
from typing import Any

import numpy as np
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String
from std_srvs.srv import SetBool, Trigger

from tse_bringup.base_node import (DiagLevel, ParamSpec, TseNode, parameters_with_defaults,
                                   scheduling_specs)
from tse_bringup.node_main import run_node
from tse_bringup.qos import MEASUREMENT_SUB_QOS
from tse_mpc.actuator_channel import (FEED_RATE, SCREW_SPEED, ActuatorChannel, actuator_specs,
                                      live_limits_reason)
from tse_mpc.control_move import ControlMove, Level, Mode
from tse_mpc.estimator import EstimatorSettings
from tse_mpc.limits import InputLimits
from tse_mpc.measurement_guard import GuardSettings, SignalChecks
from tse_mpc.model_file import load_model_file, ModelSpec
from tse_mpc.signal_check_params import MELT_PRESSURE, MELT_TEMPERATURE
from tse_mpc.mpc_core import MpcController, MpcSettings

__all__ = ['ControllerNodeBase', 'MpcNode', 'MPC_MODEL_FILE', 'main', 'common_specs',
           'labelled_array', 'mpc_specs', 'mpc_parameters', 'mpc_from_parameters']

#: The ``mpc`` node's default model: the thesis's, with the N -> P_m path it drops (eq. 6.6)
#: kept, so that the controller knows a speed move pushes P_m and weighs it.
MPC_MODEL_FILE = 'thesis_ch6_coupled'

OUTPUTS = ('melt_temperature', 'melt_pressure')
INPUTS = ('screw_speed', 'feed_rate')
ACTUATORS = (SCREW_SPEED, FEED_RATE)


def common_specs(model_file: str = 'thesis_ch6') -> list[ParamSpec]:
    """Parameters shared by the ``mpc`` and ``pi_controller`` nodes; ``model_file`` is the
    default model (the ``mpc`` node's is :data:`MPC_MODEL_FILE`)."""
    return actuator_specs(ACTUATORS) + [*scheduling_specs(),
        ParamSpec('model_file', model_file, "tse-model/1 file ('thesis_ch6', "
                  "'thesis_ch6_coupled' or a path)", read_only=True),
        ParamSpec('ts_s', 1.0, 'controller sample time (ROS time)', 's', 0.05, 60.0,
                  read_only=True),
        ParamSpec('start_auto', False, 'go to AUTO as soon as possible (else MANUAL until '
                  '~/enable)', read_only=True),
        ParamSpec('setpoint.melt_temperature', 211.0, 'T_m set-point', 'degC', 100.0, 350.0),
        ParamSpec('setpoint.melt_pressure', 350.0, 'P_m set-point', 'psi', 0.0, 5000.0),
        ParamSpec('melt_temperature_topic', 'die/melt_temperature', 'T_m input topic',
                  read_only=True),
        ParamSpec('melt_pressure_topic', 'die/melt_pressure/filtered', 'P_m input topic '
                  '(EWMA-filtered)', read_only=True),
        ParamSpec('screw_speed_topic', 'drive/screw_speed', 'measured screw speed topic',
                  read_only=True),
        ParamSpec('feed_rate_topic', 'feeder/feed_rate', 'measured feed rate topic',
                  read_only=True),
        ParamSpec('stale_timeout_s', 3.0, 'an input older than this is stale', 's', 0.05,
                  600.0),
        ParamSpec('fault_timeout_s', 5.0, 'a controlled variable invalid for longer than this '
                  'holds the inputs (ERROR)', 's', 0.0, 3600.0),
        ParamSpec('tm_plausible_min', 100.0, 'lowest plausible T_m', 'degC', -50.0, 1000.0),
        ParamSpec('tm_plausible_max', 350.0, 'highest plausible T_m', 'degC', -50.0, 1000.0),
        ParamSpec('pm_plausible_min', 0.0, 'lowest plausible P_m', 'psi', -100.0, 20000.0),
        ParamSpec('pm_plausible_max', 5000.0, 'highest plausible P_m', 'psi', -100.0, 20000.0),
        *MELT_TEMPERATURE.specs(),
        *MELT_PRESSURE.specs(),
        ParamSpec('screw_speed.min_rpm', 110.0, 'lowest screw-speed command', 'rpm', 1.0,
                  1200.0),
        ParamSpec('screw_speed.max_rpm', 170.0, 'highest screw-speed command', 'rpm', 1.0,
                  1200.0),
        ParamSpec('screw_speed.rate_rpm_s', 5.0, 'largest |dN/dt| of the command', 'rpm/s',
                  0.001, 100.0),
        ParamSpec('feed_rate.min_kg_h', 2.0, 'lowest feed-rate command', 'kg/h', 0.0, 100.0),
        ParamSpec('feed_rate.max_kg_h', 10.0, 'highest feed-rate command', 'kg/h', 0.0, 100.0),
        ParamSpec('feed_rate.rate_kg_h_s', 0.1, 'largest |dF/dt| of the command', 'kg/h/s',
                  0.0001, 100.0),
    ]


def labelled_array(values: np.ndarray, row_label: str, col_names: tuple[str, ...]
                   ) -> Float64MultiArray:
    """``Float64MultiArray`` of a (rows, cols) array; dim 1's label names the columns."""
    values = np.atleast_2d(np.asarray(values, dtype=float))
    rows, cols = values.shape
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=row_label, size=rows, stride=rows * cols),
                      MultiArrayDimension(label=','.join(col_names), size=cols, stride=cols)]
    msg.data = values.reshape(-1).tolist()
    return msg


class ControllerNodeBase(TseNode):
    """Plumbing of a T_m/P_m controller node; subclasses build the controller.

    Subclasses implement :meth:`make_controller` and :meth:`apply_settings`, and may
    override :meth:`publish_extras` and :meth:`extra_values`.
    """

    status_topic = 'controller/status'

    #: default ``model_file`` of the node
    default_model_file = 'thesis_ch6'

    def __init__(self, node_name: str, extra_specs: list[ParamSpec], **kwargs: Any) -> None:
        self.controller = None
        super().__init__(node_name, param_specs=common_specs(self.default_model_file)
                         + extra_specs, **kwargs)
        p = self.params
        reason = self.validate_parameters(p)
        if reason:
            raise ValueError(reason)
        try:
            self.spec: ModelSpec = load_model_file(p['model_file'])
        except FileNotFoundError as exc:
            raise ValueError(f'model_file: {exc}') from None
        if self.spec.output_names != OUTPUTS or self.spec.input_names != INPUTS:
            raise ValueError(f'model_file {p["model_file"]!r}: outputs {self.spec.output_names}'
                             f' and inputs {self.spec.input_names}; this node needs '
                             f'{OUTPUTS} and {INPUTS}')
        self.controller = self.make_controller(p)
        self.controller.set_setpoint(self._setpoint(p))
        self._latest: dict[str, tuple[float, float]] = {}
        self._tracking: str | None = None    # why AUTO dropped to tracking (until ~/enable)
        self.actuators = tuple(ActuatorChannel(self, kind, self._is_auto) for kind in ACTUATORS)
        self._status_pub = self.create_publisher(String, self.status_topic, 10)
        for key in ('melt_temperature_topic', 'melt_pressure_topic', 'screw_speed_topic',
                    'feed_rate_topic'):
            self.create_subscription(Float64, p[key],
                                     lambda msg, k=key: self._on_value(k, msg),
                                     MEASUREMENT_SUB_QOS)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.create_service(Trigger, '~/reset', self._on_reset)
        self._want_auto = bool(p['start_auto'])
        self.last_move: ControlMove | None = None
        self.steps = 0
        self._timer = self.create_timer(p['ts_s'], self._on_step)
        self.apply_realtime_priority()

    # -- subclass interface -----------------------------------------------------------------
    def make_controller(self, p: dict[str, Any]):
        """Build the controller from the parameters."""
        raise NotImplementedError

    def apply_settings(self, p: dict[str, Any]) -> None:
        """Apply accepted live parameters to the controller (may raise ValueError)."""
        raise NotImplementedError

    def check_settings(self, p: dict[str, Any]) -> None:
        """Build (and drop) the settings of ``p``: raise ValueError with the reason."""
        raise NotImplementedError

    def publish_extras(self, move: ControlMove) -> None:
        """Publish controller-specific outputs of one step."""

    def extra_values(self) -> dict[str, Any]:
        """Controller-specific diagnostic key/values."""
        return {}

    # -- shared settings --------------------------------------------------------------------
    @staticmethod
    def limits_from(p: dict[str, Any]) -> InputLimits:
        return InputLimits((p['screw_speed.min_rpm'], p['feed_rate.min_kg_h']),
                           (p['screw_speed.max_rpm'], p['feed_rate.max_kg_h']),
                           (p['screw_speed.rate_rpm_s'], p['feed_rate.rate_kg_h_s']))

    @staticmethod
    def guard_from(p: dict[str, Any]) -> GuardSettings:
        return SignalChecks.settings(
            (p['tm_plausible_min'], p['pm_plausible_min']),
            (p['tm_plausible_max'], p['pm_plausible_max']), p['fault_timeout_s'],
            (MELT_TEMPERATURE.checks(p), MELT_PRESSURE.checks(p)))

    @staticmethod
    def _setpoint(p: dict[str, Any]) -> np.ndarray:
        return np.array([p['setpoint.melt_temperature'], p['setpoint.melt_pressure']])

    def validate_parameters(self, proposed: dict[str, Any]) -> str | None:
        try:
            guard = self.guard_from(proposed)
            self.check_settings(proposed)      # builds the settings, the limits among them
        except ValueError as exc:
            return str(exc)
        sp = self._setpoint(proposed)
        lo, hi = np.asarray(guard.plausible_min), np.asarray(guard.plausible_max)
        for name, v, a, b in zip(OUTPUTS, sp, lo, hi):
            if not a <= v <= b:
                return (f'setpoint.{name}={v:g} lies outside its plausibility band '
                        f'[{a:g}, {b:g}]')
        for kind in ACTUATORS:
            why = live_limits_reason(kind, proposed)
            if why:
                return why
        return None

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        for channel in self.actuators:
            channel.apply_parameters(self.params)
        non_sp = [k for k in changed if not k.startswith('setpoint.')]
        if non_sp:
            try:
                self.apply_settings(self.params)
            except ValueError as exc:   # validated before; keep the old controller settings
                self.get_logger().error(f'settings {sorted(non_sp)} not applied: {exc}')
            else:
                self.get_logger().info(f'settings changed: {sorted(non_sp)}')
        if any(k.startswith('setpoint.') for k in changed):
            self.controller.set_setpoint(self._setpoint(self.params))
            self.get_logger().info(f'set-points {self._setpoint(self.params).tolist()}')

    # -- inputs -----------------------------------------------------------------------------
    def now_s(self) -> float:
        """ROS time (sim time under ``use_sim_time``), s."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_value(self, key: str, msg: Float64) -> None:
        self._latest[key] = (float(msg.data), self.now_s())

    def _fresh(self, key: str, now: float) -> float:
        value = self._latest.get(key)
        if value is None or now - value[1] > self.params['stale_timeout_s'] or now < value[1]:
            return math.nan
        return value[0]

    def measurement(self, now: float) -> np.ndarray:
        """[T_m, P_m] with NaN for missing or stale values."""
        return np.array([self._fresh('melt_temperature_topic', now),
                         self._fresh('melt_pressure_topic', now)])

    def measured_inputs(self, now: float) -> np.ndarray | None:
        """[N, F] when both are fresh and finite, else None."""
        u = np.array([self._fresh('screw_speed_topic', now),
                      self._fresh('feed_rate_topic', now)])
        return u if np.all(np.isfinite(u)) else None

    def _is_auto(self) -> bool:
        return self.controller is not None and self.controller.mode is Mode.AUTO

    def start_commands(self) -> tuple[np.ndarray | None, str]:
        """The commands the actuators hold (the bumpless start), with their sources.

        ``(None, reason)`` when one is unknown or an actuator does not follow it.
        """
        values, sources = [], []
        for channel in self.actuators:
            value, source = channel.reference()
            if value is None:
                return None, source
            if channel.not_following:
                return None, channel.not_following
            values.append(value)
            sources.append(source)
        return np.array(values), ', '.join(sorted(set(sources)))

    def _try_auto(self, u: np.ndarray | None) -> tuple[bool, str]:
        """Switch to AUTO bumplessly from the actuators' set-points; ``(ok, message)``."""
        start, source = self.start_commands()
        if start is None:
            return False, f'{source}: staying in MANUAL'
        ok, why = self.controller.set_auto(True, u, start_from=start)
        if not ok:
            return False, why
        self._tracking = None
        for channel in self.actuators:
            channel.restart()
        return True, f'AUTO from {np.round(start, 4).tolist()} ({source})'

    def _supervise(self, now: float) -> None:
        """Following check of both actuators; a failure in AUTO drops to tracking."""
        auto = self._is_auto()
        cmd = self.controller.last_command if auto else None
        reasons = []
        for i, (channel, key) in enumerate(zip(self.actuators, ('screw_speed_topic',
                                                                 'feed_rate_topic'))):
            measured = self._fresh(key, now)
            command = float(cmd[i]) if cmd is not None else channel.reference()[0]
            why = channel.check(command, measured if math.isfinite(measured) else None)
            if why and auto:
                reasons.append(why)
        if reasons:
            self._tracking = '; '.join(reasons)
            # the monitors keep their 'not following' (AUTO refused) until the actuator follows
            self.controller.set_auto(False, self.measured_inputs(now))
            self.get_logger().error(f'AUTO -> tracking (MANUAL, no command sent): '
                                    f'{self._tracking}; ~/enable true to resume')

    def _supervised(self, move: ControlMove) -> ControlMove:
        """The step's status with the actuator alarms (tracking, foreign writer) on top."""
        if self._tracking:
            return dataclasses.replace(move, level=Level.ERROR, status='tracking',
                                       message=f'tracking the actuators: {self._tracking}; '
                                       '~/enable true to resume')
        if move.mode is Mode.AUTO and int(move.level) < Level.ERROR:
            alarms = [a for a in (c.foreign_alarm() for c in self.actuators) if a]
            if alarms:
                return dataclasses.replace(move, level=Level.ERROR, status='foreign_writer',
                                           message='; '.join(alarms))
        return move

    # -- services ---------------------------------------------------------------------------
    def _on_enable(self, req: SetBool.Request, res: SetBool.Response) -> SetBool.Response:
        u = self.measured_inputs(self.now_s())
        if not req.data:
            self.controller.set_auto(False, u)
            self._tracking = None
            res.success, res.message = True, 'MANUAL'
        elif self.controller.mode is Mode.AUTO:
            res.success, res.message = True, 'already in auto'
        elif u is None:
            res.success = False
            res.message = ('measured screw speed / feed rate missing or older than '
                           f'{self.params["stale_timeout_s"]:g} s: staying in MANUAL')
        else:
            res.success, res.message = self._try_auto(u)
        return self.log_answer(f'enable={req.data}', res)

    def _on_reset(self, req: Trigger.Request, res: Trigger.Response) -> Trigger.Response:
        self.controller.reset()
        res.success, res.message = True, 're-initialises from the next valid measurement'
        self.get_logger().info(f'reset: {res.message}')
        return res

    # -- control step -----------------------------------------------------------------------
    def _on_step(self) -> None:
        now = self.now_s()
        y = self.measurement(now)
        u = self.measured_inputs(now)
        self._supervise(now)
        move = self._supervised(self.controller.step(y, now, u))
        if self._want_auto and self.controller.mode is Mode.MANUAL and u is not None:
            ok, message = self._try_auto(u)
            if ok:
                self._want_auto = False
                self.get_logger().info(f'start_auto: {message}')
        self.last_move = move
        self.steps += 1
        if move.send and np.all(np.isfinite(move.commands)):
            for channel, value in zip(self.actuators, move.commands):
                channel.publish(float(value))
        text = move.status + (f': {move.message}' if move.message else '')
        self._status_pub.publish(String(data=text))
        self.publish_extras(move)
        if int(move.level) >= DiagLevel.WARN:
            self.log_once(f'status:{move.status}', text)
        for key in ('hold_measurement', 'hold_solver', 'degraded', 'waiting', 'returning',
                    'tracking', 'foreign_writer'):
            if key != move.status:
                self.end_episode(f'status:{key}', f'{key} cleared')

    # -- diagnostics ------------------------------------------------------------------------
    def diagnostics(self):
        move = self.last_move
        values: dict[str, Any] = {'mode': self.controller.mode.value, 'steps': self.steps,
                                  'setpoint_tm_c': self.params['setpoint.melt_temperature'],
                                  'setpoint_pm_psi': self.params['setpoint.melt_pressure']}
        now = self.now_s()
        for key, (value, stamp) in self._latest.items():
            values[f'{self.params[key]}'] = value
            values[f'{self.params[key]} age_s'] = now - stamp
        values.update(self.extra_values())
        for channel in self.actuators:
            values.update(channel.values())
        if move is None:
            return [self.make_status(DiagLevel.WARN, 'no step yet', values)]
        values.update({'status': move.status, 'command_rpm': float(move.commands[0]),
                       'command_kg_h': float(move.commands[1]),
                       'valid_outputs': move.valid_outputs.tolist()})
        return [self.make_status(int(move.level), move.message or move.status, values)]


def mpc_specs() -> list[ParamSpec]:
    """The ``mpc`` node's own parameters (beside :func:`common_specs`).

    Module level so that a run without the node (``tse scenario --robustness``) builds
    the controller from exactly the parameters a graph gives the node.
    """
    # The defaults are the robust tuning (module docstring); why each value:
    # P 300: the feed's effect on T_m (56 s dead time, a 99 s lag) lies inside the horizon; at
    # the thesis's 70 the controller did not see it and, with a real P_m weight, held T_m off
    # its set-point. R of u1 10x lighter than the thesis's: the polypropylene's T_m dip is back
    # within 0.2 degC in about 250 s (thesis tuning: 308-456 s on the set). The 120 s T_m
    # set-point filter moves N slowly enough for P_m to stay inside its noise; disturbances
    # are rejected as fast as without it.
    return [
        ParamSpec('prediction_horizon', 300, 'prediction horizon P', 'samples', 1, 1000,
                  read_only=True),
        ParamSpec('control_horizon', 1, 'control horizon M', 'samples', 1, 50,
                  read_only=True),
        ParamSpec('realisation', 'check', "non-minimal model realisation: 'check' refuses "
                  "it, 'reduce' removes the redundant states (channels sharing poles)",
                  read_only=True, choices=('check', 'reduce')),
        ParamSpec('weights.melt_temperature', 3.0, 'Q weight of T_m', '1/degC^2', 0.0, 1e6),
        ParamSpec('weights.melt_pressure', 0.05, 'Q weight of P_m', '1/psi^2', 0.0, 1e6),
        ParamSpec('weights.screw_speed_move', 0.001, 'R weight of a move of u1 = N^1.8',
                  '1/(rpm^1.8)^2', 1e-12, 1e6),
        ParamSpec('weights.feed_rate_move', 0.1, 'R weight of a feed-rate move',
                  '1/(kg/h)^2', 1e-12, 1e6),
        ParamSpec('soft.melt_temperature_min_c', 0.0, 'soft lower T_m bound (0 = none)',
                  'degC', 0.0, 1000.0),
        ParamSpec('soft.melt_temperature_max_c', 0.0, 'soft upper T_m bound (0 = none)',
                  'degC', 0.0, 1000.0),
        ParamSpec('soft.melt_pressure_min_psi', 0.0, 'soft lower P_m bound (0 = none)',
                  'psi', 0.0, 20000.0),
        ParamSpec('soft.melt_pressure_max_psi', 0.0, 'soft upper P_m bound (0 = none)',
                  'psi', 0.0, 20000.0),
        ParamSpec('soft.weight', 1000.0, 'quadratic and linear penalty of a slack', '',
                  1e-6, 1e9),
        ParamSpec('reference_time_constant.melt_temperature_s', 0.0, 'first-order '
                  'reference trajectory of T_m (0 = step)', 's', 0.0, 3600.0),
        ParamSpec('reference_time_constant.melt_pressure_s', 0.0, 'first-order reference '
                  'trajectory of P_m (0 = step)', 's', 0.0, 3600.0),
        ParamSpec('setpoint_filter.melt_temperature_s', 120.0, 'first-order filter of T_m '
                  'set-point changes (0 = none; disturbances are rejected as without it)', 's',
                  0.0, 3600.0),
        ParamSpec('setpoint_filter.melt_pressure_s', 0.0, 'first-order filter of P_m '
                  'set-point changes (0 = none)', 's', 0.0, 3600.0),
        ParamSpec('estimator.disturbance_ratio.melt_temperature', 1.0, 'Kalman: output '
                  'disturbance / measurement noise std of T_m (MATLAB default 1)', '',
                  1e-6, 1e6),
        ParamSpec('estimator.disturbance_ratio.melt_pressure', 1.0, 'Kalman: output '
                  'disturbance / measurement noise std of P_m', '', 1e-6, 1e6),
    ]


class MpcNode(ControllerNodeBase):
    """The ``mpc`` node."""

    status_topic = 'mpc/status'
    default_model_file = MPC_MODEL_FILE

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('mpc', mpc_specs(), **kwargs)
        s = self.controller.settings
        self.get_logger().info(
            f'MPC on {self.params["model_file"]}: {self.controller.model.n_states} states, '
            f'P={s.prediction_horizon}, M={s.control_horizon}, t_s={s.ts} s')

    @staticmethod
    def settings_from(p: dict[str, Any]) -> MpcSettings:
        """``MpcSettings`` of the parameter set ``p`` (raises ValueError)."""
        def soft(key):
            return p[key] if p[key] > 0.0 else None

        lo = (soft('soft.melt_temperature_min_c'), soft('soft.melt_pressure_min_psi'))
        hi = (soft('soft.melt_temperature_max_c'), soft('soft.melt_pressure_max_psi'))
        any_soft = any(v is not None for v in lo + hi)
        return MpcSettings(
            ts=p['ts_s'], prediction_horizon=p['prediction_horizon'],
            control_horizon=p['control_horizon'],
            output_weights=(p['weights.melt_temperature'], p['weights.melt_pressure']),
            move_weights=(p['weights.screw_speed_move'], p['weights.feed_rate_move']),
            limits=ControllerNodeBase.limits_from(p),
            output_min=tuple(-np.inf if v is None else v for v in lo) if any_soft else None,
            output_max=tuple(np.inf if v is None else v for v in hi) if any_soft else None,
            soft_weight=p['soft.weight'], soft_linear_weight=p['soft.weight'],
            reference_time_constant_s=(p['reference_time_constant.melt_temperature_s'],
                                       p['reference_time_constant.melt_pressure_s']),
            setpoint_time_constant_s=(p['setpoint_filter.melt_temperature_s'],
                                      p['setpoint_filter.melt_pressure_s']),
            estimator=EstimatorSettings((p['estimator.disturbance_ratio.melt_temperature'],
                                         p['estimator.disturbance_ratio.melt_pressure'])),
            guard=ControllerNodeBase.guard_from(p))

    def check_settings(self, p: dict[str, Any]) -> None:
        settings = self.settings_from(p)
        if getattr(self, 'spec', None) is not None:
            settings.limits.validate_for(self.spec, settings.ts)

    def make_controller(self, p: dict[str, Any]) -> MpcController:
        return MpcController(self.spec, self.settings_from(p), minimal=p['realisation'])

    def apply_settings(self, p: dict[str, Any]) -> None:
        self.controller.update_settings(self.settings_from(p))

    def publish_extras(self, move: ControlMove) -> None:
        if not hasattr(self, '_pred_pub'):
            self._pred_pub = self.create_publisher(Float64MultiArray, 'mpc/predicted_outputs',
                                                   10)
            self._plan_pub = self.create_publisher(Float64MultiArray, 'mpc/planned_moves', 10)
            self._time_pub = self.create_publisher(Float64, 'mpc/solve_time', 10)
        if move.predicted_outputs.size:
            self._pred_pub.publish(labelled_array(move.predicted_outputs, 'step', OUTPUTS))
        if move.planned_inputs.size:
            self._plan_pub.publish(labelled_array(move.planned_inputs, 'move', INPUTS))
        self._time_pub.publish(Float64(data=move.solve_time_s * 1e3))

    def extra_values(self) -> dict[str, Any]:
        move = self.last_move
        if move is None:
            return {}
        values = {'solver_status': move.solver_status, 'solve_time_ms': move.solve_time_s * 1e3,
                  'step_time_ms': move.step_time_s * 1e3, 'iterations': move.iterations}
        if move.disturbance.size:
            values['disturbance_tm_c'] = float(move.disturbance[0])
            values['disturbance_pm_psi'] = float(move.disturbance[1])
        return values



def mpc_parameters(overrides: dict[str, Any]) -> dict[str, Any]:
    """An ``mpc`` node's full parameter set: its defaults, then ``overrides`` (name -> value,
    as a params file or graph gives them); raises ValueError on an unknown parameter or a
    value the node would refuse."""
    return parameters_with_defaults(overrides, common_specs(MPC_MODEL_FILE) + mpc_specs(), 'mpc')


def mpc_from_parameters(overrides: dict[str, Any]) -> MpcController:
    """The controller an ``mpc`` node builds from :func:`mpc_parameters` of ``overrides``;
    raises ValueError on an unknown parameter or a value the node would refuse."""
    p = mpc_parameters(overrides)
    spec, settings = load_model_file(p['model_file']), MpcNode.settings_from(p)
    settings.limits.validate_for(spec, settings.ts)        # as the node's check_settings
    return MpcController(spec, settings, minimal=p['realisation'])


def main(args=None) -> int:
    return run_node(MpcNode, args)


if __name__ == '__main__':
    sys.exit(main())
