"""Issue 13 on the 2x2 controller nodes (``mpc``, ``pi_controller``) over loopback DDS.

Each case was reproduced on the running loop before the fix; the test side plays the plant,
the actuators (their read-back set-points) and, where needed, a tripped drive, a stalled
feeder, a wrong speed sensor or a second writer (:class:`ControllerRig`, lock step on a
test-owned /clock, t_s = 1 s).
"""
from __future__ import annotations

from importlib.resources import files

import numpy as np
import pytest

from tse_bringup.testing.controller_rig import ControllerRig
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode

NS = '/tse'
KINDS = {'mpc': ('tse_mpc.mpc_node', 'mpc', 'mpc/status'),
         'pi': ('tse_mpc.pi_node', 'pi_controller', 'pi/status')}
# The MPC runs the thesis tuning here (graph closed_loop_mpc): it moves least in one sample,
# so a start point off by a rpm stands out from the controller's own first move (the robust
# default moves up to 0.6 rpm in its first sample on these rigs).
THESIS_PARAMS = str(files('tse_mpc').joinpath('config/mpc_node.thesis.params.yaml'))
RATE = np.array([5.0, 0.1])       # rpm and kg/h per 1 s sample


def _rig_factory(kind: str, domain: int):
    """``make(**params) -> (proc, rig, fqn)`` with a fresh node of ``kind``; and a closer."""
    module, name, status = KINDS[kind]
    started: list[tuple[NodeSubprocess, TestNode]] = []

    def make(**params):
        proc = NodeSubprocess(module, domain, namespace=NS,
                              params_file=THESIS_PARAMS if kind == 'mpc' else None, params={
            'use_sim_time': True, 'stale_timeout_s': 2.5, 'fault_timeout_s': 3.0,
            # the rig's plant is noise-free (bit-identical values read as frozen) unless a
            # test adds noise and switches the flat-line check on
            'tm_flatline_timeout_s': 0.0, 'pm_flatline_timeout_s': 0.0, **params})
        client = TestNode(domain)
        started.append((proc, client))
        rig = ControllerRig(client, name, status, NS)
        rig.wait_discovery()
        rig.prime()
        return proc, rig, f'{NS}/{name}'

    def close() -> None:
        for proc, client in started:
            client.close()
            proc.stop()
    return make, close


@pytest.fixture(params=sorted(KINDS))
def make_rig(request, domain):
    """Both 2x2 nodes: for the cases whose path runs through the controller core (the start
    of AUTO, the drop to tracking, the return inside tightened bounds)."""
    make, close = _rig_factory(request.param, domain)
    yield make
    close()


@pytest.fixture
def make_mpc_rig(domain):
    """The MPC only: for the cases handled wholly by the shared node base and the shared
    guard core (``ControllerNodeBase``, ``MeasurementGuard``), the same code for the PI."""
    make, close = _rig_factory('mpc', domain)
    yield make
    close()


def enable(rig: ControllerRig, fqn: str, on: bool = True):
    from std_srvs.srv import SetBool
    return rig.client.call(SetBool, f'{fqn}/enable', SetBool.Request(data=on))


def test_a_wrong_speed_reading_at_the_switch_does_not_become_the_first_command(make_rig):
    """Reproduced: with N reading 169 rpm (real near 141) ``~/enable`` answered ``AUTO from
    [169.0, 6.0374]`` and the command went 140.46 -> 168.77 rpm in one 1 s sample."""
    proc, r, fqn = make_rig()
    r.follow = False
    r.setpoints = {'n': 140.46, 'f': 6.0374}
    r.values.update(n=141.4, f=6.0374)
    for _ in range(3):
        r.tick()
    r.values['n'] = 169.0                  # the wrong reading, one sample
    r.tick()
    res = enable(r, fqn)
    assert res.success and '140.46' in res.message, res.message
    r.values['n'] = 141.4
    r.tick(cmd=True)
    assert abs(r.commands()[0] - 140.46) <= RATE[0] + 1e-9, (r.commands(), proc.output())


def test_auto_starts_from_the_hand_set_speed_not_the_measured_one(make_mpc_rig):
    """Reproduced: after 30 s of MANUAL at a hand-set 142 rpm the first AUTO command was
    143.18: the drive turns about 1 rpm above its command and AUTO started from the
    measurement. No read-back here: the reference is the operator's last command."""
    from std_msgs.msg import Float64
    proc, r, fqn = make_mpc_rig()
    r.follow = False
    r.setpoints = {'n': None, 'f': None}        # a bridge without read-back
    r.values.update(n=143.0, f=6.0)
    operator = r.client.node.create_publisher(Float64, f'{NS}/drive/screw_speed/command', 10)
    operator_f = r.client.node.create_publisher(Float64, f'{NS}/feeder/feed_rate/command', 10)
    r.client.wait_until(lambda: operator.get_subscription_count() > 0
                        and operator_f.get_subscription_count() > 0, 10.0, what='cmd subs')
    r.tick()
    res = enable(r, fqn)
    assert not res.success and 'no screw speed set-point known' in res.message, res.message
    for _ in range(30):
        operator.publish(Float64(data=142.0))
        operator_f.publish(Float64(data=6.0))
        r.tick()
    res = enable(r, fqn)
    assert res.success and res.message.startswith('AUTO from [142.0, 6.0]'), res.message
    r.tick(cmd=True)
    assert abs(r.commands()[0] - 142.0) < 0.5, (r.commands(), proc.output())


def test_a_respawned_controller_resumes_from_the_drive_setpoint_without_a_step(make_rig):
    """Reproduced: a respawned MPC (start_auto) resumed with a +1.06 rpm step. The drive
    holds 139 rpm (the simulator's 140 - offset) and turns at 140."""
    proc, r, fqn = make_rig(start_auto=True)
    r.follow = False
    r.setpoints = {'n': 139.0, 'f': 6.0}
    r.values.update(n=140.0, f=6.0)
    for _ in range(6):
        r.tick()
        if r.cmd_n:
            break
    r.tick(cmd=True)
    first = r.cmd_n[0].data
    assert abs(first - 139.0) < 0.3, ([m.data for m in r.cmd_n], proc.output())


def test_a_tripped_drive_drops_auto_to_tracking_without_wind_up(make_rig):
    """Reproduced: after ``~/event/drive_fault`` the MPC stayed ``ok`` and raised the speed
    about 5 rpm and the feed 2.5-2.9 kg/h into a stopped screw."""
    proc, r, fqn = make_rig()
    for _ in range(3):
        r.tick()
    assert enable(r, fqn).success
    for _ in range(3):
        assert r.tick(cmd=True).split(':')[0] == 'ok'
    before = r.commands()
    r.follow = False                 # the drive trips: the screw ramps to a stop at 10 rpm/s,
    codes = []                       # the feeder stops (interlock), T_m falls
    for k in range(12):
        r.values['n'] = max(0.0, r.values['n'] - 10.0)
        r.values['f'] = max(0.0, r.values['f'] - 2.0)
        r.values['tm'] -= 0.3
        codes.append(r.tick().split(':')[0])
    assert 'tracking' in codes[:7], codes
    first = codes.index('tracking')
    assert all(c == 'tracking' for c in codes[first:]), codes
    n_cmds = len(r.cmd_n)
    for _ in range(3):
        r.tick()
    assert len(r.cmd_n) == n_cmds, 'tracking sends no command'
    moved = r.commands() - before
    assert moved[0] <= RATE[0] * first + 1e-9 and moved[1] <= 0.5, moved
    assert 'does not follow' in r.status[-1].data
    res = enable(r, fqn)
    assert not res.success and 'does not follow' in res.message, res.message
    # the drive is reset and runs up to the set-point it holds: AUTO on request, bumpless
    hold = dict(r.setpoints)
    r.values.update(n=hold['n'], f=hold['f'], tm=211.0)
    for _ in range(2):
        r.tick()
    res = enable(r, fqn)
    assert res.success, res.message
    r.follow = True
    r.tick(cmd=True)
    assert np.all(np.abs(r.commands() - [hold['n'], hold['f']]) <= RATE + 1e-9)


def test_a_stalled_feeder_drops_auto_to_tracking(make_mpc_rig):
    proc, r, fqn = make_mpc_rig()
    for _ in range(3):
        r.tick()
    assert enable(r, fqn).success
    r.tick(cmd=True)
    r.follow = False
    codes = []
    for _ in range(12):
        r.values['f'] = max(0.0, r.values['f'] - 1.0)
        codes.append(r.tick())
    assert any(c.startswith('tracking') and 'feed rate does not follow' in c for c in codes), \
        codes


def test_a_second_writer_is_reported_and_a_winning_one_drops_to_tracking(make_mpc_rig):
    """Reproduced: commands published straight to the command topics drove N to 221 and 88 rpm
    while the MPC reported ``ok``."""
    from std_msgs.msg import Float64
    proc, r, fqn = make_mpc_rig()
    rogue = r.client.node.create_publisher(Float64, f'{NS}/drive/screw_speed/command', 10)
    for _ in range(3):
        r.tick()
    assert enable(r, fqn).success
    r.tick(cmd=True)
    r.client.wait_until(lambda: rogue.get_subscription_count() > 0, 10.0, what='rogue matched')
    rogue.publish(Float64(data=221.0))
    r.client.spin(0.2)
    status = r.tick()
    assert status.startswith('foreign_writer') and '221' in status, status
    assert 'tse_test_client' in status, status          # the writer is named
    r.follow = False
    codes = []
    for _ in range(8):                                    # the rogue wins: the drive runs away
        rogue.publish(Float64(data=221.0))
        r.values['n'] = min(221.0, r.values['n'] + 10.0)
        codes.append(r.tick().split(':')[0])
    assert 'tracking' in codes, codes


def test_a_frozen_melt_temperature_is_detected_and_holds(make_mpc_rig):
    """Reproduced: a T_m frozen at 211.0 degC for 60 s was not detected."""
    proc, r, fqn = make_mpc_rig(tm_flatline_timeout_s=20.0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        r.values['tm'] = 211.0 + 0.02 * rng.standard_normal()
        r.values['pm'] = 350.0 + 0.5 * rng.standard_normal()
        r.tick()
    assert enable(r, fqn).success
    statuses = []
    for _ in range(40):                  # T_m frozen, P_m alive
        r.values['tm'] = 211.0
        r.values['pm'] = 350.0 + 0.5 * rng.standard_normal()
        statuses.append(r.tick())
    frozen = [s for s in statuses if 'frozen' in s]
    assert frozen and frozen[-1].startswith('hold_measurement'), statuses[-3:]
    assert not any('frozen' in s for s in statuses[:19]), 'not before the timeout'
    n_held = r.cmd_n[-1].data
    assert all(abs(m.data - n_held) < 1e-9 for m in r.cmd_n[-5:]), 'inputs held'


def test_an_implausible_jump_inside_the_band_is_not_taken_as_real(make_mpc_rig):
    """Reproduced: a jump of T_m to 300 degC (inside the band 100-350) drove N to 110 rpm."""
    from std_srvs.srv import Trigger
    proc, r, fqn = make_mpc_rig()
    for _ in range(3):
        r.tick()
    assert enable(r, fqn).success
    r.tick(cmd=True)
    start = r.commands()
    r.values['tm'] = 300.0
    statuses = [r.tick() for _ in range(10)]
    assert 'jumped 211 -> 300' in statuses[0] or 'jumped 211.0 -> 300' in statuses[0], statuses[0]
    assert statuses[-1].startswith('hold_measurement'), statuses[-1]
    n = np.array([m.data for m in r.cmd_n])
    assert np.all(np.abs(n[-10:] - start[0]) <= RATE[0] * 4 + 1e-9), n[-10:]
    assert np.min(n) > 125.0, 'N not driven towards 110 rpm'
    # the operator confirms the value is real: ~/reset accepts it
    res = r.client.call(Trigger, f'{fqn}/reset', Trigger.Request())
    assert res.success
    assert not r.tick().startswith('hold_measurement')
