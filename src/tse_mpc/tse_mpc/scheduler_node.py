"""ROS 2 node ``scheduler``: fuzzy regime weights and the global T_m model (thesis ch. 7).

A thin adapter around :mod:`tse_mpc.memberships` and :class:`tse_mpc.multimodel.GlobalModel`.

Topics (relative; the node runs in namespace ``/tse``)
    Subscribed: ``scheduling_topic`` (``std_msgs/Float64``, default ``drive/screw_speed``,
    rpm). Published on every valid scheduling sample:

    - ``scheduler/weights`` (``std_msgs/Float64MultiArray``): the normalised weights h_i
      (eq. 7.4); ``layout.dim[0].label`` is the comma-separated regime names in weight order,
      ``size`` the number of regimes;
    - ``scheduler/weight/<regime>`` (``std_msgs/Float64``): each weight on its own topic;
    - ``scheduler/tm_prediction`` (``std_msgs/Float64``, degC): the global model output of
      eq. 7.3, the local ARMAX models of the ``model_file`` (Table 7.1) simulated from the
      scheduling input, advanced by ``sample_period_s`` per sample (the measurement topics
      come once per plant step).

    A NaN, infinite or implausible scheduling value is not used (nothing is published for it,
    the diagnostics say why); silence longer than ``stale_timeout_s`` is reported as STALE.

Parameters
    ``regime_names``, ``centres_rpm`` (read-only): the regimes (defaults: three, 110/130/150
    rpm); ``shape`` (live): triangular, trapezoidal, cosine or gaussian;
    ``plateau_fraction`` (live; negative: the shape's default), ``width_fraction`` (live,
    gaussian); ``model_file`` (read-only; ``thesis_ch7``, a path, or ``none`` for weights
    only; its regime names and centres must equal the parameters); ``scheduling_topic``,
    ``sample_period_s`` (read-only); ``scheduling_min``/``scheduling_max`` (live, plausible
    range); ``stale_timeout_s`` (live).
"""
from __future__ import annotations

import math
import sys
from typing import Any

import numpy as np
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from tse_bringup.base_node import DiagLevel, ParamSpec, TseNode
from tse_bringup.node_main import run_node
from tse_mpc.memberships import SHAPES, MembershipSettings, RegimeMemberships
from tse_mpc.multimodel import GlobalModel, MultimodelSpec, load_multimodel

__all__ = ['SchedulerNode', 'main', 'memberships_from_params', 'weights_message']

NODE_NAME = 'scheduler'


def memberships_from_params(params: dict[str, Any]) -> RegimeMemberships:
    """Memberships from the node parameters; raises ValueError naming the bad one."""
    plateau = params['plateau_fraction']
    return RegimeMemberships(MembershipSettings(
        centres=tuple(params['centres_rpm']), names=tuple(params['regime_names']),
        shape=params['shape'], plateau_fraction=None if plateau < 0.0 else plateau,
        width_fraction=params['width_fraction']))


def weights_message(names: tuple[str, ...], h: np.ndarray) -> Float64MultiArray:
    """``Float64MultiArray`` with the regime names as the layout label."""
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=','.join(names), size=len(names),
                                          stride=len(names))]
    msg.layout.data_offset = 0
    msg.data = [float(v) for v in h]
    return msg


def _model_file_check(spec: MultimodelSpec | None, params: dict[str, Any]) -> str | None:
    if spec is None:
        return None
    if tuple(params['regime_names']) != spec.names:
        return (f'regime_names {list(params["regime_names"])} differ from the model file '
                f'regimes {list(spec.names)}')
    if not np.allclose(params['centres_rpm'], spec.centres, atol=1e-9):
        return (f'centres_rpm {list(params["centres_rpm"])} differ from the model file '
                f'centres {list(spec.centres)}')
    return None


def _specs() -> list[ParamSpec]:
    return [
        ParamSpec('regime_names', ['regime1', 'regime2', 'regime3'],
                  'regime labels in weight order (topic names, layout label)', read_only=True),
        ParamSpec('centres_rpm', [110.0, 130.0, 150.0], 'regime centres, increasing', 'rpm',
                  read_only=True),
        ParamSpec('shape', 'triangular', 'membership shape', choices=SHAPES),
        ParamSpec('plateau_fraction', -1.0, 'trapezoidal/cosine plateau as a fraction of the '
                  "centre spacing (negative: the shape's default, 0.5 / 0.0)", '', -1.0, 0.99),
        ParamSpec('width_fraction', 0.5, 'gaussian standard deviation as a fraction of the '
                  'mean centre spacing', '', 0.01, 10.0),
        ParamSpec('model_file', 'thesis_ch7', "tse-multimodel/1 file ('thesis_ch7', a path, "
                  "or 'none' for no T_m prediction)", read_only=True),
        ParamSpec('scheduling_topic', 'drive/screw_speed',
                  'topic of the scheduling variable (std_msgs/Float64)', read_only=True),
        ParamSpec('sample_period_s', 0.1, 'time between two scheduling samples (model step)',
                  's', 0.001, 10.0, read_only=True),
        ParamSpec('scheduling_min', 0.0, 'lowest plausible scheduling value', 'rpm',
                  -1e6, 1e6),
        ParamSpec('scheduling_max', 1200.0, 'highest plausible scheduling value', 'rpm',
                  -1e6, 1e6),
        ParamSpec('stale_timeout_s', 1.0, 'scheduling input older than this is STALE', 's',
                  0.01, 600.0),
    ]


class SchedulerNode(TseNode):
    """The ``scheduler`` node (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, param_specs=_specs(), **kwargs)
        p = self.params
        self._mem = memberships_from_params(p)          # ValueError -> exit code 2
        ref = str(p['model_file']).strip()
        self._spec = None if ref.lower() in ('none', '') else load_multimodel(ref)
        reason = _model_file_check(self._spec, p) or self.validate_parameters(p)
        if reason:
            raise ValueError(reason)
        self._model = None if self._spec is None else GlobalModel(
            self._spec, self._mem, dt_s=p['sample_period_s'])
        self._model_started = False
        self._names = tuple(p['regime_names'])
        self._pub_w = self.create_publisher(Float64MultiArray, 'scheduler/weights', 10)
        self._pub_each = {n: self.create_publisher(Float64, f'scheduler/weight/{n}', 10)
                          for n in self._names}
        self._pub_tm = self.create_publisher(Float64, 'scheduler/tm_prediction', 10)
        self.create_subscription(Float64, p['scheduling_topic'], self._on_z, 10)
        self._last_z: float | None = None
        self._last_t: float | None = None
        self._h: np.ndarray | None = None
        self._y: float | None = None
        self._rejected = 0
        self._published = 0
        self._last_reject = ''
        self.get_logger().info(
            f'regimes {list(self._names)} at {list(p["centres_rpm"])} rpm, shape {p["shape"]}, '
            f'scheduling on {p["scheduling_topic"]}, model '
            f'{self._spec.name if self._spec else "none"}')

    # -- parameters -------------------------------------------------------------------------
    def validate_parameters(self, proposed: dict[str, Any]) -> str | None:
        if proposed['scheduling_min'] >= proposed['scheduling_max']:
            return (f'scheduling_min ({proposed["scheduling_min"]}) must be below '
                    f'scheduling_max ({proposed["scheduling_max"]})')
        try:
            memberships_from_params(proposed)
        except ValueError as exc:
            return str(exc)
        return None

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if {'shape', 'plateau_fraction', 'width_fraction'} & set(changed):
            self._mem = memberships_from_params(self.params)
            if self._model is not None:
                self._model.memberships = self._mem
            self.get_logger().info(f'memberships now {self.params["shape"]}')

    # -- data -------------------------------------------------------------------------------
    def _now_s(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_z(self, msg: Float64) -> None:
        z = float(msg.data)
        p = self.params
        if not math.isfinite(z) or not p['scheduling_min'] <= z <= p['scheduling_max']:
            self._rejected += 1
            self._last_reject = f'{p["scheduling_topic"]}={z!r} not usable'
            self.log_once('bad_z', f'{self._last_reject} (finite, in '
                          f'[{p["scheduling_min"]}, {p["scheduling_max"]}] needed): skipped')
            return
        self.end_episode('bad_z', f'{p["scheduling_topic"]} usable again')
        self._last_z, self._last_t = z, self._now_s()
        h = self._mem.weights(z)
        self._h = h
        self._pub_w.publish(weights_message(self._names, h))
        for name, v in zip(self._names, h):
            self._pub_each[name].publish(Float64(data=float(v)))
        if self._model is not None:
            if not self._model_started:
                self._y = self._model.reset(z)
                self._model_started = True
            else:
                self._y = self._model.step(z)
            self._pub_tm.publish(Float64(data=float(self._y)))
        self._published += 1

    # -- diagnostics ------------------------------------------------------------------------
    def diagnostics(self):
        values: dict[str, Any] = {'shape': self.params['shape'], 'published': self._published,
                                  'rejected_samples': self._rejected}
        if self._h is not None:
            values.update({f'h.{n}': float(v) for n, v in zip(self._names, self._h)})
            values['dominant_regime'] = self._names[int(np.argmax(self._h))]
        if self._last_z is not None:
            values['scheduling_value'] = self._last_z
        if self._y is not None:
            values['tm_prediction_c'] = self._y
        if self._last_t is None:
            return [self.make_status(DiagLevel.STALE, 'no scheduling sample yet', values)]
        age = self._now_s() - self._last_t
        values['age_s'] = age
        if age > self.params['stale_timeout_s']:
            return [self.make_status(DiagLevel.STALE, f'scheduling input stale ({age:.1f} s)',
                                     values)]
        if self.episode_active('bad_z'):
            return [self.make_status(DiagLevel.WARN, self._last_reject, values)]
        return [self.make_status(DiagLevel.OK, 'scheduling', values)]


def main(args: list[str] | None = None) -> int:
    """Entry point ``scheduler_node``."""
    return run_node(SchedulerNode, args)


if __name__ == '__main__':
    sys.exit(main())
