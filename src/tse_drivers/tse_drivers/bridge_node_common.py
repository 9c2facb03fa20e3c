"""What the two bridge nodes share: the hand-off from the I/O thread, parameters, diagnostics.

The device links call ``on_sample`` / ``on_log`` in their own asyncio thread.
:class:`Handoff` puts those events on a thread-safe queue and triggers a guard condition, so
the executor thread drains the queue at once (no polling timer, no added period) and does all
publishing and logging itself.  :class:`BridgeNode` wires a link to its node: hand-off,
publishing, command subscriptions, the stale check, ``command_mode`` and shutdown.
"""
from __future__ import annotations

import math
import queue
import time
from collections.abc import Callable, Iterable, Mapping
from functools import partial
from typing import Any

import numpy as np
from rclpy.clock import Clock, ClockType
from std_msgs.msg import Float64

from tse_bringup.base_node import DiagLevel, ParamSpec, TseNode, scheduling_specs
from tse_drivers.backoff import BackoffSettings
from tse_drivers.bridge_stats import LatencyWindow
from tse_drivers.command_guard import CommandVerdict
from tse_drivers.device_link import DeviceLink, Sample
from tse_drivers.setup_node import SetupNode

__all__ = ['Handoff', 'RECONNECT_SPECS', 'COMMAND_MODE_SPEC', 'COMMAND_WAKE_SPECS',
           'command_wake_from', 'backoff_from', 'format_value',
           'connection_status', 'channels_status', 'command_status', 'counters_status',
           'on_command', 'CounterDelta', 'BridgeNode']

COMMAND_MODE_SPEC = ParamSpec(
    'command_mode', 'remote', "'remote': commands are written through the guard; 'local': "
    'nothing is written and the guard tracks the device (bumpless return to remote)',
    choices=('remote', 'local'))

#: The on-arrival command service of both links (``write_on_command``,
#: ``min_command_interval_s`` of their settings; defaults of the settings dataclasses).
COMMAND_WAKE_SPECS = (
    ParamSpec('write_on_command', True, 'serve an accepted command at once (read-back of the '
              'set-point, then the guarded write) instead of at the next command/poll cycle '
              'only; false: only the cycle writes', read_only=True),
    ParamSpec('min_command_interval_s', 0.02, 'shortest time between two on-arrival command '
              'services; commands arriving faster are coalesced (the latest wins)', 's',
              0.001, 1.0, read_only=True),
    *scheduling_specs('the I/O thread and of the thread that takes the commands'),
)


def command_wake_from(params: Mapping[str, Any]) -> dict[str, Any]:
    """Keyword arguments of a link's settings from the :data:`COMMAND_WAKE_SPECS` parameters."""
    return {'write_on_command': params['write_on_command'],
            'min_command_interval_s': params['min_command_interval_s']}


#: ``reconnect.<field>`` parameter of each BackoffSettings field: description, unit, range.
_RECONNECT_FIELDS = {
    'initial_s': ('first reconnect delay', 's', 0.01, 60.0),
    'factor': ('delay growth per failed attempt', '', 1.0, 10.0),
    'max_s': ('longest reconnect delay', 's', 0.01, 300.0),
    'jitter': ('relative random jitter of each delay', '', 0.0, 0.9),
}

_DEFAULT_BACKOFF = BackoffSettings()

#: The reconnect schedule (defaults: :class:`BackoffSettings`) and the seed of its jitter.
RECONNECT_SPECS = (
    *(ParamSpec(f'reconnect.{name}', getattr(_DEFAULT_BACKOFF, name), text, unit, low, high,
                read_only=True)
      for name, (text, unit, low, high) in _RECONNECT_FIELDS.items()),
    ParamSpec('seed', 0, 'seed of the reconnect jitter', '', 0, 2 ** 31 - 1, read_only=True),
)


def backoff_from(params: Mapping[str, Any]) -> BackoffSettings:
    """Backoff settings from the ``reconnect.*`` parameters."""
    return BackoffSettings(**{name: params[f'reconnect.{name}'] for name in _RECONNECT_FIELDS})


class Handoff:
    """Thread-safe hand-off of link events to the node's executor.

    Parameters
    ----------
    node : TseNode
        The bridge node (owns the guard condition).
    on_sample : callable
        Called in the executor thread with each sample.
    """

    def __init__(self, node: TseNode, on_sample: Callable[[Any], None]) -> None:
        self._node = node
        self._on_sample = on_sample
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._gc = node.create_guard_condition(self._drain)
        self.closed = False

    def put_sample(self, sample: Any) -> None:
        """I/O thread: queue a sample and wake the executor."""
        self._q.put(('sample', sample))
        self._wake()

    def put_log(self, level: str, message: str) -> None:
        """I/O thread: queue a log line."""
        self._q.put(('log', (level, message)))
        self._wake()

    def _wake(self) -> None:
        if self.closed:
            return
        try:
            self._gc.trigger()
        except Exception:  # the node is being destroyed
            self.closed = True

    def _drain(self) -> None:
        log = self._node.get_logger()
        while True:
            try:
                kind, item = self._q.get_nowait()
            except queue.Empty:
                return
            if kind == 'sample':
                self._on_sample(item)
            else:
                level, message = item
                # rclpy wants one severity per call site: one line per level.
                if level == 'error':
                    log.error(message)
                elif level == 'warn':
                    log.warning(message)
                else:
                    log.info(message)


def on_command(node: TseNode, topic: str, verdict: CommandVerdict) -> None:
    """Log a refused or clamped command once per episode."""
    key = f'command:{topic}'
    if verdict.reason:
        node.log_once(key, f'{topic}: {verdict.reason}')
    else:
        node.end_episode(key, f'{topic}: commands accepted again')


def format_value(v: Any) -> str:
    if v is None:
        return '-'
    if isinstance(v, float):
        return 'nan' if math.isnan(v) else f'{v:.6g}'
    return str(v)


def connection_status(node: TseNode, conn: Mapping[str, Any], extra: Mapping[str, Any]
                      ) -> Any:
    """ERROR unless connected; outage count and durations in the values."""
    state = conn['state']
    values = {**extra, 'state': state, 'state_age_s': conn['state_age_s'],
              'connects': conn['connects'], 'outages': conn['outages'],
              'last_outage_s': format_value(conn['last_outage_s']),
              'current_outage_s': format_value(conn['current_outage_s']),
              'last_error': conn['last_error'] or '-'}
    if state == 'connected':
        return node.make_status(DiagLevel.OK, 'connected', values, component='connection')
    msg = f'not connected ({state})'
    if conn['last_error']:
        msg += f': {conn["last_error"]}'
    return node.make_status(DiagLevel.ERROR, msg, values, component='connection')


def channels_status(node: TseNode, channels: Mapping[str, Mapping[str, Any]]) -> Any:
    """ERROR naming the stale topics (they are not published); age and rate of each."""
    values: dict[str, Any] = {}
    stale = []
    for topic, c in channels.items():
        age = c['age_s']
        values[f'{topic}.age_ms'] = '-' if age is None else f'{age * 1e3:.0f}'
        values[f'{topic}.rate_hz'] = f"{c['rate_hz']:.1f}"
        if c['stale']:
            stale.append(topic)
    if stale:
        return node.make_status(DiagLevel.ERROR, f'stale (not published): {", ".join(stale)}',
                                values, component='channels')
    return node.make_status(DiagLevel.OK, f'{len(channels)} channels fresh', values,
                            component='channels')


class CounterDelta:
    def __init__(self) -> None:
        self.prev: dict[str, int] = {}

    def grew(self, counters: Mapping[str, int], keys: list[str]) -> dict[str, int]:
        out = {k: counters.get(k, 0) - self.prev.get(k, 0) for k in keys}
        self.prev = dict(counters)
        return {k: v for k, v in out.items() if v > 0}


def counters_status(node: TseNode, counters: Mapping[str, int], error_keys: list[str],
                    delta: CounterDelta, latency: LatencyWindow,
                    extra: Mapping[str, Any] | None = None) -> Any:
    """WARN when any error counter grew since the previous report; all counters as values."""
    grew = delta.grew(counters, error_keys)
    values: dict[str, Any] = dict(sorted(counters.items()))
    p50, p99 = latency.percentile_ms(50.0), latency.percentile_ms(99.0)
    values['bridge_latency_p50_ms'] = format_value(p50)
    values['bridge_latency_p99_ms'] = format_value(p99)
    values.update(extra or {})
    if grew:
        text = ', '.join(f'{k} +{v}' for k, v in grew.items())
        return node.make_status(DiagLevel.WARN, f'errors since last report: {text}', values,
                                component='errors')
    return node.make_status(DiagLevel.OK, 'no new errors', values, component='errors')


def _foreign_problem(topic: str, c: Mapping[str, Any], seen: dict[str, int] | None
                     ) -> str | None:
    """The foreign set-point part of a command's status (open, or closed since last report)."""
    episodes = int(c.get('foreign_episodes') or 0)
    new = seen is not None and episodes > seen.get(topic, 0)
    if seen is not None:
        seen[topic] = episodes
    if c.get('foreign_value') is not None:
        return (f'foreign set-point {format_value(c["foreign_value"])} in the device (bridge '
                f'wrote {format_value(c.get("foreign_written"))}): restoring, at '
                f'{format_value(c.get("output"))}, returning to {format_value(c.get("goal"))} '
                f'within {format_value(c.get("rate_limit_per_s"))}/s')
    if new:
        # Began and ended between two reports: still shown once.
        return (f'foreign set-point {format_value(c.get("last_foreign_value"))} was undone in '
                f'{format_value(c.get("last_foreign_episode_s"))} s')
    return None


def command_status(node: TseNode, topic: str, c: Mapping[str, Any], connected: bool,
                   seen: dict[str, int] | None = None) -> Any:
    """ERROR while a foreign set-point is undone, the watchdog holds/ramps or the device is
    below the bounds at a take-over; state and values.

    ``seen`` (topic -> foreign episodes already reported, kept by the caller) makes an episode
    that began and ended between two reports show once as ERROR too.
    """
    values = {k: format_value(v) for k, v in c.items()}
    state = c.get('state', 'none')
    comp = f'command {topic}'
    problems = []
    foreign = _foreign_problem(topic, c, seen)
    if foreign:
        problems.append(foreign)
    if c.get('watchdog_tripped'):
        age = c.get('command_age_s')
        problems.append(f'watchdog: no command for {format_value(age)} s, '
                        f'{state.replace("watchdog_", "")} at {format_value(c.get("output"))}')
    if problems:
        return node.make_status(DiagLevel.ERROR, '; '.join(problems), values, component=comp)
    if state == 'out_of_bounds':
        return node.make_status(
            DiagLevel.ERROR, f'device at {format_value(c.get("output"))} is below the bounds '
            f'{c.get("bounds", "")}: not taken over until it is inside', values, component=comp)
    if state == 'unsynced':
        level = DiagLevel.WARN if connected else DiagLevel.ERROR
        return node.make_status(level, 'device value unknown: nothing written', values,
                                component=comp)
    return node.make_status(DiagLevel.OK, state, values, component=comp)


class BridgeNode(SetupNode):
    """Base of the bridge nodes: owns ``self.link`` and ``self._handoff``, stops them once.

    A subclass's ``_setup`` creates ``self._pubs`` (topic -> ``Float64`` publisher, the
    link's topics and set-point topics), then calls :meth:`_start_link`.
    """

    def _start_link(self, make_link: Callable[..., DeviceLink],
                    command_topics: Iterable[str]) -> None:
        """Hand-off, link, command subscriptions and the stale check; starts the link.

        ``make_link(on_sample=, on_log=, rng=, on_setpoint=)`` builds the link; the jitter
        is seeded with the ``seed`` parameter.
        """
        self._episodes_seen: dict[str, int] = {}
        self.latency = LatencyWindow()
        self._delta = CounterDelta()
        self._handoff = Handoff(self, self._publish)
        self.link = make_link(on_sample=self._handoff.put_sample, on_log=self._handoff.put_log,
                              rng=np.random.default_rng(self.params['seed']),
                              on_setpoint=self._handoff.put_sample)
        for topic in command_topics:
            self.create_subscription(Float64, topic, partial(self._on_command, topic), 10)
        self._stale_timer = self.create_timer(
            0.1, self._check_stale, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.link.start()
        self.apply_realtime_priority()     # every thread, the I/O thread started just now too

    def _publish(self, s: Sample) -> None:
        self._pubs[s.topic].publish(Float64(data=s.value))
        self.latency.add(time.time() - s.received_wall)

    def _on_command(self, topic: str, msg: Float64) -> None:
        on_command(self, topic, self.link.command(topic, msg.data))

    def _stale_timeout_text(self) -> str:
        """The stale timeout as the stale log line names it ("within ...")."""
        raise NotImplementedError

    def _check_stale(self) -> None:
        went, back = self.link.stale_transitions()
        if went:
            self.get_logger().error(f'stale (no valid value within {self._stale_timeout_text()}'
                                    f', not published): {", ".join(went)}')
        if back:
            self.get_logger().info(f'fresh again: {", ".join(back)}')

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if 'command_mode' in changed:
            self.link.set_remote(changed['command_mode'] == 'remote')
            self.get_logger().info(f'command mode: {changed["command_mode"]}')

    def _destroy_unfinished(self) -> None:
        self.destroy_node()  # on_shutdown copes with a link never built or never started

    def on_shutdown(self) -> None:
        """Stop the link (closes its session or port); idempotent."""
        if hasattr(self, 'link'):
            self._handoff.closed = True
            self.link.stop()

    def destroy_node(self) -> None:
        self.on_shutdown()
        super().destroy_node()
