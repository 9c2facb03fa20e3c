"""Issue 13 on the multimodel controller nodes (``npi_controller``, ``nmpc_controller``).

The test side plays plant, drive (read-back set-point) and scheduler at 10 Hz of wall time
(:class:`FakePlant` of the node tests); each case was reproduced on the MPC before the fix and
the n-PI / n-MPC share the path (:class:`tse_mpc.multimodel_node.MultimodelControllerNode`).
"""
from __future__ import annotations

import importlib.util
from importlib.resources import files
from pathlib import Path

import numpy as np
import pytest

from tse_bringup.testing.ros_processes import NodeSubprocess, TestNode

NS = '/tse'
NODES = {'npi': ('tse_mpc.npi_node', 'npi_controller'),
         'nmpc': ('tse_mpc.nmpc_node', 'nmpc_controller')}
RATE_RPM_S = 5.0
# the fused n-MPC these cases were written on; the node's defaults are the global n-MPC
THESIS_NMPC = str(files('tse_mpc').joinpath('config/nmpc_node.thesis.params.yaml'))


def _fake_plant_class():
    spec = importlib.util.spec_from_file_location(
        '_npi_nmpc_nodes', Path(__file__).with_name('test_npi_nmpc_nodes.py'))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.FakePlant, module._status


FakePlant, _status = _fake_plant_class()


@pytest.fixture(params=sorted(NODES))
def line(request, domain):
    """``line(**params) -> (plant, client, fqn, name, cmds, diags)`` with a fresh node."""
    from diagnostic_msgs.msg import DiagnosticArray
    from std_msgs.msg import Float64
    module, name = NODES[request.param]
    started = []

    def make(plant_values=None, follow=True, **params):
        # an unchanged command is sent every publish period here (command_refresh_s 0.1 s),
        # so each touch point sees a command stream; the refresh itself is tested in
        # test_npi_nmpc_nodes.py
        base = {'ts_s': 0.3, 'stale_timeout_s': 0.5, 'fault_timeout_s': 0.6,
                'weights_timeout_s': 0.5, 'tm_flatline_timeout_s': 0.0,
                'command_refresh_s': 0.1}
        if request.param == 'nmpc':
            base['move_weight'] = 0.05
        proc = NodeSubprocess(module, domain, namespace=NS, params={**base, **params},
                              params_file=THESIS_NMPC if request.param == 'nmpc' else None)
        client = TestNode(domain)
        started.append((proc, client))
        plant = FakePlant(client)
        plant.follow = follow
        plant.values.update(plant_values or {})       # before the first sample goes out
        cmds = client.subscribe(Float64, f'{NS}/drive/screw_speed/command')
        diags = client.subscribe(DiagnosticArray, '/diagnostics')
        client.wait_until(lambda: client.node_visible(name, NS), 30.0, what=f'{name} up')
        return plant, client, f'{NS}/{name}', name, cmds, diags
    yield make
    for proc, client in started:
        client.close()
        proc.stop()


def enable(client, fqn, on=True):
    from std_srvs.srv import SetBool
    return client.call(SetBool, f'{fqn}/enable', SetBool.Request(data=on))


def enable_when_ready(client, fqn):
    res = None

    def accepted():
        nonlocal res
        res = enable(client, fqn)
        return res.success
    client.wait_until(accepted, 20.0, what='AUTO accepted')
    return res


def test_a_wrong_speed_reading_at_the_switch_does_not_become_the_command(line):
    plant, client, fqn, name, cmds, diags = line()
    plant.follow = False
    plant.values.update(sp=130.46, n=169.0)         # the speed sensor reads wrong
    client.spin(1.0)
    res = enable_when_ready(client, fqn)
    assert 'AUTO from 130.46 rpm (read-back set-point)' in res.message, res.message
    client.wait_until(lambda: len(cmds) > 5, 10.0, what='commands')
    first = cmds[0].data
    assert abs(first - 130.46) <= RATE_RPM_S * 0.1 + 1e-9, [m.data for m in cmds[:5]]


def test_a_respawned_controller_resumes_from_the_drive_setpoint(line):
    # the drive holds 129 rpm and turns at 130 (+1 offset)
    plant, client, fqn, name, cmds, diags = line(start_auto=True, follow=False,
                                                 plant_values={'sp': 129.0, 'n': 130.0})
    client.wait_until(lambda: len(cmds) > 3, 20.0, what='start_auto commands')
    assert abs(cmds[0].data - 129.0) <= RATE_RPM_S * 0.1 + 1e-9, [m.data for m in cmds[:5]]


def test_a_tripped_drive_drops_to_tracking_and_auto_returns_only_on_request(line):
    plant, client, fqn, name, cmds, diags = line()
    enable_when_ready(client, fqn)
    client.wait_until(lambda: len(cmds) > 5, 10.0, what='AUTO commands')
    plant.follow = False
    held = plant.values['sp']
    t0 = client.node.get_clock().now().nanoseconds
    while (client.node.get_clock().now().nanoseconds - t0) * 1e-9 < 5.0:
        plant.values['n'] = max(0.0, plant.values['n'] - 1.0)      # 10 rpm/s to a stop
        client.spin(0.1)
    client.wait_until(lambda: (st := _status(diags, name)) is not None
                      and 'tracking' in st.message and st.level[0] == 2, 10.0,
                      what='tracking reported as ERROR')
    n0 = len(cmds)
    client.spin(1.0)
    assert len(cmds) == n0, 'no command while tracking'
    res = enable(client, fqn)
    assert not res.success and 'does not follow' in res.message, res.message
    plant.values['n'] = held + 1.0               # reset: the drive runs at its set-point again
    client.wait_until(lambda: enable(client, fqn).success, 10.0, what='AUTO on request')
    client.wait_until(lambda: len(cmds) > n0, 5.0, what='AUTO commands again')
    assert abs(cmds[n0].data - held) <= RATE_RPM_S * 0.1 + 1e-9


def test_a_foreign_writer_is_reported(line):
    from std_msgs.msg import Float64
    plant, client, fqn, name, cmds, diags = line()
    rogue = client.node.create_publisher(Float64, f'{NS}/drive/screw_speed/command', 10)
    enable_when_ready(client, fqn)
    client.wait_until(lambda: rogue.get_subscription_count() > 0, 10.0, what='rogue matched')
    plant.follow = False                          # the drive ignores everyone in this test
    rogue.publish(Float64(data=221.0))
    client.wait_until(lambda: (st := _status(diags, name)) is not None
                      and 'foreign writer' in st.message and '221' in st.message, 10.0,
                      what='foreign writer reported')


def test_limits_stay_inside_the_engineering_envelope_and_tightening_is_accepted(line):
    plant, client, fqn, name, cmds, diags = line()
    enable_when_ready(client, fqn)
    for key, value in (('screw_speed.max_rpm', 1200.0), ('screw_speed.rate_rpm_s', 100.0)):
        res = client.set_parameters(fqn, {key: value})[0]
        assert not res.successful and 'engineering envelope' in res.reason, res.reason
    client.wait_until(lambda: len(cmds) > 3, 10.0, what='commands')
    assert client.set_parameters(fqn, {'screw_speed.max_rpm': 120.0})[0].successful
    n0 = len(cmds)
    client.wait_until(lambda: cmds[-1].data <= 120.0 + 1e-9, 10.0, what='back inside')
    u = np.array([m.data for m in cmds[n0 - 1:]])
    assert np.max(np.abs(np.diff(u))) <= RATE_RPM_S * 0.1 + 1e-9


def test_a_jump_of_the_melt_temperature_inside_the_band_holds_the_speed(line):
    plant, client, fqn, name, cmds, diags = line(fault_timeout_s=2.0)
    enable_when_ready(client, fqn)
    client.wait_until(lambda: len(cmds) > 3, 10.0, what='commands')
    plant.values['tm'] = 300.0
    client.wait_until(lambda: (st := _status(diags, name)) is not None
                      and 'jumped' in st.message, 10.0, what='jump reported')
    client.spin(2.0)
    u = np.array([m.data for m in cmds])
    assert np.min(u) > 125.0, 'N not driven down by the implausible T_m'


def test_a_frozen_melt_temperature_is_reported(line):
    plant, client, fqn, name, cmds, diags = line(tm_flatline_timeout_s=2.0)
    enable_when_ready(client, fqn)
    client.wait_until(lambda: (st := _status(diags, name)) is not None
                      and 'frozen' in st.message, 15.0, what='frozen T_m reported')
