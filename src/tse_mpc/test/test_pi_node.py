"""Node tests of ``pi_controller`` over loopback DDS, driven by a test-owned /clock."""
from __future__ import annotations

import numpy as np
import pytest

from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode

NS = '/tse'
FQN = f'{NS}/pi_controller'
RATE = np.array([5.0, 0.1])


@pytest.fixture(scope='module')
def rig(domain):
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64, String
    proc = NodeSubprocess('tse_mpc.pi_node', domain, namespace=NS, params={
        'use_sim_time': True, 'stale_timeout_s': 2.5, 'fault_timeout_s': 2.0})
    client = TestNode(domain)
    n = client.node
    r = {'pubs': {k: n.create_publisher(Float64, f'{NS}/{t}', 10) for k, t in (
        ('tm', 'die/melt_temperature'), ('pm', 'die/melt_pressure/filtered'),
        ('n', 'drive/screw_speed'), ('f', 'feeder/feed_rate'))},
         'clock': n.create_publisher(Clock, '/clock', 10),
         'status': client.subscribe(String, f'{NS}/pi/status'),
         'cmd_n': client.subscribe(Float64, f'{NS}/drive/screw_speed/command'),
         'cmd_f': client.subscribe(Float64, f'{NS}/feeder/feed_rate/command'),
         't': 0.0, 'values': {'tm': 211.0, 'pm': 350.0, 'n': 140.0, 'f': 6.0}}
    try:
        client.wait_until(lambda: all(p.get_subscription_count() > 0
                                      for p in r['pubs'].values())
                          and r['clock'].get_subscription_count() > 0
                          and n.count_publishers(f'{NS}/pi/status') > 0, 60.0,
                          what='pi_controller discovered')
        prime(client, r)
        yield proc, client, r
    finally:
        client.close()
        proc.stop()


def prime(client, r):
    """Advance /clock until the node stepped once (its timer is created last, so an early
    first /clock only starts it)."""
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    for _ in range(30):
        r['t'] += 1.0
        r['clock'].publish(Clock(clock=Time(sec=int(r['t']), nanosec=0)))
        try:
            client.wait_until(lambda: len(r['status']) > 0, 1.0, what='first step')
            return
        except TimeoutError:
            continue
    raise TimeoutError('pi_controller never stepped')


def tick(client, r, skip=(), cmd=False):
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64
    for key, pub in r['pubs'].items():
        if key not in skip:
            pub.publish(Float64(data=float(r['values'][key])))
    client.spin(0.05)
    r['t'] += 1.0
    n0, c0, f0 = len(r['status']), len(r['cmd_n']), len(r['cmd_f'])
    stamp = Clock(clock=Time(sec=int(r['t']), nanosec=0))

    def stepped():
        r['clock'].publish(stamp)      # /clock is best-effort: repeat the same time until seen
        return len(r['status']) > n0 and (
            not cmd or (len(r['cmd_n']) > c0 and len(r['cmd_f']) > f0))
    client.wait_until(stepped, 20.0, what='PI step')
    return r['status'][-1].data


def commands(r):
    return np.array([r['cmd_n'][-1].data, r['cmd_f'][-1].data])


def test_manual_then_bumpless_auto(rig):
    from std_srvs.srv import SetBool
    proc, client, r = rig
    res = client.call(SetBool, f'{FQN}/enable', SetBool.Request(data=True))
    assert not res.success and 'missing or older than' in res.message   # no inputs seen yet
    assert [tick(client, r) for _ in range(3)][-1] == 'manual', proc.output()
    assert not r['cmd_n']
    res = client.call(SetBool, f'{FQN}/enable', SetBool.Request(data=True))
    assert res.success and res.message == 'AUTO from [140.0, 6.0]'
    assert tick(client, r, cmd=True) == 'ok'
    np.testing.assert_allclose(commands(r), [140.0, 6.0], atol=1e-9)


def test_parameters_with_reasons_and_live_retuning(rig):
    proc, client, r = rig
    bad = client.set_parameters(FQN, {'setpoint.melt_pressure': -5.0})[0]
    assert not bad.successful and 'out of range' in bad.reason
    bad = client.set_parameters(FQN, {'model_file': 'other'})[0]
    assert not bad.successful and 'read-only' in bad.reason
    bad = client.set_parameters(FQN, {'feed_rate.max_kg_h': 5.0})[0]
    assert not bad.successful and 'outside the proposed bounds' in bad.reason
    assert client.set_parameters(FQN, {'tau_c.melt_pressure_s': 40.0})[0].successful
    assert client.set_parameters(FQN, {'setpoint.melt_pressure': 360.0})[0].successful
    prev = commands(r)
    for _ in range(3):
        assert tick(client, r, cmd=True) == 'ok'
        assert np.all(np.abs(commands(r) - prev) <= RATE + 1e-9)
        prev = commands(r)
    assert prev[1] > 6.0


def test_stale_temperature_holds_and_resumes(rig):
    proc, client, r = rig
    codes, cmds = [], []
    for _ in range(7):
        codes.append(tick(client, r, skip=('tm',), cmd=True).split(':')[0])
        cmds.append(commands(r))
    assert codes[-1] == 'hold_measurement' and 'degraded' in codes, codes
    first = codes.index('hold_measurement')
    assert all(np.array_equal(c, cmds[first]) for c in cmds[first:])
    assert tick(client, r, cmd=True) == 'ok'
    assert np.all(np.abs(commands(r) - cmds[-1]) <= RATE + 1e-9)
