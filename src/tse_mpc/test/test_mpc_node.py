"""Node tests of ``mpc`` over loopback DDS, driven by a test-owned /clock (sim time).

Each tick publishes the measurements, then advances /clock by t_s = 1 s and waits for the
node's ``mpc/status`` of that step, so the loop runs in lock step and fast.
"""
from __future__ import annotations

import numpy as np
import pytest

from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode

NS = '/tse'
FQN = f'{NS}/mpc'


class Rig:
    """Test side: measurement publishers, /clock, and every output of the node."""

    def __init__(self, client: TestNode, node: str = 'mpc', status: str = 'mpc/status'):
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64, Float64MultiArray, String
        self.client, self.node = client, node
        n = client.node
        self.pubs = {k: n.create_publisher(Float64, f'{NS}/{t}', 10) for k, t in (
            ('tm', 'die/melt_temperature'), ('pm', 'die/melt_pressure/filtered'),
            ('n', 'drive/screw_speed'), ('f', 'feeder/feed_rate'))}
        self.clock = n.create_publisher(Clock, '/clock', 10)
        self.status_topic = f'{NS}/{status}'
        self.status = client.subscribe(String, self.status_topic)
        self.cmd_n = client.subscribe(Float64, f'{NS}/drive/screw_speed/command')
        self.cmd_f = client.subscribe(Float64, f'{NS}/feeder/feed_rate/command')
        self.pred = client.subscribe(Float64MultiArray, f'{NS}/mpc/predicted_outputs')
        self.plan = client.subscribe(Float64MultiArray, f'{NS}/mpc/planned_moves')
        self.solve = client.subscribe(Float64, f'{NS}/mpc/solve_time')
        self.t = 0.0
        self.values = {'tm': 211.0, 'pm': 350.0, 'n': 140.0, 'f': 6.0}

    def wait_discovery(self):
        self.client.wait_until(
            lambda: all(p.get_subscription_count() > 0 for p in self.pubs.values())
            and self.clock.get_subscription_count() > 0
            and self.client.node.count_publishers(self.status_topic) > 0,
            60.0, what=f'{self.node} discovered')

    def tick(self, skip=(), cmd=False):
        """Publish the measurements (except ``skip``), advance /clock 1 s, wait one step
        (and, with ``cmd``, for its two commands: topics are not ordered among each other)."""
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64
        for key, pub in self.pubs.items():
            if key not in skip:
                pub.publish(Float64(data=float(self.values[key])))
        self.client.spin(0.05)
        self.t += 1.0
        n0, c0, f0 = len(self.status), len(self.cmd_n), len(self.cmd_f)
        stamp = Clock(clock=Time(sec=int(self.t), nanosec=0))

        def stepped():
            # /clock is best-effort for its subscribers: repeat the (same) time until seen
            self.clock.publish(stamp)
            return len(self.status) > n0 and (
                not cmd or (len(self.cmd_n) > c0 and len(self.cmd_f) > f0))
        self.client.wait_until(stepped, 20.0, what=f'step at {self.t}')
        return self.status[-1].data

    def prime(self):
        """Advance /clock until the node has stepped once: its timer is created last in its
        constructor, so a first /clock that arrives earlier only starts the timer."""
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock
        for _ in range(30):
            self.t += 1.0
            self.clock.publish(Clock(clock=Time(sec=int(self.t), nanosec=0)))
            try:
                self.client.wait_until(lambda: len(self.status) > 0, 1.0, what='first step')
                return
            except TimeoutError:
                continue
        raise TimeoutError(f'{self.node} never stepped')

    def commands(self):
        return np.array([self.cmd_n[-1].data, self.cmd_f[-1].data])


@pytest.fixture(scope='module')
def rig(domain):
    proc = NodeSubprocess('tse_mpc.mpc_node', domain, namespace=NS, params={
        'use_sim_time': True, 'stale_timeout_s': 2.5, 'fault_timeout_s': 3.0})
    client = TestNode(domain)
    r = Rig(client)
    try:
        r.wait_discovery()
        r.prime()
        yield proc, r
    finally:
        client.close()
        proc.stop()


def test_manual_publishes_predictions_but_no_command(rig):
    proc, r = rig
    statuses = [r.tick() for _ in range(4)]
    assert statuses[-1] == 'manual', proc.output()
    assert not r.cmd_n and not r.cmd_f
    msg = r.pred[-1]
    assert [d.label for d in msg.layout.dim] == ['step', 'melt_temperature,melt_pressure']
    assert [d.size for d in msg.layout.dim] == [70, 2]
    np.testing.assert_allclose(np.reshape(msg.data, (70, 2)), np.tile([211.0, 350.0], (70, 1)),
                               atol=1e-6)
    plan = r.plan[-1]
    assert [d.label for d in plan.layout.dim] == ['move', 'screw_speed,feed_rate']
    np.testing.assert_allclose(plan.data, [140.0, 6.0])
    assert r.solve and r.solve[-1].data == 0.0                  # no QP in manual


def test_parameters_are_described_and_checked_with_reasons(rig):
    proc, r = rig
    c = r.client
    desc = c.describe_parameters(FQN, ['setpoint.melt_temperature', 'prediction_horizon'])
    rng = desc[0].floating_point_range[0]
    assert (rng.from_value, rng.to_value) == (100.0, 350.0)
    assert desc[1].read_only
    assert c.set_parameters(FQN, {'setpoint.melt_temperature': 211.5})[0].successful
    assert c.get_parameters(FQN, ['setpoint.melt_temperature']) == [211.5]
    bad = c.set_parameters(FQN, {'setpoint.melt_temperature': 1000.0})[0]
    assert not bad.successful and 'out of range' in bad.reason
    bad = c.set_parameters(FQN, {'prediction_horizon': 10})[0]
    assert not bad.successful and 'read-only' in bad.reason
    bad = c.set_parameters(FQN, {'tm_plausible_max': 200.0})[0]
    assert not bad.successful and 'outside its plausibility band' in bad.reason
    bad = c.set_parameters(FQN, {'screw_speed.min_rpm': 180.0})[0]
    assert not bad.successful and 'need minimum < maximum' in bad.reason
    bad = c.set_parameters(FQN, {'screw_speed.min_rpm': 4.0})[0]     # N^1.8 needs N > 0
    assert not bad.successful and 'minimum - max_rate*ts must be > 0' in bad.reason
    assert c.set_parameters(FQN, {'setpoint.melt_temperature': 211.0})[0].successful
    assert c.set_parameters(FQN, {'weights.melt_pressure': 2.0})[0].successful
    assert c.get_parameters(FQN, ['weights.melt_pressure']) == [2.0]


def test_enable_is_bumpless(rig):
    from std_srvs.srv import SetBool
    proc, r = rig
    r.tick()
    res = r.client.call(SetBool, f'{FQN}/enable', SetBool.Request(data=True))
    assert res.success, res.message
    assert res.message == 'AUTO from [140.0, 6.0]'
    assert r.tick(cmd=True) == 'ok'
    np.testing.assert_allclose(r.commands(), [140.0, 6.0], atol=1e-6)


def test_auto_rejects_bounds_that_exclude_the_command(rig):
    proc, r = rig
    bad = r.client.set_parameters(FQN, {'screw_speed.min_rpm': 150.0})[0]
    assert not bad.successful and 'outside the proposed bounds' in bad.reason


def test_setpoint_step_moves_within_the_rate_limits(rig):
    proc, r = rig
    assert r.client.set_parameters(FQN, {'setpoint.melt_pressure': 380.0})[0].successful
    prev = r.commands()
    for _ in range(4):
        assert r.tick(cmd=True) == 'ok'
        cmd = r.commands()
        assert np.all(np.abs(cmd - prev) <= [5.0 + 1e-9, 0.1 + 1e-9])
        prev = cmd
    assert prev[1] > 6.0 + 0.3, [m.data for m in r.cmd_f[-6:]]   # rises at its limit


def test_stale_pressure_holds_with_error_and_resumes(rig):
    proc, r = rig
    statuses, cmds = [], []
    for _ in range(8):
        statuses.append(r.tick(skip=('pm',), cmd=True))
        cmds.append(r.commands())
    codes = [s.split(':')[0] for s in statuses]
    assert 'degraded' in codes and codes[-1] == 'hold_measurement', statuses
    first_hold = codes.index('hold_measurement')
    assert 'melt_pressure missing/NaN' in statuses[first_hold]
    held = cmds[first_hold:]
    assert all(np.array_equal(c, held[0]) for c in held)
    assert r.tick(cmd=True) == 'ok'
    assert np.all(np.abs(r.commands() - held[-1]) <= [5.0 + 1e-9, 0.1 + 1e-9])


def test_reset_then_disable(rig):
    from std_srvs.srv import SetBool, Trigger
    proc, r = rig
    prev = r.commands()
    res = r.client.call(Trigger, f'{FQN}/reset', Trigger.Request())
    assert res.success
    assert r.tick(cmd=True) == 'ok'
    assert np.all(np.abs(r.commands() - prev) <= [5.0 + 1e-9, 0.1 + 1e-9])
    res = r.client.call(SetBool, f'{FQN}/enable', SetBool.Request(data=False))
    assert res.success and res.message == 'MANUAL'
    n0 = len(r.cmd_n)
    assert r.tick() == 'manual'
    r.client.spin(0.3)
    assert len(r.cmd_n) == n0


def test_bad_model_file_exits_with_the_reason(domain):
    proc = NodeSubprocess('tse_mpc.mpc_node', domain, namespace=NS,
                          params={'model_file': '/nonexistent/model.yaml'})
    assert proc.wait(60.0) == 2, proc.output()
    assert "model file '/nonexistent/model.yaml' not found" in proc.output()


def test_shipped_tuned_params_file_starts_the_node_with_the_project_tuning(domain):
    """``config/mpc_node.tuned.params.yaml`` (graph closed_loop_mpc_tuned) names only declared
    parameters, and the node runs with its model and weights."""
    from importlib.resources import files
    path = files('tse_mpc').joinpath('config/mpc_node.tuned.params.yaml')
    proc = NodeSubprocess('tse_mpc.mpc_node', domain, namespace=NS, name='mpc_tuned',
                          params_file=str(path))
    client = TestNode(domain)
    try:
        fqn = f'{NS}/mpc_tuned'
        client.wait_until(lambda: client.node_visible('mpc_tuned', NS), 60.0,
                          what='mpc_tuned visible')
        got = client.get_parameters(fqn, ['model_file', 'weights.melt_pressure',
                                          'weights.screw_speed_move', 'prediction_horizon'])
        assert got == ['thesis_ch6_coupled', 0.001, 0.0001, 70], proc.output()
        assert proc.popen.poll() is None, proc.output()
        assert '65 states' in proc.output()      # 62 of thesis_ch6 + the third-order g21
    finally:
        client.close()
        proc.stop()
