"""Node tests of ``quality_controller`` over loopback DDS, driven by a test-owned /clock."""
from __future__ import annotations

import math

import pytest

from tse_bringup.lab_result import (BLEND_COMMAND_TOPIC, BLEND_TOPIC, MELT_INDEX_TOPIC,
                                    QUALITY_STATUS_TOPIC, SOFT_SENSOR_STATUS_TOPIC)
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode

NS = '/tse'
FQN = f'{NS}/quality_controller'
TS = 2.0
MI_30 = 1.8301458283305128        # the model's MI of 30 % HDPE1
MI_70 = 3.212858729057578


class Rig:
    """The test side: soft sensor, feeders (perfect: they hold the last command) and /clock."""

    def __init__(self, client: TestNode) -> None:
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64, String
        self.client = client
        n = client.node
        self.pubs = {'mi': n.create_publisher(Float64, f'{NS}/{MELT_INDEX_TOPIC}', 10),
                     'status': n.create_publisher(String, f'{NS}/{SOFT_SENSOR_STATUS_TOPIC}',
                                                  10),
                     'blend': n.create_publisher(Float64, f'{NS}/{BLEND_TOPIC}', 10),
                     'feed': n.create_publisher(Float64, f'{NS}/feeder/feed_rate', 10)}
        self.clock = n.create_publisher(Clock, '/clock', 10)
        self.status = client.subscribe(String, f'{NS}/{QUALITY_STATUS_TOPIC}')
        self.cmds = client.subscribe(Float64, f'{NS}/{BLEND_COMMAND_TOPIC}')
        self.sp = client.subscribe(Float64, f'{NS}/quality/melt_index/setpoint')
        self.values = {'mi': MI_30, 'status': 'ok', 'blend': 0.3, 'feed': 6.0}
        self.t = 0.0
        self._seen = 0

    def wait_discovery(self) -> None:
        self.client.wait_until(
            lambda: all(p.get_subscription_count() > 0 for p in self.pubs.values())
            and self.clock.get_subscription_count() > 0
            and self.client.node.count_publishers(f'{NS}/{QUALITY_STATUS_TOPIC}') > 0,
            60.0, what='quality_controller discovered')

    def _clock(self):
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock
        return Clock(clock=Time(sec=int(self.t), nanosec=int(round((self.t % 1) * 1e9))))

    def prime(self) -> None:
        for _ in range(30):
            self.t += TS
            self.clock.publish(self._clock())
            try:
                self.client.wait_until(lambda: len(self.status) > 0, 1.0, what='first step')
                return
            except TimeoutError:
                continue
        raise TimeoutError('quality_controller never stepped')

    def tick(self, cmd: bool = False) -> str:
        """Publish the inputs, advance /clock one sample, wait for the step's status."""
        from std_msgs.msg import Float64, String
        if len(self.cmds) > self._seen:           # the feeders follow the last command
            self.values['blend'] = self.cmds[-1].data
            self._seen = len(self.cmds)
        for key, pub in self.pubs.items():
            value = self.values[key]
            pub.publish(String(data=value) if key == 'status' else Float64(data=value))
        self.client.spin(0.05)
        self.t += TS
        n0, c0 = len(self.status), len(self.cmds)
        stamp = self._clock()

        def stepped() -> bool:
            self.clock.publish(stamp)            # /clock is best effort: repeat until seen
            return len(self.status) > n0 and (not cmd or len(self.cmds) > c0)
        self.client.wait_until(stepped, 20.0, what=f'step at {self.t}')
        return self.status[-1].data


@pytest.fixture(scope='module')
def rig(domain):
    proc = NodeSubprocess('tse_mpc.quality_controller_node', domain, namespace=NS,
                          params={'use_sim_time': True, 'stale_timeout_s': 3.0})
    client = TestNode(domain)
    r = Rig(client)
    try:
        r.wait_discovery()
        r.prime()
        yield proc, client, r
    finally:
        client.close()
        proc.stop()


def test_manual_sends_nothing_and_a_bad_setpoint_is_refused_with_the_reason(rig):
    from std_srvs.srv import SetBool
    proc, client, r = rig
    res = client.call(SetBool, f'{FQN}/enable', SetBool.Request(data=True))
    assert not res.success and 'missing or older than' in res.message, res.message
    codes = [r.tick() for _ in range(3)]
    assert codes[-1] == 'manual', (codes, proc.output())
    # the descriptor's range is rclpy's check (NaN included), the reach the node's
    for value, reason in ((math.nan, 'out of range Min: 0.1, Max: 100.0, value: nan'),
                          (6.0, 'outside what the blend can reach: 1.2..4.9 g/10 min'),
                          (0.5, 'outside what the blend can reach'),
                          (200.0, 'out of range'), (-1.0, 'out of range'),
                          ('high', 'type')):
        res = client.set_parameters(FQN, {'setpoint.melt_index': value})[0]
        assert not res.successful and reason in res.reason, (value, res.reason)
    res = client.set_parameters(FQN, {'ts_s': 1.0})[0]
    assert not res.successful and 'read-only' in res.reason
    res = client.set_parameters(FQN, {'blend.max': 0.0})[0]
    assert not res.successful and 'need 0 <= min < max <= 1' in res.reason, res.reason
    # bounds that leave the set-point out of reach are refused too
    res = client.set_parameters(FQN, {'blend.min': 0.8})[0]
    assert not res.successful and 'set-point 1.83 g/10 min is outside what the blend can ' \
        'reach: 3.698..4.9 g/10 min with the blend in [0.8, 1]' in res.reason, res.reason
    assert client.get_parameters(FQN, ['setpoint.melt_index']) == [1.83]
    for _ in range(2):
        assert r.tick() == 'manual'
    assert not r.cmds, 'MANUAL sends nothing'
    assert r.sp[-1].data == 1.83
    desc = client.describe_parameters(FQN, ['setpoint.melt_index'])[0]
    rng = desc.floating_point_range[0]
    assert (rng.from_value, rng.to_value) == (0.1, 100.0) and 'g/10 min' in desc.description


def test_enable_is_bumpless_from_the_measured_blend(rig):
    from std_srvs.srv import SetBool
    proc, client, r = rig
    r.values['mi'] = 2.4                   # far from the set-point: no kick on the first move
    r.tick()
    res = client.call(SetBool, f'{FQN}/enable', SetBool.Request(data=True))
    assert res.success and res.message == 'AUTO from the measured blend 0.3', res.message
    assert r.tick(cmd=True).startswith('ok')
    assert len(r.cmds) == 1 and r.cmds[-1].data == 0.3
    r.values['mi'] = MI_30
    r.tick(cmd=True)
    assert abs(r.cmds[-1].data - 0.3) <= 0.02 * TS + 1e-12


def test_setpoint_change_plays_the_grade_change_within_the_limits(rig):
    proc, client, r = rig
    res = client.set_parameters(FQN, {'setpoint.melt_index': MI_70})[0]
    assert res.successful, res.reason
    codes, prev = [], r.cmds[-1].data
    for _ in range(6):
        codes.append(r.tick(cmd=True))
        assert abs(r.cmds[-1].data - prev) <= 0.02 * TS + 1e-12
        prev = r.cmds[-1].data
    assert codes[0].startswith('transition: grade change 1.83 -> 3.213 g/10 min'), codes[0]
    assert all(c.startswith('transition') for c in codes), codes
    assert prev > 0.45 and r.sp[-1].data == MI_70
    bad = client.set_parameters(FQN, {'setpoint.melt_index': 5.5})[0]
    assert not bad.successful and 'outside what the blend can reach' in bad.reason
    assert r.tick(cmd=True).startswith('transition') and r.sp[-1].data == MI_70


def test_hold_on_a_soft_sensor_hold_and_manual_again(rig):
    from std_srvs.srv import SetBool
    proc, client, r = rig
    r.values['status'] = 'hold: T_m implausible'
    code = r.tick(cmd=True)
    assert code.startswith('hold_measurement') and 'hold: T_m implausible' in code, code
    r.values['status'] = 'ok'
    res = client.call(SetBool, f'{FQN}/enable', SetBool.Request(data=False))
    assert res.success and res.message == 'MANUAL'
    n = len(r.cmds)
    assert [r.tick() for _ in range(2)] == ['manual', 'manual']
    assert len(r.cmds) == n
