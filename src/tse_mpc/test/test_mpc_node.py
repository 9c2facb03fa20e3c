"""Node tests of ``mpc`` over loopback DDS, driven by a test-owned /clock (sim time).

Each tick publishes the measurements and the actuators' read-back set-points, then advances
/clock by t_s = 1 s and waits for the node's ``mpc/status`` of that step, so the loop runs in
lock step and fast (:class:`tse_bringup.testing.controller_rig.ControllerRig`).
"""
from __future__ import annotations

import numpy as np
import pytest

from tse_bringup.testing.controller_rig import ControllerRig as Rig
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode

NS = '/tse'
FQN = f'{NS}/mpc'


@pytest.fixture(scope='module')
def rig(domain):
    # the thesis tuning (graph closed_loop_mpc): P = 70 predictions, the moves these cases
    # were written on; the default (robust) tuning is started below
    from importlib.resources import files
    thesis = str(files('tse_mpc').joinpath('config/mpc_node.thesis.params.yaml'))
    proc = NodeSubprocess('tse_mpc.mpc_node', domain, namespace=NS, params_file=thesis, params={
        'use_sim_time': True, 'stale_timeout_s': 2.5, 'fault_timeout_s': 3.0,
        # the rig's plant is noise-free: bit-identical values would read as a frozen sensor
        'tm_flatline_timeout_s': 0.0, 'pm_flatline_timeout_s': 0.0})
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
    assert res.message == 'AUTO from [140.0, 6.0] (read-back set-point)'
    assert r.tick(cmd=True) == 'ok'
    np.testing.assert_allclose(r.commands(), [140.0, 6.0], atol=1e-6)


def test_auto_accepts_bounds_that_exclude_the_command_and_returns_at_the_rate_limit(rig):
    """Issue 13: tightening is always accepted in AUTO; the command walks inside at 5 rpm/s."""
    proc, r = rig
    assert r.client.set_parameters(FQN, {'screw_speed.min_rpm': 150.0})[0].successful
    prev = r.commands()
    codes = []
    for _ in range(5):
        codes.append(r.tick(cmd=True).split(':')[0])
        cmd = r.commands()
        assert np.all(np.abs(cmd - prev) <= [5.0 + 1e-9, 0.1 + 1e-9]), (cmd, prev)
        prev = cmd
    assert codes[0] == 'returning' and prev[0] >= 150.0 - 1e-9, codes
    assert r.client.set_parameters(FQN, {'screw_speed.min_rpm': 110.0})[0].successful


def test_limits_may_not_leave_the_engineering_envelope(rig):
    """Issue 13: one call loosening rate, bound and set-point was accepted and drove N to
    333.8 rpm; the envelope (read-only, machine data) refuses each loosening with a reason."""
    proc, r = rig
    c = r.client
    for name, value, why in (('screw_speed.max_rpm', 1200.0, 'above the engineering envelope'),
                             ('screw_speed.rate_rpm_s', 100.0, 'exceeds the engineering '
                              'envelope'),
                             ('feed_rate.max_kg_h', 20.0, 'above the engineering envelope'),
                             ('feed_rate.rate_kg_h_s', 1.0, 'exceeds the engineering '
                              'envelope'),
                             ('envelope.screw_speed.max_rpm', 1200.0, 'read-only')):
        res = c.set_parameters(FQN, {name: value})[0]
        assert not res.successful and why in res.reason, (name, res.reason)
    assert c.get_parameters(FQN, ['screw_speed.max_rpm', 'screw_speed.rate_rpm_s']) == \
        [170.0, 5.0]
    assert c.set_parameters(FQN, {'screw_speed.max_rpm': 200.0})[0].successful   # = envelope
    assert c.set_parameters(FQN, {'screw_speed.max_rpm': 170.0})[0].successful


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


@pytest.mark.parametrize('config, name, params, expected, needle', [
    # the project tuning: 62 states of thesis_ch6 + the third-order g21
    ('mpc_node.tuned.params.yaml', 'mpc_tuned',
     ['model_file', 'weights.melt_pressure', 'weights.screw_speed_move', 'prediction_horizon',
      'setpoint_filter.melt_temperature_s'],
     ['thesis_ch6_coupled', 0.001, 0.0001, 70, 0.0], '65 states'),
    # the thesis's tuning (closed_loop_mpc): 62 states, no N -> P_m path; not named mpc,
    # which the module's rig node is
    ('mpc_node.thesis.params.yaml', 'mpc_thesis',
     ['model_file', 'prediction_horizon', 'weights.melt_pressure', 'weights.screw_speed_move',
      'setpoint_filter.melt_temperature_s'],
     ['thesis_ch6', 70, 1.0, 0.01, 0.0], '62 states, P=70, M=1'),
    # no file: the node's defaults are the robust tuning (closed_loop_mpc_robust)
    (None, 'mpc_robust',
     ['model_file', 'prediction_horizon', 'weights.melt_pressure', 'weights.screw_speed_move',
      'setpoint_filter.melt_temperature_s'],
     ['thesis_ch6_coupled', 300, 0.05, 0.001, 120.0], '65 states, P=300, M=1'),
])
def test_shipped_params_files_start_the_node_with_their_tuning(domain, config, name, params,
                                                              expected, needle):
    """``config/mpc_node.tuned.params.yaml`` (graph closed_loop_mpc_tuned) and
    ``config/mpc_node.thesis.params.yaml`` (closed_loop_mpc) name only declared parameters,
    and the node runs with their model, horizon, weights and filter; without a file it runs
    the robust tuning (closed_loop_mpc_robust)."""
    from importlib.resources import files
    path = None if config is None else str(files('tse_mpc').joinpath(f'config/{config}'))
    proc = NodeSubprocess('tse_mpc.mpc_node', domain, namespace=NS, name=name,
                          params_file=path)
    client = TestNode(domain)
    try:
        client.wait_until(lambda: client.node_visible(name, NS), 60.0, what=f'{name} visible')
        assert client.get_parameters(f'{NS}/{name}', params) == expected, proc.output()
        assert proc.popen.poll() is None, proc.output()
        assert needle in proc.output()
    finally:
        client.close()
        proc.stop()
