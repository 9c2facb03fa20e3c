"""ROS side of one supervised actuator of a controller node (screw speed or feed rate).

Thin adapter around :class:`tse_mpc.actuator_supervision.ActuatorMonitor`: it publishes the
controller's commands, watches its own command topic (to tell a foreign writer's commands from
its own, and, in MANUAL, to know the operator's command) and the actuator's read-back
set-point (``drive/screw_speed/setpoint``, ``feeder/feed_rate/setpoint``: published by the
simulator and the PLC / feeder bridges), and declares the parameters of the envelope and of
the following check. Shared by :class:`tse_mpc.mpc_node.ControllerNodeBase` (N and F) and
:class:`tse_mpc.multimodel_node.MultimodelControllerNode` (N).
"""
from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Callable

from std_msgs.msg import Float64

from tse_bringup.base_node import ParamSpec, TseNode
from tse_bringup.qos import COMMAND_QOS, MEASUREMENT_SUB_QOS
from tse_mpc.actuator_supervision import ActuatorEnvelope, ActuatorMonitor, FollowSettings

__all__ = ['ActuatorKind', 'SCREW_SPEED', 'FEED_RATE', 'actuator_specs', 'ActuatorChannel']


@dataclass(frozen=True)
class ActuatorKind:
    """Names, units and machine data of one actuator of the ZSK-25 line."""

    key: str                  # parameter prefix: screw_speed, feed_rate
    label: str                # for messages
    unit: str                 # rpm, kg/h
    suffix: str               # parameter unit suffix: rpm, kg_h
    command_topic: str
    setpoint_topic: str
    envelope: tuple[float, float, float]   # min, max, rate per s (machine data)
    follow: tuple[float, float, float]     # tolerance, timeout_s, lag_s


# Envelope: the ZSK-25 must not run above 200 rpm (zone 4 oscillates, THESIS.md ch. 3); 90 rpm
# is below every shipped controller's minimum; 10 rpm/s is the drive's own rate and the PLC
# bridge's guard. The feeder: 1-12 kg/h at 0.5 kg/h/s, the feeder bridge's guard. Following:
# the drive's lag is 0.5 s and its offset +1 rpm, the feeder's lag 2 s; the tolerance of N
# also covers a command ramping at 5 rpm/s that reaches the plant 1 s of sim time late (50 ms
# of DDS latency at 20x real time), so an accelerated run does not trip on its own latency.
SCREW_SPEED = ActuatorKind('screw_speed', 'screw speed', 'rpm', 'rpm',
                           'drive/screw_speed/command', 'drive/screw_speed/setpoint',
                           (90.0, 200.0, 10.0), (10.0, 3.0, 0.5))
FEED_RATE = ActuatorKind('feed_rate', 'feed rate', 'kg/h', 'kg_h',
                         'feeder/feed_rate/command', 'feeder/feed_rate/setpoint',
                         (1.0, 12.0, 0.5), (1.0, 5.0, 2.0))


def actuator_specs(kinds: tuple[ActuatorKind, ...]) -> list[ParamSpec]:
    """Envelope (read-only), following check (live) and read-back parameters of ``kinds``."""
    specs: list[ParamSpec] = []
    for k in kinds:
        lo, hi, rate = k.envelope
        tol, timeout, lag = k.follow
        e = f'envelope.{k.key}'
        c = f'actuator_check.{k.key}'
        specs += [
            ParamSpec(f'{e}.min_{k.suffix}', lo, f'engineering envelope: lowest {k.label} any '
                      'live setting may allow (machine data)', k.unit, 0.0, 1e4,
                      read_only=True),
            ParamSpec(f'{e}.max_{k.suffix}', hi, f'engineering envelope: highest {k.label} any '
                      'live setting may allow (machine data)', k.unit, 0.0, 1e4,
                      read_only=True),
            ParamSpec(f'{e}.rate_{k.suffix}_s', rate, f'engineering envelope: largest '
                      f'|d {k.label}/dt| any live setting may allow', f'{k.unit}/s', 1e-6,
                      1e4, read_only=True),
            ParamSpec(f'{c}.tolerance_{k.suffix}', tol, f'largest |measured - expected| '
                      f'{k.label} of an actuator that follows (expected: command through the '
                      'lag, plus the learnt offset)', k.unit, 1e-6, 1e4),
            ParamSpec(f'{c}.timeout_s', timeout, f'a {k.label} discrepancy longer than this '
                      'drops AUTO to tracking (0 = check off)', 's', 0.0, 3600.0),
            ParamSpec(f'{c}.lag_s', lag, f'first-order lag of the {k.label} actuator', 's',
                      0.0, 600.0),
            ParamSpec(f'{k.key}_setpoint_topic', k.setpoint_topic, f'read-back of the '
                      f'{k.label} set-point the actuator holds ({k.unit})', read_only=True),
        ]
    specs += [
        ParamSpec('actuator_check.setpoint_max_age_s', 2.0, 'a read-back set-point older than '
                  'this is not used as the bumpless start', 's', 0.01, 3600.0),
        ParamSpec('actuator_check.foreign_alarm_s', 10.0, 'how long a foreign command on a '
                  'command topic keeps the alarm (ERROR) up', 's', 0.0, 3600.0),
    ]
    return specs


def envelope_of(kind: ActuatorKind, p: dict[str, Any]) -> ActuatorEnvelope:
    """The envelope of ``kind`` from the parameter set ``p`` (ValueError when inconsistent)."""
    e = f'envelope.{kind.key}'
    return ActuatorEnvelope(kind.key, kind.unit, p[f'{e}.min_{kind.suffix}'],
                            p[f'{e}.max_{kind.suffix}'], p[f'{e}.rate_{kind.suffix}_s'])


def live_limits_reason(kind: ActuatorKind, p: dict[str, Any]) -> str | None:
    """Why the live limits ``<key>.min/max/rate`` of ``p`` leave the envelope, or None."""
    try:
        env = envelope_of(kind, p)
    except ValueError as exc:
        return str(exc)
    k, s = kind.key, kind.suffix
    return env.violation(p[f'{k}.min_{s}'], p[f'{k}.max_{s}'], p[f'{k}.rate_{s}_s'])


def follow_of(kind: ActuatorKind, p: dict[str, Any]) -> FollowSettings:
    """The following check of ``kind`` from the parameter set ``p``."""
    c = f'actuator_check.{kind.key}'
    return FollowSettings(p[f'{c}.tolerance_{kind.suffix}'], p[f'{c}.timeout_s'],
                          p[f'{c}.lag_s'])


class ActuatorChannel:
    """Publisher, command-topic watch and read-back of one actuator, for one node.

    Parameters
    ----------
    node : TseNode
        The controller node (its ``now_s()`` gives ROS time).
    kind : ActuatorKind
    is_auto : callable
        ``is_auto() -> bool``: whether the node is in AUTO now (a command then not its own
        is foreign).
    """

    def __init__(self, node: TseNode, kind: ActuatorKind, is_auto: Callable[[], bool]) -> None:
        self.node, self.kind, self._is_auto = node, kind, is_auto
        p = node.params
        self.monitor = ActuatorMonitor(kind.label, kind.unit, follow_of(kind, p))
        self._pub = node.create_publisher(Float64, kind.command_topic, COMMAND_QOS)
        node.create_subscription(Float64, kind.command_topic, self._on_command, COMMAND_QOS)
        node.create_subscription(Float64, p[f'{kind.key}_setpoint_topic'], self._on_readback,
                                 MEASUREMENT_SUB_QOS)
        self.not_following: str | None = None

    def apply_parameters(self, p: dict[str, Any]) -> None:
        """Take live changes of the following check."""
        self.monitor.follow = follow_of(self.kind, p)

    # -- traffic ----------------------------------------------------------------------------
    def publish(self, value: float) -> None:
        """Send ``value`` to the actuator (remembered as the controller's own)."""
        value = float(value)
        self.monitor.sent(value)
        self._pub.publish(Float64(data=value))

    def _on_command(self, msg: Float64) -> None:
        now = self.node.now_s()
        if self.monitor.observed(float(msg.data), now, self._is_auto()):
            writers = ', '.join(self.foreign_writers()) or 'unknown'
            self.node.log_once(f'foreign:{self.kind.key}',
                               f'foreign command {msg.data:.6g} {self.kind.unit} on '
                               f'{self.kind.command_topic} while in AUTO (writers: {writers})',
                               level='error')

    def _on_readback(self, msg: Float64) -> None:
        self.monitor.readback(float(msg.data), self.node.now_s())

    def foreign_writers(self) -> list[str]:
        """Fully qualified names of the other nodes publishing on the command topic."""
        me = (self.node.get_name(), self.node.get_namespace())
        topic = self.node.resolve_topic_name(self.kind.command_topic)
        out = []
        for info in self.node.get_publishers_info_by_topic(topic):
            if (info.node_name, info.node_namespace) != me:
                ns = info.node_namespace.rstrip('/')
                out.append(f'{ns}/{info.node_name}')
        return sorted(set(out))

    # -- supervision ------------------------------------------------------------------------
    def reference(self) -> tuple[float | None, str]:
        """``(value, source)`` of the command the actuator holds; None with the reason."""
        ref = self.monitor.reference(self.node.now_s(),
                                     self.node.params['actuator_check.setpoint_max_age_s'])
        if ref is None:
            return None, (f'no {self.kind.label} set-point known: no read-back on '
                          f'{self.node.params[f"{self.kind.key}_setpoint_topic"]} and no '
                          f'command seen on {self.kind.command_topic}; send a manual '
                          'command first')
        return ref.value, ref.source

    def check(self, command: float | None, measured: float | None) -> str | None:
        """Run the following check against the command in force; the failure reason or None."""
        if command is None or not math.isfinite(command):
            return None
        self.not_following = self.monitor.check_following(self.node.now_s(), command, measured)
        return self.not_following

    def restart(self) -> None:
        """A change of mode: the lag state and discrepancy timer start afresh."""
        self.monitor.restart()
        self.not_following = None

    def foreign_alarm(self) -> str | None:
        """The foreign-writer alarm text while it is up, else None."""
        now = self.node.now_s()
        last = self.monitor.foreign_since(now, self.node.params['actuator_check.foreign_alarm_s'])
        if last is None:
            self.node.end_episode(f'foreign:{self.kind.key}', f'{self.kind.command_topic}: no '
                                  'foreign command any more')
            return None
        writers = ', '.join(self.foreign_writers()) or 'unknown'
        return (f'foreign writer on {self.kind.command_topic}: {last[0]:.6g} {self.kind.unit} '
                f'{now - last[1]:.1f} s ago, {self.monitor.foreign_count} foreign commands in '
                f'all (writers: {writers})')

    def values(self) -> dict[str, Any]:
        """Diagnostic key/values."""
        k = self.kind.key
        ref, source = self.reference()
        out: dict[str, Any] = {f'{k}.foreign_commands': self.monitor.foreign_count,
                               f'{k}.offset_{self.kind.suffix}': self.monitor.offset}
        if ref is not None:
            out[f'{k}.actuator_setpoint'] = ref
            out[f'{k}.actuator_setpoint_source'] = source
        if self.not_following:
            out[f'{k}.not_following'] = self.not_following
        return out
