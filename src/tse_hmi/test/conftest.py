"""Shared fixtures of the tse_hmi tests: users file, and one simulated line with the HMI.

The ``line`` fixture (session scope: the server and browser tests share it; ``pytest.ini``
lists this folder last, so the line's processes do not load the rest of the suite) runs, each as its
own process over loopback DDS in a private ROS_DOMAIN_ID: the simulator at 10x real time,
the MPC (use_sim_time, P_m read unfiltered so no EWMA node is needed) and the HMI node on a
free port. A second line ``/line2/tse`` is a test-side publisher that the tests start and stop.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pytest

from tse_bringup.testing.ros_processes import (NodeSubprocess, TestNode, claim_domain_id,
                                               wait_until)
from tse_hmi.auth import UserStore
from tse_hmi.client import HmiClient, controller_of, signal_of, wait_for_update

QC = 'quality_controller'

USERS = {'op': ('operator-pass-1', 'operator'), 'op2': ('operator-pass-2', 'operator'),
         'vi': ('viewer-pass-1', 'viewer'), 'eng': ('engineer-pass', 'engineer')}


@pytest.fixture(scope='session')
def users() -> dict:
    return dict(USERS)


@pytest.fixture(scope='session')
def users_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp('hmi_users') / 'users.json'
    store = UserStore(path)
    for name, (password, role) in USERS.items():
        store.add(name, password, role)
    return path


@dataclass
class Line:
    domain: int
    url: str
    tmp: Path
    audit: Path
    sim: NodeSubprocess
    mpc: NodeSubprocess
    hmi: NodeSubprocess
    test: TestNode


@pytest.fixture(scope='session')
def line(users_file, tmp_path_factory):
    lease = claim_domain_id(90, 101)
    tmp = tmp_path_factory.mktemp('hmi_line')
    port_file, audit = tmp / 'port', tmp / 'audit.jsonl'
    procs = []
    test = None
    try:
        sim = NodeSubprocess('tse_sim.sim_node', lease.domain_id, namespace='/tse',
                             params={'real_time_factor': 10.0})
        procs.append(sim)
        mpc = NodeSubprocess('tse_mpc.mpc_node', lease.domain_id, namespace='/tse',
                             params={'use_sim_time': True,
                                     'melt_pressure_topic': 'die/melt_pressure'})
        procs.append(mpc)
        hmi = NodeSubprocess('tse_hmi.hmi_node', lease.domain_id, params={
            'users_file': str(users_file), 'port': 0, 'port_file': str(port_file),
            'audit_file': str(audit), 'use_sim_time': True, 'stale_after_s': 1.5,
            # a budget the functional tests cannot exhaust however fast the machine runs
            # them (the default 2/s with a burst of 10 is hit by a dozen quick refusals);
            # test_writes_are_rate_limited still drives it past the burst
            'writes_per_s': 5.0, 'write_burst': 40.0})
        procs.append(hmi)
        wait_until(lambda: port_file.exists() or hmi.popen.poll() is not None, 30.0,
                   what='HMI port file')
        assert hmi.popen.poll() is None, hmi.output()
        url = f'http://127.0.0.1:{int(port_file.read_text())}'
        test = TestNode(lease.domain_id, 'hmi_test_side')
        yield Line(lease.domain_id, url, tmp, audit, sim, mpc, hmi, test)
    finally:
        if test is not None:
            test.close()
        for p in reversed(procs):
            p.stop()
        lease.release()


@pytest.fixture
def ready_line(line):
    """The line with the MPC discovered by the HMI and T_m fresh on the page."""
    c = HmiClient(line.url)
    assert c.login('op', USERS['op'][0]) == 200
    assert c.ws_connect('/tse') == 101
    wait_for_update(c, lambda u: u['line'] == '/tse' and signal_of(
        u, 'die/melt_temperature')['quality'] == 'fresh' and controller_of(u) is not None
        and controller_of(u)['mode'] is not None and 'screw_speed.min_rpm' in
        controller_of(u)['params'], 40.0)
    c.close()
    return line


@pytest.fixture(scope='module')
def quality_line(line, users):
    """The line with the melt-index controller ``quality_controller`` on the simulator's
    material (the default profile has one); no soft sensor: the loop itself is not run.
    Module scope: a module's tests that use it come last, so the tests above
    see the line without it (server and browser tests each start their own)."""
    qc = NodeSubprocess('tse_mpc.quality_controller_node', line.domain, namespace='/tse',
                        params={'use_sim_time': True})
    try:
        c = HmiClient(line.url)
        assert c.login('vi', users['vi'][0]) == 200
        assert c.ws_connect('/tse') == 101
        wait_for_update(c, lambda u: (controller_of(u, QC) or {}).get('mode') == 'manual'
                        and 'blend.min' in controller_of(u, QC)['params']
                        and signal_of(u, 'feeder/blend')['quality'] == 'fresh', 60.0)
        c.close()
        yield line
    finally:
        qc.stop()


os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')


@pytest.fixture(scope='module')
def ros_context():
    """An rclpy context of its own (own domain id) for the node-building tests of a module."""
    import rclpy
    from rclpy.context import Context

    from tse_bringup.middleware import configure_middleware
    from tse_bringup.testing.ros_processes import claim_domain_id
    configure_middleware()
    with claim_domain_id(90, 101) as lease:
        ctx = Context()
        rclpy.init(context=ctx, domain_id=lease.domain_id)
        yield ctx
        rclpy.try_shutdown(context=ctx)
