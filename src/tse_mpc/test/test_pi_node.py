"""Node tests of ``pi_controller`` over loopback DDS, driven by a test-owned /clock."""
from __future__ import annotations

import numpy as np
import pytest

from tse_bringup.testing.controller_rig import ControllerRig
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode

NS = '/tse'
FQN = f'{NS}/pi_controller'
RATE = np.array([5.0, 0.1])


@pytest.fixture(scope='module')
def rig(domain):
    proc = NodeSubprocess('tse_mpc.pi_node', domain, namespace=NS, params={
        'use_sim_time': True, 'stale_timeout_s': 2.5, 'fault_timeout_s': 2.0,
        'tm_flatline_timeout_s': 0.0, 'pm_flatline_timeout_s': 0.0})     # noise-free rig
    client = TestNode(domain)
    r = ControllerRig(client, 'pi_controller', 'pi/status', NS)
    try:
        r.wait_discovery()
        r.prime()
        yield proc, client, r
    finally:
        client.close()
        proc.stop()


def tick(client, r, skip=(), cmd=False):
    return r.tick(skip, cmd)


def commands(r):
    return r.commands()


def test_manual_then_bumpless_auto(rig):
    from std_srvs.srv import SetBool
    proc, client, r = rig
    res = client.call(SetBool, f'{FQN}/enable', SetBool.Request(data=True))
    assert not res.success and 'missing or older than' in res.message   # no inputs seen yet
    assert [tick(client, r) for _ in range(3)][-1] == 'manual', proc.output()
    assert not r.cmd_n
    res = client.call(SetBool, f'{FQN}/enable', SetBool.Request(data=True))
    assert res.success and res.message == 'AUTO from [140.0, 6.0] (read-back set-point)'
    assert tick(client, r, cmd=True) == 'ok'
    np.testing.assert_allclose(commands(r), [140.0, 6.0], atol=1e-9)


def test_parameters_with_reasons_and_live_retuning(rig):
    proc, client, r = rig
    bad = client.set_parameters(FQN, {'setpoint.melt_pressure': -5.0})[0]
    assert not bad.successful and 'out of range' in bad.reason
    bad = client.set_parameters(FQN, {'model_file': 'other'})[0]
    assert not bad.successful and 'read-only' in bad.reason
    bad = client.set_parameters(FQN, {'feed_rate.max_kg_h': 15.0})[0]
    assert not bad.successful and 'above the engineering envelope 12' in bad.reason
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


def test_tightened_feed_bound_is_accepted_and_the_feed_returns_at_the_rate_limit(rig):
    """Issue 13: in AUTO a bound below the command is accepted; F walks down at 0.1 kg/h/s."""
    proc, client, r = rig
    assert tick(client, r, cmd=True) == 'ok'
    f0 = commands(r)[1]
    assert client.set_parameters(FQN, {'feed_rate.max_kg_h': f0 - 0.35})[0].successful
    prev, codes = commands(r), []
    for _ in range(6):
        codes.append(tick(client, r, cmd=True).split(':')[0])
        assert np.all(np.abs(commands(r) - prev) <= RATE + 1e-9)
        prev = commands(r)
    assert codes[0] == 'returning' and prev[1] <= f0 - 0.35 + 1e-9, codes
    assert client.set_parameters(FQN, {'feed_rate.max_kg_h': 10.0})[0].successful
