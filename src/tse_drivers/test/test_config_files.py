"""Shipped configuration: params files, the virtual-devices graph, the certificate CLI."""
from __future__ import annotations

import importlib.resources
from pathlib import Path

import pytest
import yaml
from cryptography import x509

from tse_bringup.graph_description import GraphDescription
from tse_drivers import feeder_bridge_node, plc_bridge_node
from tse_drivers.certs import generate_certificate, main as certs_main

CONFIG = Path(str(importlib.resources.files('tse_drivers') / 'config'))
SPECS = {
    'tse_drivers.plc_bridge_node': {s.name for s in plc_bridge_node._SPECS},
    'tse_drivers.feeder_bridge_node': {s.name for s in feeder_bridge_node._SPECS},
}


@pytest.mark.parametrize('name, module', [
    ('plc_bridge.yaml', 'tse_drivers.plc_bridge_node'),
    ('feeder_bridge.yaml', 'tse_drivers.feeder_bridge_node'),
])
def test_params_files_set_every_declared_parameter_and_nothing_else(name, module):
    params = yaml.safe_load((CONFIG / name).read_text())['/**']['ros__parameters']
    assert set(params) == SPECS[module]
    specs = {s.name: s for s in (plc_bridge_node._SPECS + feeder_bridge_node._SPECS)}
    for key, value in params.items():
        assert specs[key].check(value) is None, (key, value)


def test_virtual_devices_graph_is_valid_and_its_parameters_are_declared():
    g = GraphDescription.load(CONFIG / 'graph_virtual_devices.yaml')
    assert g.namespace == '/tse'
    modules = {n.name: n.module for n in g.nodes}
    assert modules['virtual_devices'] == 'tse_sim.virtual_devices_node'
    for node in g.nodes:
        if node.module in SPECS:
            assert set(node.parameters) <= SPECS[node.module], node.name
    ports = {n.name: n.parameters for n in g.nodes}
    # (the virtual_devices keys are checked by tse_sim's node test)
    assert str(ports['virtual_devices']['opcua.port']) in ports['plc_bridge']['url']
    assert ports['virtual_devices']['modbus.tcp_port'] == ports['feeder_bridge']['port']


def test_certificate_cli_and_validation(tmp_path, capsys):
    assert certs_main(['--out', str(tmp_path), '--name', 'b', '--uri', 'urn:x:b',
                       '--host', 'plc.local', '--ip', '10.0.0.7', '--days', '30']) == 0
    cert = x509.load_der_x509_certificate((tmp_path / 'b_cert.der').read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ['plc.local']
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ['10.0.0.7']
    days = (cert.not_valid_after_utc - cert.not_valid_before_utc).days
    assert days == 30
    assert 'b_key.pem' in capsys.readouterr().out
    with pytest.raises(ValueError, match='key_size must be >= 2048'):
        generate_certificate(tmp_path / 'c', tmp_path / 'k', 'urn:x', 'x', key_size=1024)
    with pytest.raises(ValueError, match='application_uri'):
        generate_certificate(tmp_path / 'c', tmp_path / 'k', '', 'x')
