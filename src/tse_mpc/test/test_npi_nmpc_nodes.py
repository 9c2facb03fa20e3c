"""Node tests of ``npi_controller`` and ``nmpc_controller`` over loopback DDS.

The test side plays plant and scheduler (T_m, N and labelled weights at 10 Hz), so every
situation is under control: enable, set-point changes (accepted, rejected with a reason),
ramped commands within bounds and rate, stale T_m hold, wrongly labelled weights, disable.
"""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest

from tse_bringup.realtime import thread_nice_values, thread_policies
from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode

NS = '/tse'
# the fused n-MPC of the thesis; the node's defaults are the global n-MPC
THESIS_NMPC = str(files('tse_mpc').joinpath('config/nmpc_node.thesis.params.yaml'))
NODES = {'npi': ('tse_mpc.npi_node', 'npi_controller'),
         'nmpc': ('tse_mpc.nmpc_node', 'nmpc_controller'),
         'nmpc_global': ('tse_mpc.nmpc_node', 'nmpc_controller')}


class FakePlant:
    """Publishes T_m, N and scheduler weights from the test node."""

    def __init__(self, client: TestNode) -> None:
        from std_msgs.msg import Float64, Float64MultiArray
        node = client.node
        self.client = client
        self.tm = node.create_publisher(Float64, f'{NS}/die/melt_temperature', 10)
        self.n = node.create_publisher(Float64, f'{NS}/drive/screw_speed', 10)
        self.sp = node.create_publisher(Float64, f'{NS}/drive/screw_speed/setpoint', 10)
        self.w = node.create_publisher(Float64MultiArray, f'{NS}/scheduler/weights', 10)
        self.values = {'tm': 209.5, 'n': 130.0, 'sp': 130.0}
        self.labels = 'regime1,regime2,regime3'
        self.send_tm = True
        self.follow = True     # a perfect drive: holds the last command and turns at it
        node.create_subscription(Float64, f'{NS}/drive/screw_speed/command', self._on_cmd, 100)
        node.create_timer(0.1, self._tick)

    def _on_cmd(self, msg) -> None:
        if self.follow:
            self.values['sp'] = self.values['n'] = msg.data

    def _tick(self) -> None:
        from std_msgs.msg import Float64
        from tse_mpc.memberships import thesis_ch7_memberships
        from tse_mpc.scheduler_node import weights_message
        if self.send_tm:
            self.tm.publish(Float64(data=self.values['tm']))
        self.n.publish(Float64(data=self.values['n']))
        if self.values['sp'] is not None:
            self.sp.publish(Float64(data=self.values['sp']))
        h = thesis_ch7_memberships().weights(self.values['n'])
        msg = weights_message(tuple(self.labels.split(',')), h)
        self.w.publish(msg)


def _status(diags: list, name: str):
    for arr in reversed(diags):
        for st in arr.status:
            if st.name.startswith(f'{NS}/{name}'):
                return st
    return None


@pytest.mark.parametrize('kind', ['npi', 'nmpc', 'nmpc_global'])
def test_controller_node_end_to_end(domain, kind: str) -> None:
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64, String
    from std_srvs.srv import SetBool
    module, name = NODES[kind]
    params = {'ts_s': 0.3, 'stale_timeout_s': 0.5, 'fault_timeout_s': 0.6,
              'weights_timeout_s': 0.5, 'tm_flatline_timeout_s': 0.0,    # noise-free plant
              'command_refresh_s': 0.5}
    if kind.startswith('nmpc'):
        params['move_weight'] = 0.05           # fast enough to see moves in a few samples
    if kind == 'nmpc_global':
        # its horizon must cover the local time constants (about 50 s): 300 s at 1 s
        params.update(variant='global', ts_s=1.0, horizon=300, control_horizon=6)
        params['realtime_priority'] = 10       # the control thread under SCHED_FIFO
    if kind == 'nmpc':
        params['nice'] = 4                     # raising it is allowed to anyone
    if kind == 'npi':
        params['step_priority'] = 12           # SCHED_FIFO inside the control steps only
    proc = NodeSubprocess(module, domain, namespace=NS, params=params,
                          params_file=THESIS_NMPC if kind == 'nmpc' else None)
    client = TestNode(domain)
    plant = FakePlant(client)
    cmds = client.subscribe(Float64, f'{NS}/drive/screw_speed/command')
    diags = client.subscribe(DiagnosticArray, '/diagnostics')
    step_times = client.subscribe(Float64, f'{NS}/{name}/step_time')
    step_cpu = client.subscribe(Float64, f'{NS}/{name}/step_cpu_time')
    statuses = client.subscribe(String, f'{NS}/{name}/status')
    fqn = f'{NS}/{name}'
    try:
        client.wait_until(lambda: client.node_visible(name, NS), 20.0, what=f'{name} up')
        if kind.startswith('nmpc'):
            # the thesis file makes it the fused n-MPC; the global case relies on the defaults
            # for everything it does not set (the solver)
            variant, solver = client.get_parameters(fqn, ['variant', 'global_solver'])
            assert (variant, solver) == (('fused', 'trf') if kind == 'nmpc'
                                         else ('global', 'gauss_newton'))
        if 'realtime_priority' in params:
            # every thread: the executor (main) thread and the DDS threads; a refusal is a
            # warning and the normal policy (the node is visible before it asked)
            client.wait_until(lambda: 'threads of the process' in proc.output()
                              or 'refused' in proc.output(), 10.0, what='scheduling logged')
            threads = [int(t.name) for t in Path(f'/proc/{proc.pid}/task').iterdir()]
            policies = thread_policies(proc.pid)
            if 'refused' in proc.output():
                assert policies == {(0, 0)}, proc.output()
            else:
                assert len(threads) > 3 and policies == {(1, 10)}, policies   # SCHED_FIFO 10
        if 'step_priority' in params:
            client.wait_until(lambda: 'control steps only' in proc.output()
                              or 'refused' in proc.output(), 10.0, what='step priority logged')
            # between steps (about 1 ms of every 0.3 s) every thread is at the normal policy
            client.wait_until(lambda: thread_policies(proc.pid) == {(0, 0)}, 5.0,
                              what='normal policy between steps')
        if 'nice' in params:
            # every thread, the middleware's too; threads started later inherit it
            client.wait_until(lambda: 'nice 4 for' in proc.output(), 10.0, what='nice logged')
            assert thread_nice_values(proc.pid) == {4}, proc.output()
            assert thread_policies(proc.pid) == {(0, 0)}         # still the normal policy
        res = None

        def enabled() -> bool:
            nonlocal res
            res = client.call(SetBool, f'{fqn}/enable', SetBool.Request(data=True))
            return res.success
        client.wait_until(enabled, 20.0, what='AUTO accepted')
        assert 'AUTO from 130' in res.message
        # set-points: accepted, and rejected with a reason
        assert client.set_parameters(fqn, {'setpoint.melt_temperature': 210.5})[0].successful
        bad = client.set_parameters(fqn, {'setpoint.melt_temperature': 360.0})[0]
        assert not bad.successful and 'out of range' in bad.reason
        bad = client.set_parameters(fqn, {'screw_speed.min_rpm': 170.0})[0]
        assert not bad.successful and 'u_min_rpm' in bad.reason
        bad = client.set_parameters(fqn, {'ts_s': 1.0})[0]
        assert not bad.successful and 'read-only' in bad.reason
        client.wait_until(lambda: len(cmds) > 15 and cmds[-1].data > 130.5, 15.0,
                          what='commands moving N up')
        u = np.array([m.data for m in cmds])
        assert np.all((u >= 95.0) & (u <= 165.0))
        assert np.max(np.abs(np.diff(u))) <= 5.0 * 0.1 + 1e-9      # ramped at <= 5 rpm/s
        # a status per controller tick (a run's step check reads it), the AUTO ones 'ok'
        client.wait_until(lambda: len(statuses) >= 3, 10.0, what='status per tick')
        assert statuses[-1].data.split(':')[0] in ('ok', 'degraded'), statuses[-1].data
        if kind.startswith('nmpc'):      # every move's compute time (ms), for the reports
            client.wait_until(lambda: len(step_times) >= 3, 10.0, what='step times')
            ms = np.array([m.data for m in step_times])
            assert np.all(np.isfinite(ms)) and np.all(ms > 0.0) and np.all(ms < 5e3)
            # and the thread's CPU time over the same steps: positive, not above the wall
            # time beyond the resolution of the thread clock
            client.wait_until(lambda: len(step_cpu) >= 3, 10.0, what='step CPU times')
            cpu = np.array([m.data for m in step_cpu])
            assert np.all(np.isfinite(cpu)) and np.all(cpu > 0.0)
            assert np.median(cpu) <= np.median(ms) + 1.0, (cpu, ms)
        # stale T_m: the command is held, the diagnostics say why
        plant.send_tm = False
        # stale after 0.5 s, then up to 0.6 s on the prediction (one more sample), then the
        # ramp of the last move settles (5 rpm per second)
        client.spin(params['stale_timeout_s'] + params['fault_timeout_s']
                    + 2 * params['ts_s'] + 1.0)
        n0 = len(cmds)
        client.spin(2.0)
        held = np.array([m.data for m in cmds[n0:]])
        # unchanged: sent again every command_refresh_s (0.5 s: about 4 in 2 s, fewer when a
        # loaded machine delays the timer), not every publish period (about 20)
        assert 2 <= held.size <= 6 and np.ptp(held) < 1e-9, held
        # diagnostics go out once per wall second: poll for the one that reports the hold
        client.wait_until(lambda: (st := _status(diags, name)) is not None
                          and st.level[0] >= 1 and 'hold' in st.message.lower(), 5.0,
                          what='hold reported in diagnostics')
        # wrongly labelled weights: held with the reason
        plant.send_tm = True
        plant.labels = 'a,b,c'
        client.wait_until(lambda: (s := _status(diags, name)) is not None
                          and 'do not match' in s.message, 10.0, what='label mismatch')
        # manual: no more commands
        plant.labels = 'regime1,regime2,regime3'
        res = client.call(SetBool, f'{fqn}/enable', SetBool.Request(data=False))
        assert res.success
        client.spin(0.3)
        n1 = len(cmds)
        client.spin(1.5)                       # three refresh periods: AUTO would send
        assert len(cmds) == n1
    finally:
        client.close()
        proc.stop()
    assert 'Traceback' not in proc.output(), proc.output()
