"""Base class of every node of the workspace: declared parameters, validation, diagnostics.

A node lists its tunables as :class:`ParamSpec` rows. :class:`TseNode` declares each with a
``ParameterDescriptor`` (description with unit, range, read-only), rejects a live change that
fails its type, range, choices or validator with a reason (``SetParametersResult``), refuses a
params-file key that no spec declares (rclpy would silently ignore it), and publishes
``diagnostic_msgs/DiagnosticArray`` on ``/diagnostics`` about once a second of wall time (so
diagnostics keep flowing when sim time is paused or accelerated). Beside the node's own
statuses the array carries ``<node>: links`` (always OK): for every publisher the number of
subscriptions it has matched (``publisher <topic>``), for every subscription the number of
publishers (``subscription <topic>``). Only the node itself knows which endpoints it has
matched; a start script waits on these before it starts the clock (discovery takes 0.02-3 s,
and a sample published before the match is lost).

An integer given for a double parameter (``rate: 10`` in a params file, ``-p rate:=10``,
``tse up --set node.rate=10``) is taken as that double, as users type it; likewise an integer
list for a double-array parameter. rclpy itself would refuse the start with a type error.
A list parameter is typed by its spec (``item_type`` when the default is empty), read-only
or not, and may be empty: its default ``[]``, or an override ``-p name:=[]`` (which rcl hands
in untyped) or ``name: []`` in a params file.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType, SetParametersResult)
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter

from tse_bringup.graph_links import LINKS_COMPONENT

__all__ = ['ParamSpec', 'ParamFileError', 'TseNode', 'DiagLevel', 'diag_status',
           'realtime_priority_spec', 'nice_spec', 'scheduling_specs',
           'parameters_with_defaults']


class DiagLevel:
    """``DiagnosticStatus`` levels, as plain ints (the message constants are bytes)."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


class ParamFileError(ValueError):
    """A params file or override names a key no spec declares, or has the wrong type."""


_PY_TO_ROS = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter.

    Parameters
    ----------
    name : str
        Parameter name (dots for groups, e.g. ``setpoint.melt_temperature``).
    default : bool | int | float | str | list
        Default value; its Python type fixes the parameter type (write floats as ``1.0``).
    description : str
        What it does; the unit is appended to the descriptor's description.
    unit : str
        Engineering unit ('' when dimensionless).
    min_value, max_value : float, optional
        Inclusive range (numbers only), published in the descriptor.
    read_only : bool
        True where a change needs a restart (structure, horizons, sample time).
    choices : tuple, optional
        Allowed values (strings or numbers).
    validator : callable, optional
        ``validator(value) -> str | None``; a string is the rejection reason.
    item_type : type, optional
        Element type of a list parameter (needed when the default is an empty list).
    """

    name: str
    default: Any
    description: str
    unit: str = ''
    min_value: float | None = None
    max_value: float | None = None
    read_only: bool = False
    choices: tuple | None = None
    validator: Callable[[Any], str | None] | None = None
    item_type: type | None = None

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError('ParamSpec.name must not be empty')
        if (self.min_value is not None and self.max_value is not None
                and self.min_value > self.max_value):
            raise ValueError(f'ParamSpec {self.name}: min_value > max_value')
        reason = self.check(self.default)
        if reason:
            raise ValueError(f'ParamSpec {self.name}: default rejected: {reason}')

    @property
    def ros_type(self) -> int:
        """The ROS parameter type implied by the default."""
        if isinstance(self.default, (list, tuple)):
            inner = {type(x) for x in self.default} or {self.item_type or float}
            if inner <= {float, int} and float in inner:
                return ParameterType.PARAMETER_DOUBLE_ARRAY
            if inner == {int}:
                return ParameterType.PARAMETER_INTEGER_ARRAY
            if inner == {str}:
                return ParameterType.PARAMETER_STRING_ARRAY
            if inner == {bool}:
                return ParameterType.PARAMETER_BOOL_ARRAY
            raise ValueError(f'ParamSpec {self.name}: mixed-type list default')
        return _PY_TO_ROS[type(self.default)]

    def descriptor(self) -> ParameterDescriptor:
        """The ``ParameterDescriptor`` that ``ros2 param describe`` shows."""
        text = self.description + (f' [{self.unit}]' if self.unit else '')
        d = ParameterDescriptor(
            name=self.name, type=self.ros_type, description=text, read_only=self.read_only)
        if self.choices:
            d.additional_constraints = 'one of: ' + ', '.join(str(c) for c in self.choices)
        is_num = self.ros_type in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_INTEGER)
        if is_num and self.min_value is not None and self.max_value is not None:
            if self.ros_type == ParameterType.PARAMETER_DOUBLE:
                d.floating_point_range = [FloatingPointRange(
                    from_value=float(self.min_value), to_value=float(self.max_value), step=0.0)]
            else:
                d.integer_range = [IntegerRange(
                    from_value=int(self.min_value), to_value=int(self.max_value), step=0)]
        elif is_num and (self.min_value is not None or self.max_value is not None):
            lo = '-inf' if self.min_value is None else self.min_value
            hi = 'inf' if self.max_value is None else self.max_value
            d.additional_constraints = (d.additional_constraints + '; ' if
                                        d.additional_constraints else '') + f'range [{lo}, {hi}]'
        return d

    def check(self, value: Any) -> str | None:
        """Rejection reason for ``value``, or None when it is acceptable."""
        if isinstance(self.default, float) and isinstance(value, int) and not isinstance(
                value, bool):
            value = float(value)
        if isinstance(self.default, (list, tuple)):
            if not isinstance(value, (list, tuple)):
                return f'{self.name} must be a list'
        elif type(value) is not type(self.default):
            return (f'{self.name} must be of type {type(self.default).__name__}, '
                    f'got {type(value).__name__}')
        if isinstance(value, float) and not math.isfinite(value):
            return f'{self.name} must be finite, got {value}'
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if self.min_value is not None and value < self.min_value:
                return f'{self.name}={value} is below its minimum {self.min_value} {self.unit}'
            if self.max_value is not None and value > self.max_value:
                return f'{self.name}={value} is above its maximum {self.max_value} {self.unit}'
        if self.choices is not None and value not in self.choices:
            return f'{self.name}={value!r} is not one of {list(self.choices)}'
        if self.validator is not None:
            return self.validator(value)
        return None


def parameters_with_defaults(overrides: dict[str, Any], specs: Sequence[ParamSpec], kind: str,
                             ignored: Iterable[str] = ('use_sim_time',)) -> dict[str, Any]:
    """A node's full parameter set without the node: the ``specs``' defaults, then
    ``overrides`` (name -> value, as a graph or params file gives them), each checked by its
    spec as the node checks it (an integer for a double taken as that double). ValueError
    naming an unknown parameter (``ignored`` names are dropped) or a value the spec refuses."""
    by_name = {s.name: s for s in specs}
    unknown = sorted(set(overrides) - set(by_name) - set(ignored))
    if unknown:
        raise ValueError(f'unknown {kind} parameter(s) {unknown}')
    p = {name: spec.default for name, spec in by_name.items()}
    for name, value in overrides.items():
        if name in by_name:
            default = by_name[name].default
            if isinstance(default, float) and isinstance(value, int) \
                    and not isinstance(value, bool):
                value = float(value)
            reason = by_name[name].check(value)
            if reason:
                raise ValueError(f'{kind} parameter {name}: {reason}')
            p[name] = value
    return p


def realtime_priority_spec(threads: str = 'the thread that runs the control steps'
                           ) -> ParamSpec:
    """The read-only ``realtime_priority`` parameter (:meth:`TseNode.apply_realtime_priority`);
    ``threads`` says which threads it schedules."""
    from tse_bringup.realtime import MAX_PRIORITY
    return ParamSpec('realtime_priority', 0, f'SCHED_FIFO priority of {threads} and of the '
                     'middleware threads of the process (0: normal '
                     'scheduling; needs CAP_SYS_NICE or an rtprio limit, else a warning and '
                     'normal scheduling)', '', 0, MAX_PRIORITY, read_only=True)


def nice_spec(threads: str = 'the thread that runs the control steps') -> ParamSpec:
    """The read-only ``nice`` parameter (:meth:`TseNode.apply_realtime_priority`): a larger
    share of the processor under the normal policy, which cannot starve other processes."""
    from tse_bringup.realtime import NICE_RANGE
    return ParamSpec('nice', 0, f'nice value of {threads} and of the middleware threads of '
                     'the process (-20 most favoured, 0 normal; below 0 needs CAP_SYS_NICE or '
                     "a 'nice' limit, else a warning and nice 0; no effect under "
                     'realtime_priority)', '', NICE_RANGE[0], NICE_RANGE[1], read_only=True)


def scheduling_specs(threads: str = 'the thread that runs the control steps'
                     ) -> list[ParamSpec]:
    """``realtime_priority`` and ``nice`` (:meth:`TseNode.apply_realtime_priority`)."""
    return [realtime_priority_spec(threads), nice_spec(threads)]


def diag_status(name: str, level: int, message: str, hardware_id: str = '',
                values: dict[str, Any] | None = None) -> DiagnosticStatus:
    """Build a ``DiagnosticStatus`` with key/values rendered as strings."""
    status = DiagnosticStatus(
        level=bytes([int(level)]), name=name, message=message, hardware_id=hardware_id)
    status.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in (values or {}).items()]
    return status


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


@dataclass
class _OnceLog:
    active: set[str] = field(default_factory=set)


class TseNode(Node):
    """rclpy ``Node`` with declared parameter specs, validation and diagnostics.

    Subclasses pass their specs, read ``self.params`` (name -> current value), override
    :meth:`on_parameters_changed` to apply accepted live changes, :meth:`validate_parameters`
    for cross-parameter checks and :meth:`diagnostics` to report their state.
    """

    def __init__(self, node_name: str, *, param_specs: Sequence[ParamSpec] = (),
                 diagnostics_period_s: float = 1.0, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self._specs: dict[str, ParamSpec] = {}
        self.params: dict[str, Any] = {}
        self._once = _OnceLog()
        self.declare_specs(param_specs)
        self._check_overrides_declared()
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._wall_clock = Clock(clock_type=ClockType.STEADY_TIME)
        self._diag_timer = self.create_timer(
            diagnostics_period_s, self.publish_diagnostics, clock=self._wall_clock)

    # -- parameters -------------------------------------------------------------------------
    def declare_specs(self, specs: Iterable[ParamSpec]) -> None:
        """Declare each spec; a wrong-typed or out-of-range override raises ParamFileError."""
        for spec in specs:
            if spec.name in self._specs:
                raise ValueError(f'parameter {spec.name} declared twice')
            self._specs[spec.name] = spec
            self._coerce_override(spec)
            try:
                if isinstance(spec.default, (list, tuple)):
                    param = self._declare_list(spec)
                else:
                    param = self.declare_parameter(spec.name, spec.default, spec.descriptor())
            except Exception as exc:  # rclpy raises several types for a bad override
                raise ParamFileError(f'parameter {spec.name}: {exc}') from exc
            value = list(param.value) if isinstance(spec.default, list) else param.value
            if isinstance(spec.default, tuple):
                value = tuple(value)
            reason = spec.check(value)
            if reason:
                raise ParamFileError(f'parameter {spec.name}: {reason}')
            self.params[spec.name] = value

    def _declare_list(self, spec: ParamSpec) -> Parameter:
        """Declare a list parameter typed by the spec, also when its value is empty.

        rclpy (Jazzy) types a declared value from the value itself, so ``[]`` (the default,
        or an override: ``-p name:=[]`` arrives untyped, NOT_SET) would be a byte array and
        fail the descriptor's type; a typed ``Parameter.Type`` declaration leaves the value
        unset, and ``set_parameters`` cannot fill it in once the descriptor is read-only.
        So an empty value is declared typed and writable, set to the typed ``[]``, and the
        spec's (read-only) descriptor is applied afterwards with ``set_descriptor``.
        """
        ptype = Parameter.Type(spec.ros_type)
        overrides = getattr(self, '_parameter_overrides', None) or {}
        given = overrides.get(spec.name)
        if given is not None and given.value is not None and len(given.value):
            # a non-empty override: rclpy types it from its items
            return self.declare_parameter(spec.name, ptype, spec.descriptor())
        if given is None and spec.default:
            return self.declare_parameter(spec.name, spec.default, spec.descriptor())
        writable = spec.descriptor()
        writable.read_only = False
        self.declare_parameter(spec.name, ptype, writable, ignore_override=True)
        result = self.set_parameters([Parameter(spec.name, ptype, [])])[0]
        if not result.successful:
            raise ValueError(f'[] refused: {result.reason}')
        if spec.read_only:
            self.set_descriptor(spec.name, spec.descriptor())
        return self.get_parameter(spec.name)

    def _coerce_override(self, spec: ParamSpec) -> None:
        """Turn an integer (list) override of a double (array) parameter into doubles."""
        overrides = getattr(self, '_parameter_overrides', None)
        given = overrides.get(spec.name) if overrides else None
        if given is None:
            return
        if (spec.ros_type == ParameterType.PARAMETER_DOUBLE
                and given.type_ == Parameter.Type.INTEGER):
            overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE, float(given.value))
        elif (spec.ros_type == ParameterType.PARAMETER_DOUBLE_ARRAY
              and given.type_ == Parameter.Type.INTEGER_ARRAY):
            overrides[spec.name] = Parameter(spec.name, Parameter.Type.DOUBLE_ARRAY,
                                             [float(v) for v in given.value])

    def _check_overrides_declared(self) -> None:
        overrides = getattr(self, '_parameter_overrides', {}) or {}
        unknown = sorted(k for k in overrides if k not in self._specs and k != 'use_sim_time')
        if unknown:
            raise ParamFileError(
                f'node {self.get_name()}: unknown parameter(s) {unknown} in params file or '
                f'overrides; declared: {sorted(self._specs)}')

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        proposed = dict(self.params)
        for p in parameters:
            if p.name == 'use_sim_time':
                continue
            spec = self._specs.get(p.name)
            if spec is None:
                continue
            if spec.read_only:
                return SetParametersResult(
                    successful=False, reason=f'{p.name} is read-only: restart the node')
            value = p.value
            if isinstance(spec.default, float) and p.type_ == Parameter.Type.INTEGER:
                value = float(value)
            elif isinstance(spec.default, (list, tuple)) and value is not None:
                value = type(spec.default)(value)  # rclpy may hand in array.array
            reason = spec.check(value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
            proposed[p.name] = value
        reason = self.validate_parameters(proposed)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        changed = {k: v for k, v in proposed.items() if self.params.get(k) != v}
        self.params = proposed
        if changed:
            self.on_parameters_changed(changed)
        return SetParametersResult(successful=True)

    def validate_parameters(self, proposed: dict[str, Any]) -> str | None:
        """Cross-parameter check on the proposed full set; return a reason to reject."""
        return None

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        """Apply accepted live changes (name -> new value)."""

    # -- logging ----------------------------------------------------------------------------
    def log_once(self, key: str, message: str, level: str = 'warn') -> bool:
        """Log ``message`` once per episode of ``key``; True when it was logged now."""
        if key in self._once.active:
            return False
        self._once.active.add(key)
        # one call site per severity: rclpy refuses a severity change at one call site
        logger = self.get_logger()
        if level == 'error':
            logger.error(message)
        elif level == 'info':
            logger.info(message)
        else:
            logger.warn(message)
        return True

    def log_answer(self, what: str, res: Any) -> Any:
        """Log a service answer (``success``, ``message``): info when done, warn when refused."""
        # one call site per severity: rclpy refuses a severity change at one call site
        if res.success:
            self.get_logger().info(f'{what}: {res.message}')
        else:
            self.get_logger().warn(f'{what} refused: {res.message}')
        return res

    def end_episode(self, key: str, message: str | None = None) -> None:
        """Close the episode of ``key`` (log the recovery if one was logged)."""
        if key in self._once.active:
            self._once.active.discard(key)
            if message:
                self.get_logger().info(message)

    def episode_active(self, key: str) -> bool:
        """Whether ``key`` has an open episode."""
        return key in self._once.active

    def apply_realtime_priority(self) -> Any:
        """Schedule every thread of the process by the ``realtime_priority`` parameter, and
        give them the ``nice`` value where the node declares one.

        Call at the end of the constructor: the executor thread (which builds the node) and
        the middleware's threads exist by then. Logs what was granted, or why not (the node
        runs on at the normal policy); returns the
        :class:`~tse_bringup.realtime.SchedulingOutcome`, also kept as :attr:`scheduling`.
        """
        from tse_bringup.realtime import set_thread_priority
        outcome = set_thread_priority(self.params['realtime_priority'], whole_process=True)
        self.apply_nice()
        self.scheduling = outcome
        self.log_scheduling(outcome, granted=outcome.realtime)
        return outcome

    def apply_nice(self) -> None:
        """Give every thread of the process the ``nice`` parameter's value (where the node
        declares it and it is not 0); logs what was granted, or why not."""
        from tse_bringup.realtime import set_thread_nice
        nice = self.params.get('nice', 0)
        if nice:
            self.log_scheduling(set_thread_nice(nice, whole_process=True), granted=True)

    def log_scheduling(self, outcome: Any, granted: bool) -> None:
        """Log a :class:`~tse_bringup.realtime.SchedulingOutcome`: a refusal as a warning,
        a granted setting as info, nothing when there was nothing to set."""
        if outcome.refused:
            self.get_logger().warn(outcome.message)
        elif granted:
            self.get_logger().info(outcome.message)

    # -- diagnostics ------------------------------------------------------------------------
    def diagnostics(self) -> list[DiagnosticStatus]:
        """Override: the node's current statuses (default: one OK status)."""
        return [self.make_status(DiagLevel.OK, 'running')]

    def make_status(self, level: int, message: str, values: dict[str, Any] | None = None,
                    component: str = '') -> DiagnosticStatus:
        """A status named ``<fully qualified node name>[: component]``."""
        name = self.get_fully_qualified_name() + (f': {component}' if component else '')
        return diag_status(name, level, message, hardware_id=self.get_namespace(),
                           values=values)

    def links_status(self) -> DiagnosticStatus:
        """``<node>: links``: matched subscriptions of each publisher, matched publishers of
        each subscription (keys ``publisher <topic>`` / ``subscription <topic>``), level OK."""
        values: dict[str, Any] = {}
        for pub in self.publishers:
            values[f'publisher {pub.topic_name}'] = pub.get_subscription_count()
        for sub in (*self.subscriptions, *self.helper_subscriptions()):
            values[f'subscription {sub.topic_name}'] = sub.get_publisher_count()
        return self.make_status(DiagLevel.OK, f'{len(values)} endpoints', values,
                                component=LINKS_COMPONENT)

    def helper_subscriptions(self) -> tuple:
        """Subscriptions this node takes from that live on a helper node of its own (the
        simulator's command participant); in :meth:`links_status` with its own."""
        return ()

    def publish_diagnostics(self) -> None:
        """Publish :meth:`diagnostics` and :meth:`links_status` as one ``DiagnosticArray``."""
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        try:
            msg.status = list(self.diagnostics())
        except Exception as exc:  # a broken report must not kill the node
            msg.status = [self.make_status(DiagLevel.ERROR, f'diagnostics failed: {exc}')]
        try:
            msg.status.append(self.links_status())
        except Exception as exc:  # noqa: BLE001 - a destroyed endpoint during shutdown
            self.log_once('links', f'links status failed: {exc}')
        self._diag_pub.publish(msg)
