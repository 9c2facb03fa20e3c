"""Test utility node ``command_source``: a stand-in controller publishing actuator commands.

Not part of a production graph: the bridges' fault tests and benchmark need a controller
process they can kill.  Each topic ``topics[i]`` gets
``base[i] + amplitude[i] * sin(2 pi t / period_s)`` (``std_msgs/Float64``) every
``1 / rate_hz`` seconds of wall time, t counted from the node's start.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Any

from rclpy.clock import Clock, ClockType
from std_msgs.msg import Float64

from tse_bringup.base_node import DiagLevel, ParamSpec, TseNode
from tse_bringup.node_main import run_node

__all__ = ['CommandSourceNode', 'main']


def _same_length(p: dict[str, Any]) -> str | None:
    n = len(p['topics'])
    if len(p['base']) != n or len(p['amplitude']) != n:
        return 'topics, base and amplitude must have the same length'
    return None


class CommandSourceNode(TseNode):
    """Publishes sine-wave commands (see the module docstring)."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('command_source', param_specs=[
            ParamSpec('topics', ['drive/screw_speed/command', 'feeder/feed_rate/command'],
                      'command topics', read_only=True),
            ParamSpec('base', [140.0, 6.0], 'mean of each command', read_only=True),
            ParamSpec('amplitude', [5.0, 0.3], 'sine amplitude of each command',
                      read_only=True),
            ParamSpec('period_s', 20.0, 'sine period', 's', 0.1, 1e6, read_only=True),
            ParamSpec('rate_hz', 1.0, 'publish rate', 'Hz', 0.1, 1000.0, read_only=True),
        ], **kwargs)
        reason = _same_length(self.params)
        if reason:
            super().destroy_node()
            raise ValueError(reason)
        self._pubs = [self.create_publisher(Float64, t, 10) for t in self.params['topics']]
        self._t0 = time.monotonic()
        self.sent = 0
        self._timer = self.create_timer(1.0 / self.params['rate_hz'], self._tick,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _tick(self) -> None:
        t = time.monotonic() - self._t0
        w = 2.0 * math.pi * t / self.params['period_s']
        for pub, b, a in zip(self._pubs, self.params['base'], self.params['amplitude']):
            pub.publish(Float64(data=float(b + a * math.sin(w))))
        self.sent += 1

    def diagnostics(self) -> list:
        return [self.make_status(DiagLevel.OK, 'publishing', {'sent': self.sent})]


def main(args: list[str] | None = None) -> int:
    return run_node(CommandSourceNode, args)


if __name__ == '__main__':
    sys.exit(main())
