"""Node ``excitation``: plays designed sequences into the command topics (thin ROS adapter).

The sequence logic is :class:`tse_ident.excitation_player.ExcitationPlayer`; this node
feeds it ROS time and the latest controlled variables and publishes what it returns:

* commands ``drive/screw_speed/command`` (rpm) and/or ``feeder/feed_rate/command`` (kg/h)
  (std_msgs/Float64), rate-limited, starting from the measured actuator value;
* ``excitation/progress`` (Float64, 0-1) every tick, and a progress line on the console every
  10 %;
* ``excitation/metadata`` (std_msgs/String, JSON, transient-local) at the start and at the end:
  the sequences, limits, safe bands, start time and final state, so they go into the bag.

It aborts to the nominal inputs, ramped within the rate limits, on Ctrl-C/SIGTERM (a second
signal stops at once), on the service ``~/abort`` (std_srvs/Trigger), or when
``die/melt_temperature`` / ``die/melt_pressure`` leave their safe bands. With
``controller_mode_topic`` set it waits for ``manual`` on that topic (std_msgs/String) and
stops publishing at once if the controller leaves manual (the controller then owns the
commands). With ``wait_for_receiver`` (default) it also waits until every command topic has a
subscriber, so the first values of a sequence are not lost to discovery. Exit code: 0 after a complete sequence, 3 after an abort, 2 on a configuration
error.

Run it through ``tse-ident excite seq.json`` or ``python -m tse_ident.excitation_node
--ros-args -p sequence_files:=[seq.json]``. Without files, ``design.kind: rbs`` designs the
sequence from parameters (:func:`tse_ident.excitation_design.rbs`: ``design.channel``,
``design.n_values``, ``design.band`` as fractions of Nyquist (eq. 4.9), ``design.levels``,
``design.hold_s``, ``design.seed``), so a scenario file can hold the whole experiment.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64, String
from std_srvs.srv import Trigger
from tse_bringup.base_node import DiagLevel, ParamFileError, ParamSpec, TseNode

from .excitation_design import ExcitationSequence, rbs
from .excitation_player import ChannelPlan, ExcitationPlayer, SafeBand

__all__ = ['ExcitationNode', 'main']

# command topic -> (parameter group, measured topic, unit, nominal, rate limit, min, max):
# thesis ch. 6 (N in [110, 170] rpm, |dN| <= 5 rpm/s; F in [2, 10] kg/h, 0.1 kg/h per s)
_CHANNELS = {
    'drive/screw_speed/command': ('screw_speed', 'drive/screw_speed', 'rpm', 140.0, 5.0,
                                  110.0, 170.0),
    'feeder/feed_rate/command': ('feed_rate', 'feeder/feed_rate', 'kg/h', 6.0, 0.1, 2.0, 10.0),
}
_CVS = {'melt_temperature': ('die/melt_temperature', 'degC', [150.0, 260.0]),
        'melt_pressure': ('die/melt_pressure', 'psi', [0.0, 2000.0])}
EXIT_DONE, EXIT_ABORTED, EXIT_CONFIG = 0, 3, 2


def _band_ok(value) -> str | None:
    v = list(value)
    if len(v) != 2 or not all(isinstance(x, float) and math.isfinite(x) for x in v):
        return 'a safe band is [low, high] with finite floats'
    if not v[0] < v[1]:
        return f'safe band low must be < high, got {v}'
    return None


def _specs() -> list[ParamSpec]:
    specs = [
        ParamSpec('sequence_files', [''], 'excitation sequence JSON files (tse-excitation/1); '
                  'each names its command topic in "channel"', read_only=True),
        ParamSpec('period_s', 0.1, 'command/progress period (ROS time)', 's', 0.01, 10.0,
                  read_only=True),
        ParamSpec('start_delay_s', 0.0, 'wait before the first value (ROS time)', 's', 0.0,
                  3600.0, read_only=True),
        ParamSpec('return_to_nominal', True, 'ramp back to nominal after the sequence',
                  read_only=True),
        ParamSpec('exit_when_done', True, 'end the process when the sequence is over'),
        ParamSpec('controller_mode_topic', '', "std_msgs/String topic with the controller "
                  "mode; play only while it reads 'manual' ('' = not checked)", read_only=True),
        ParamSpec('wait_for_receiver', True, 'start only when every command topic has a '
                  'subscriber (the bridge or simulator), so no value is played into the void',
                  read_only=True),
        ParamSpec('safe_band.enabled', True, 'abort when a controlled variable leaves its band'),
        ParamSpec('design.kind', '', "'rbs': design the sequence from the design.* parameters "
                  "when sequence_files is empty ('' = files only)", read_only=True,
                  choices=('', 'rbs')),
        ParamSpec('design.channel', 'drive/screw_speed/command', 'command topic of the design',
                  read_only=True, choices=tuple(_CHANNELS)),
        ParamSpec('design.n_values', 120, 'number of values', '', 2, 100_000, read_only=True),
        ParamSpec('design.band', [0.0, 0.08], '[omega_L, omega_U], fractions of Nyquist '
                  '(eq. 4.9)', read_only=True, validator=_band_ok),
        ParamSpec('design.levels', [120.0, 160.0], '[low, high] value', '', read_only=True,
                  validator=_band_ok),
        ParamSpec('design.hold_s', 60.0, 'hold time of each value', 's', 1e-3, 1e6,
                  read_only=True),
        ParamSpec('design.seed', 0, 'seed of the design', '', 0, 2**31 - 1, read_only=True),
    ]
    for group, _topic, unit, nominal, rate, lo, hi in _CHANNELS.values():
        specs += [
            ParamSpec(f'{group}.nominal', nominal, 'value to return to', unit, lo, hi),
            ParamSpec(f'{group}.rate_limit', rate, 'largest change per second', f'{unit}/s',
                      1e-6, 1e6),
            ParamSpec(f'{group}.min', lo, 'lowest command', unit, -1e6, 1e6, read_only=True),
            ParamSpec(f'{group}.max', hi, 'highest command', unit, -1e6, 1e6, read_only=True),
        ]
    for name, (_topic, unit, band) in _CVS.items():
        specs.append(ParamSpec(f'safe_band.{name}', band, f'[low, high] of {name}', unit,
                               validator=_band_ok))
    return specs


class ExcitationNode(TseNode):
    """ROS adapter of :class:`ExcitationPlayer` (see module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('excitation', param_specs=_specs(), **kwargs)
        p = self.params
        self.plans = self._plans()
        bands = []
        if p['safe_band.enabled']:
            bands = [SafeBand(topic, *p[f'safe_band.{name}'])
                     for name, (topic, _u, _b) in _CVS.items()]
        self.player = ExcitationPlayer(self.plans, bands,
                                       return_to_nominal=p['return_to_nominal'])
        self.exit_code: int | None = None
        self._cv: dict[str, float | None] = {topic: None for topic, _u, _b in _CVS.values()}
        self._measured: dict[str, float] = {}
        self._mode: str | None = None
        self._last_logged = -1
        self._created = self.get_clock().now().nanoseconds * 1e-9
        self._abort_wall_deadline: float | None = None
        self._pubs = {c.topic: self.create_publisher(Float64, c.topic, 10) for c in self.plans}
        self._progress_pub = self.create_publisher(Float64, 'excitation/progress', 10)
        latched = QoSProfile(depth=10, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                             reliability=ReliabilityPolicy.RELIABLE)
        self._meta_pub = self.create_publisher(String, 'excitation/metadata', latched)
        for topic in self._cv:
            self.create_subscription(Float64, topic,
                                     lambda m, t=topic: self._cv.__setitem__(t, m.data), 10)
        for c in self.plans:
            measured = _CHANNELS[c.topic][1]
            self.create_subscription(Float64, measured, lambda m, t=c.topic:
                                     self._measured.__setitem__(t, m.data), 10)
        if p['controller_mode_topic']:
            self.create_subscription(String, p['controller_mode_topic'], self._on_mode, 10)
        self.create_service(Trigger, '~/abort', self._on_abort)
        self._timer = self.create_timer(p['period_s'], self._tick)
        self.get_logger().info(
            'excitation ready: ' + ', '.join(f'{c.topic} {c.sequence.kind} '
                                             f'{c.sequence.n_values} x {c.sequence.hold_s:g} s'
                                             for c in self.plans) +
            f' ({self.player.duration_s:g} s)')

    # -- set-up -----------------------------------------------------------------------------
    def _plans(self) -> list[ChannelPlan]:
        files = [f for f in self.params['sequence_files'] if f]
        if not files and not self.params['design.kind']:
            raise ParamFileError('sequence_files: give at least one sequence JSON file '
                                 '(or design.kind: rbs)')
        plans = []
        for f in files or [None]:
            try:
                seq = (self._designed() if f is None else
                       ExcitationSequence.from_json(Path(f).read_text(encoding='utf-8')))
            except (OSError, ValueError) as exc:
                raise ParamFileError(f'sequence_files: {f}: {exc}') from None
            topic = seq.channel.strip('/')
            if topic not in _CHANNELS:
                raise ParamFileError(f'sequence_files: {f}: channel {seq.channel!r} is not one '
                                     f'of {sorted(_CHANNELS)}')
            group = _CHANNELS[topic][0]
            p = self.params
            try:
                plans.append(ChannelPlan(topic, seq, p[f'{group}.nominal'],
                                         p[f'{group}.rate_limit'], p[f'{group}.min'],
                                         p[f'{group}.max']))
            except ValueError as exc:
                raise ParamFileError(f'sequence_files: {f}: {exc}') from None
        return plans

    def _designed(self) -> ExcitationSequence:
        """The RBS of the ``design.*`` parameters (thesis sec. 4.5.3, 5.3)."""
        p = self.params
        topic = p['design.channel']
        seq = rbs(p['design.n_values'], p['design.band'], p['design.levels'],
                  p['design.hold_s'], rng=np.random.default_rng(p['design.seed']),
                  unit=_CHANNELS[topic][2], channel=topic)
        return dataclasses.replace(seq, design={**seq.design, 'seed': p['design.seed']})

    # -- callbacks --------------------------------------------------------------------------
    def _on_mode(self, msg: String) -> None:
        self._mode = msg.data.strip().lower()

    def _on_abort(self, _request, response):
        if self.player.finished:
            response.success = False
            response.message = f'nothing to abort: {self.player.state}'
        else:
            self.request_abort('abort service called')
            response.success = True
            response.message = 'ramping to nominal'
        return response

    def request_abort(self, reason: str) -> None:
        """Ramp to nominal (from a signal handler, the service or a test)."""
        if self.player.state == 'idle':
            self.player.abort(reason)
            self._finish()
            return
        if self.player.active and self.player.state != 'aborting':
            self.get_logger().warn(f'excitation abort: {reason}; ramping to nominal')
            self.player.abort(reason)
            # the ramp runs in ROS time: give up after 3x its length of wall time (+10 s)
            self._abort_wall_deadline = time.monotonic() + 3 * self.player.ramp_time_s() + 10.0

    def _publish_meta(self) -> None:
        meta = self.player.metadata()
        meta['node'] = self.get_fully_qualified_name()
        self._meta_pub.publish(String(data=json.dumps(meta, allow_nan=False)))

    def _tick(self) -> None:
        now = self.get_clock().now().nanoseconds * 1e-9
        mode_topic = self.params['controller_mode_topic']
        if self.player.state == 'idle':
            if now - self._created < self.params['start_delay_s']:
                return
            if mode_topic and self._mode != 'manual':
                self.log_once('mode', f'waiting for {mode_topic} = manual (now {self._mode})',
                              'info')
                return
            if self.params['wait_for_receiver']:
                deaf = [t for t, pub in self._pubs.items() if pub.get_subscription_count() == 0]
                if deaf:
                    self.log_once('receiver', 'waiting for a subscriber on '
                                  + ', '.join(deaf), 'info')
                    return
            self.player.start(now, self._measured)
            self.get_logger().info(f'excitation started at t={now:.3f} s')
            self._publish_meta()
        if self.player.finished:
            return
        if mode_topic and self._mode != 'manual':
            self.get_logger().error(f'controller left manual ({self._mode}): excitation stops '
                                    'publishing commands')
            self.player.halt('controller left manual')
            self._finish()
            return
        was = self.player.state
        step = self.player.step(now, self._cv if self.params['safe_band.enabled'] else None)
        if step.state == 'aborting' and was != 'aborting' and self._abort_wall_deadline is None:
            self.get_logger().warn(f'excitation abort: {step.reason}; ramping to nominal')
            self._abort_wall_deadline = time.monotonic() + 3 * self.player.ramp_time_s() + 10.0
        for topic, value in step.commands.items():
            self._pubs[topic].publish(Float64(data=float(value)))
        self._progress_pub.publish(Float64(data=float(step.progress)))
        decile = int(step.progress * 10 + 1e-9)
        if decile != self._last_logged and step.state == 'playing':
            self._last_logged = decile
            c = self.plans[0]
            self.get_logger().info(
                f'excitation {100 * step.progress:3.0f} %: value {step.value_index + 1}/'
                f'{c.sequence.n_values}, {c.topic} = {step.commands[c.topic]:.4g} '
                f'{c.sequence.unit}'.rstrip())
        if self.player.finished:
            self._finish()
        elif (self._abort_wall_deadline is not None
              and time.monotonic() > self._abort_wall_deadline):
            self.get_logger().error('abort ramp did not finish in time (is ROS time '
                                    'advancing?): leaving the commands where they are')
            self.player.halt(f'{self.player.reason} (ramp timed out)')
            self._finish()

    def _finish(self) -> None:
        self._publish_meta()
        state = self.player.state
        if state == 'done':
            self.get_logger().info('excitation done: commands back at nominal'
                                   if self.params['return_to_nominal'] else 'excitation done')
            self.exit_code = EXIT_DONE
        else:
            self.get_logger().warn(f'excitation aborted: {self.player.reason}')
            self.exit_code = EXIT_ABORTED

    def flush(self, timeout_s: float = 2.0) -> None:
        """Wait until subscribers acknowledged the last commands and metadata (before exit)."""
        from rclpy.duration import Duration

        for pub in [self._meta_pub, self._progress_pub, *self._pubs.values()]:
            pub.wait_for_all_acked(Duration(seconds=timeout_s))

    def diagnostics(self):
        level = DiagLevel.OK if self.player.state != 'aborted' else DiagLevel.WARN
        return [self.make_status(level, self.player.state, {
            'reason': self.player.reason, 'duration_s': self.player.duration_s,
            'commands': json.dumps(self.player.commands)})]


def main(args: list[str] | None = None) -> int:
    """Run the node; the first SIGINT/SIGTERM aborts with a ramp, a second one stops at once."""
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from tse_bringup.middleware import MiddlewareConfigError, configure_middleware

    try:
        configure_middleware()
    except MiddlewareConfigError as exc:
        print(f'[tse] {exc}', file=sys.stderr)
        return EXIT_CONFIG
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rcl raises RCLError for malformed arguments
        print(f'[tse] cannot initialise ROS: {exc}', file=sys.stderr)
        return EXIT_CONFIG
    node = None
    signals = {'count': 0}
    try:
        try:
            node = ExcitationNode()
        except (ParamFileError, ValueError) as exc:
            print(f'[tse] configuration error: {exc}', file=sys.stderr)
            return EXIT_CONFIG

        def on_signal(signum, _frame):
            signals['count'] += 1
            if signals['count'] > 1 or node.player.finished:
                raise KeyboardInterrupt
            node.request_abort(f'signal {signal.Signals(signum).name}')

        signal.signal(signal.SIGINT, on_signal)
        signal.signal(signal.SIGTERM, on_signal)
        ex = SingleThreadedExecutor()
        ex.add_node(node)
        while rclpy.ok():
            ex.spin_once(timeout_sec=0.1)
            if node.exit_code is not None and (node.params['exit_when_done']
                                               or signals['count']):
                break
        node.flush()
        return node.exit_code if node.exit_code is not None else EXIT_ABORTED
    except (KeyboardInterrupt, ExternalShutdownException):
        return EXIT_ABORTED
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
