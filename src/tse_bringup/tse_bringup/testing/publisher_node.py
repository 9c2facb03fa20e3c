"""Test utility: a node publishing Float64 topics at a fixed rate (a stand-in source).

Not part of any production graph; used by the launcher, recorder and middleware tests and the
benchmarks where the real simulator is not what is under test.
"""
from __future__ import annotations

import sys

from rclpy.clock import Clock, ClockType
from std_msgs.msg import Float64

from tse_bringup.base_node import DiagLevel, ParamSpec, TseNode
from tse_bringup.node_main import run_node


class PublisherNode(TseNode):
    """Publishes ``count`` messages (0 = forever) on each topic at ``rate_hz`` wall time."""

    def __init__(self, **kwargs) -> None:
        super().__init__('test_publisher', param_specs=[
            ParamSpec('topics', ['value'], 'topics to publish (std_msgs/Float64)'),
            ParamSpec('rate_hz', 10.0, 'publish rate', 'Hz', 0.1, 10000.0, read_only=True),
            ParamSpec('count', 0, 'messages per topic (0 = forever)', '', 0, 10_000_000),
            ParamSpec('exit_code', -1, 'exit with this code after count messages '
                      '(-1 = keep running)', '', -1, 255),
        ], **kwargs)
        self._pubs = [self.create_publisher(Float64, t, 1000) for t in self.params['topics']]
        self.sent = 0
        self._timer = self.create_timer(1.0 / self.params['rate_hz'], self._tick,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _tick(self) -> None:
        count = self.params['count']
        if count and self.sent >= count:
            if self.params['exit_code'] >= 0:
                sys.exit(self.params['exit_code'])
            return
        for pub in self._pubs:
            pub.publish(Float64(data=float(self.sent)))
        self.sent += 1

    def diagnostics(self):
        return [self.make_status(DiagLevel.OK, 'publishing', {'sent': self.sent})]


def main(args=None) -> int:
    return run_node(PublisherNode, args)


if __name__ == '__main__':
    sys.exit(main())
