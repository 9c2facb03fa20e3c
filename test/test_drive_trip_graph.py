"""Issue 13 on the full graph: a drive trip of the simulator with the MPC in AUTO.

Reproduced before the fix with ``~/event/drive_fault``: the MPC stayed ``ok``, raised the speed
command about 5 rpm and the feed 2.5-2.9 kg/h into a stopped screw, and after
``~/event/clear`` P_m peaked at 600-639 psi, T_m dipped to 200.9 degC and N sat at 170 rpm.
Now the MPC sees the trip (measured speed far from its command), drops to tracking (no command,
no integration, ERROR), refuses AUTO until the drive runs again and then resumes bumplessly.
Simulator, EWMA filter and MPC are separate processes over loopback DDS at 10x real time.
"""
from __future__ import annotations

import numpy as np
from rosgraph_msgs.msg import Clock
from std_msgs.msg import Float64, String
from std_srvs.srv import SetBool, Trigger

from tse_bringup.graph_description import GraphDescription
from tse_bringup.launcher import GraphLauncher

NS = '/tse'
RTF = 10.0


def _sim_now(clock: list) -> float:
    """The latest sim time seen on /clock, s."""
    if not clock:
        return 0.0
    stamp = clock[-1].clock
    return stamp.sec + 1e-9 * stamp.nanosec


def test_drive_trip_drops_the_mpc_to_tracking_and_auto_resumes_bumplessly(domain_id, test_node):
    graph = GraphDescription.load('closed_loop_mpc').with_overrides(
        {'extruder_sim': {'real_time_factor': RTF, 'seed': 4}}, without=('recorder',))
    lines: list[str] = []
    launcher = GraphLauncher(graph, domain_id=domain_id, use_sim_time=True,
                             log_sink=lines.append)
    tn = test_node
    status = tn.subscribe(String, f'{NS}/mpc/status')
    cmd_n = tn.subscribe(Float64, f'{NS}/drive/screw_speed/command')
    cmd_f = tn.subscribe(Float64, f'{NS}/feeder/feed_rate/command')
    speed = tn.subscribe(Float64, f'{NS}/drive/screw_speed')
    pm = tn.subscribe(Float64, f'{NS}/die/melt_pressure')
    clock = tn.subscribe(Clock, '/clock', depth=10)
    try:
        launcher.start()
        launcher.wait_ready(60.0)
        tn.wait_until(lambda: tn.call(SetBool, f'{NS}/mpc/enable',
                                      SetBool.Request(data=True)).success, 30.0,
                      what='AUTO accepted')
        tn.wait_until(lambda: len(status) > 20 and status[-1].data == 'ok', 30.0,
                      what='AUTO running')
        n_before, f_before = cmd_n[-1].data, cmd_f[-1].data
        k_n, k_f = len(cmd_n), len(cmd_f)
        res = tn.call(Trigger, f'{NS}/extruder_sim/event/drive_fault', Trigger.Request())
        assert res.success, res.message
        tn.wait_until(lambda: status[-1].data.startswith('tracking'), 30.0,
                      what='MPC in tracking after the trip')
        assert 'screw speed does not follow' in status[-1].data, status[-1].data
        # what reached the actuators between the trip and the tracking: no wind-up
        n_sent = np.array([m.data for m in cmd_n[k_n:]])
        f_sent = np.array([m.data for m in cmd_f[k_f:]])
        assert n_sent.size == 0 or np.max(n_sent) - n_before <= 5.0 * 6, n_sent
        assert f_sent.size == 0 or np.max(f_sent) - f_before <= 0.1 * 6 + 1e-9, f_sent
        k_n = len(cmd_n)
        t_track = _sim_now(clock)
        tn.wait_until(lambda: _sim_now(clock) > t_track + 20.0, 30.0, what='20 s of tracking')
        assert len(cmd_n) == k_n, 'tracking sends no command'
        assert all(s.data.startswith('tracking') for s in status[-10:])
        res = tn.call(SetBool, f'{NS}/mpc/enable', SetBool.Request(data=True))
        assert not res.success and 'does not follow' in res.message, res.message
        # the operator resets the drive: it runs up to the set-point it holds
        held = n_sent[-1] if n_sent.size else n_before
        res = tn.call(Trigger, f'{NS}/extruder_sim/event/clear', Trigger.Request())
        assert res.success, res.message
        t_clear = _sim_now(clock)
        tn.wait_until(lambda: tn.call(SetBool, f'{NS}/mpc/enable',
                                      SetBool.Request(data=True)).success, 60.0,
                      what='AUTO accepted once the drive follows again')
        k_n = len(cmd_n)
        tn.wait_until(lambda: len(cmd_n) > k_n, 10.0, what='AUTO commands')
        assert abs(cmd_n[k_n].data - held) <= 5.0 + 1e-6, (cmd_n[k_n].data, held)
        k_pm = len(pm)
        tn.wait_until(lambda: _sim_now(clock) > t_clear + 300.0, 90.0, what='5 min after clear')
        n_after = np.array([m.data for m in cmd_n[k_n:]])
        assert np.max(n_after) < 165.0, 'N does not run to its bound after the clear'
        assert np.max(np.abs(np.diff(n_after))) <= 5.0 + 1e-6
        f_after = np.array([m.data for m in cmd_f[-len(n_after):]])
        assert np.max(f_after) <= f_before + 1.0, 'no feed pushed into the restarting screw'
        # the restart transient of the plant itself (screw full of melt) peaks near 550 psi;
        # the loop must bring P_m back to its set-point within 5 minutes
        p = np.array([m.data for m in pm[k_pm:]])
        print(f'P_m after the clear: peak {np.max(p):.0f} psi, last 30 s mean '
              f'{np.mean(p[-300:]):.1f} psi')
        assert abs(np.mean(p[-300:]) - 350.0) < 15.0, np.mean(p[-300:])
        assert abs(speed[-1].data - 141.0) < 15.0
    finally:
        launcher.close()
        if any('Traceback' in line for line in lines):
            print('\n'.join(lines[-60:]))
