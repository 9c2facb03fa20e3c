"""Lock-step test rig of a 2x2 controller node (``mpc``, ``pi_controller``) over real DDS.

The test side plays the plant and the actuators: every :meth:`ControllerRig.tick` publishes
the measurements (T_m, filtered P_m, N, F) and the actuators' read-back set-points, advances
a test-owned ``/clock`` by one controller sample and waits for the node's status of that
step, so the loop runs in lock step and fast. With ``follow`` (default) the actuators are
perfect: they hold the last command the node sent and the measured N and F equal it; a test
that plays a tripped drive, a stalled feeder or a wrong sensor sets ``follow = False`` and
writes ``values`` / ``setpoints`` itself.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from tse_bringup.testing.ros_processes import TestNode

__all__ = ['ControllerRig']


class ControllerRig:
    """Test side of a 2x2 controller node in namespace ``ns``.

    Parameters
    ----------
    client : TestNode
    node : str
        Node name (for messages).
    status : str
        Status topic, relative (``mpc/status``, ``pi/status``).
    ns : str
        Namespace of the node under test.
    ts_s : float
        Controller sample time: the /clock step of one tick, s.
    """

    def __init__(self, client: TestNode, node: str = 'mpc', status: str = 'mpc/status',
                 ns: str = '/tse', ts_s: float = 1.0) -> None:
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64, Float64MultiArray, String
        self.client, self.node, self.ns, self.ts_s = client, node, ns, ts_s
        n = client.node
        self.pubs = {k: n.create_publisher(Float64, f'{ns}/{t}', 10) for k, t in (
            ('tm', 'die/melt_temperature'), ('pm', 'die/melt_pressure/filtered'),
            ('n', 'drive/screw_speed'), ('f', 'feeder/feed_rate'))}
        self.sp_pubs = {k: n.create_publisher(Float64, f'{ns}/{t}', 10) for k, t in (
            ('n', 'drive/screw_speed/setpoint'), ('f', 'feeder/feed_rate/setpoint'))}
        self.clock = n.create_publisher(Clock, '/clock', 10)
        self.status_topic = f'{ns}/{status}'
        self.status = client.subscribe(String, self.status_topic)
        self.cmd_n = client.subscribe(Float64, f'{ns}/drive/screw_speed/command')
        self.cmd_f = client.subscribe(Float64, f'{ns}/feeder/feed_rate/command')
        self.pred = client.subscribe(Float64MultiArray, f'{ns}/mpc/predicted_outputs')
        self.plan = client.subscribe(Float64MultiArray, f'{ns}/mpc/planned_moves')
        self.solve = client.subscribe(Float64, f'{ns}/mpc/solve_time')
        self.t = 0.0
        self.values = {'tm': 211.0, 'pm': 350.0, 'n': 140.0, 'f': 6.0}
        self.setpoints: dict[str, float | None] = {'n': 140.0, 'f': 6.0}
        self.follow = True
        self._seen = (0, 0)

    def wait_discovery(self, timeout_s: float = 60.0) -> None:
        self.client.wait_until(
            lambda: all(p.get_subscription_count() > 0 for p in self.pubs.values())
            and all(p.get_subscription_count() > 0 for p in self.sp_pubs.values())
            and self.clock.get_subscription_count() > 0
            and self.client.node.count_publishers(self.status_topic) > 0,
            timeout_s, what=f'{self.node} discovered')

    def _actuators(self) -> None:
        """Perfect actuators: hold the latest command sent, and measure it."""
        if not self.follow:
            return
        if len(self.cmd_n) > self._seen[0]:
            self.setpoints['n'] = self.cmd_n[-1].data
        if len(self.cmd_f) > self._seen[1]:
            self.setpoints['f'] = self.cmd_f[-1].data
        self._seen = (len(self.cmd_n), len(self.cmd_f))
        for k in ('n', 'f'):
            if self.setpoints[k] is not None:
                self.values[k] = self.setpoints[k]

    def publish(self, skip: tuple[str, ...] = ()) -> None:
        """Publish the measurements and read-backs not in ``skip`` ('sp' skips both)."""
        from std_msgs.msg import Float64
        self._actuators()
        for key, pub in self.pubs.items():
            if key not in skip:
                pub.publish(Float64(data=float(self.values[key])))
        if 'sp' not in skip:
            for key, pub in self.sp_pubs.items():
                if self.setpoints[key] is not None:
                    pub.publish(Float64(data=float(self.setpoints[key])))

    def tick(self, skip: tuple[str, ...] = (), cmd: bool = False) -> str:
        """Publish (except ``skip``), advance /clock one sample, wait for one step (and, with
        ``cmd``, for its two commands: topics are not ordered among each other)."""
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock
        self.publish(skip)
        self.client.spin(0.05)
        self.t += self.ts_s
        n0, c0, f0 = len(self.status), len(self.cmd_n), len(self.cmd_f)
        stamp = Clock(clock=Time(sec=int(self.t), nanosec=int(round((self.t % 1) * 1e9))))

        def stepped() -> bool:
            # /clock is best-effort for its subscribers: repeat the (same) time until seen
            self.clock.publish(stamp)
            return len(self.status) > n0 and (
                not cmd or (len(self.cmd_n) > c0 and len(self.cmd_f) > f0))
        self.client.wait_until(stepped, 20.0, what=f'step at {self.t}')
        return self.status[-1].data

    def prime(self) -> None:
        """Advance /clock until the node has stepped once: its timer is created last in its
        constructor, so a first /clock that arrives earlier only starts the timer."""
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock
        for _ in range(30):
            self.t += self.ts_s
            self.clock.publish(Clock(clock=Time(sec=int(self.t), nanosec=0)))
            try:
                self.client.wait_until(lambda: len(self.status) > 0, 1.0, what='first step')
                return
            except TimeoutError:
                continue
        raise TimeoutError(f'{self.node} never stepped')

    def commands(self) -> np.ndarray:
        """The last [N, F] commands received."""
        return np.array([self.cmd_n[-1].data, self.cmd_f[-1].data])

    def command_history(self) -> dict[str, list[float]]:
        return {'n': [m.data for m in self.cmd_n], 'f': [m.data for m in self.cmd_f]}

    def describe(self) -> dict[str, Any]:
        return {'t': self.t, 'values': dict(self.values), 'setpoints': dict(self.setpoints)}
