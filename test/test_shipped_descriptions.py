"""Every shipped graph and scenario loads, names installed modules, and fits together."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import yaml

from tse_bringup.graph_description import (
    CONTROLLER_MODULES, GraphDescription, GraphError, shipped_graphs)
from tse_bringup.scenario import Scenario, shipped_scenarios

GRAPHS = sorted(shipped_graphs())
SCENARIOS = sorted(shipped_scenarios())


@pytest.mark.parametrize('name', GRAPHS)
def test_graph_loads_and_its_modules_exist(name):
    graph = GraphDescription.load(name)
    assert graph.name == name
    for node in graph.nodes:
        assert importlib.util.find_spec(node.module) is not None, node.module


@pytest.mark.parametrize('name', SCENARIOS)
def test_scenario_loads_for_each_controller(name):
    base = Scenario.load(name)
    for ctrl in base.controllers or (base.controller,):
        s = Scenario.load(name, controller=ctrl)
        graph = GraphDescription.load(s.graph)
        nodes = {n.name for n in graph.nodes}
        for action in s.actions:
            if action.kind == 'set':
                assert action.spec['node'] in nodes, (name, ctrl, action)
            if action.kind == 'call':
                assert action.spec['service'].split('/')[0] in nodes, (name, ctrl, action)
        assert s.report_function() is not None


def _controller_modules_in_tse_mpc() -> set[str]:
    """Node modules of tse_mpc that declare ``start_auto`` (the controllers).

    A module counts when it declares ``start_auto`` or builds on a module that does (a base
    class), and has a ``main`` (a node one can run: ``multimodel_node`` holds only a base).
    """
    root = Path(importlib.util.find_spec('tse_mpc').origin).parent
    texts = {p.stem: p.read_text() for p in root.glob('*_node.py')}
    own = {m for m, text in texts.items() if "'start_auto'" in text}
    # nodes built on a controller base class
    users = {m for m, text in texts.items() if any(f'from tse_mpc.{o} import' in text
                                                   for o in own)}
    return {f'tse_mpc.{m}' for m in own | users if 'def main(' in texts[m]}


def test_controller_modules_are_the_ones_with_start_auto_default_false():
    from tse_mpc import mpc_node, multimodel_node
    found = _controller_modules_in_tse_mpc()
    assert {'tse_mpc.mpc_node', 'tse_mpc.pi_node', 'tse_mpc.npi_node',
            'tse_mpc.nmpc_node'} <= found
    assert found <= CONTROLLER_MODULES
    for specs in (mpc_node.common_specs(), multimodel_node.common_specs()):
        (start_auto,) = [s for s in specs if s.name == 'start_auto']
        assert start_auto.default is False and start_auto.read_only


@pytest.mark.parametrize('name', GRAPHS)
def test_every_controller_states_its_start_mode(name):
    graph = GraphDescription.load(name)
    raw = yaml.safe_load(shipped_graphs()[name].read_text())
    for node, entry in zip(graph.nodes, raw['nodes']):
        if node.module in CONTROLLER_MODULES:
            assert entry.get('start_mode') in ('manual', 'auto'), (name, node.name)
            assert node.start_mode == entry['start_mode']
    if name in ('closed_loop_mpc', 'plant_drivers'):
        assert [(n.name, n.start_mode) for n in graph.controllers] == [('mpc', 'manual')]
    if name == 'closed_loop_virtual_devices':
        assert [(n.name, n.start_mode) for n in graph.controllers] == [('mpc', 'auto')]


def _mpc_graph(**mpc: object) -> dict:
    return {'graph': 'g', 'nodes': [{'name': 'mpc', 'module': 'tse_mpc.mpc_node', **mpc}]}


def test_start_mode_must_agree_with_start_auto(tmp_path):
    unstated = GraphDescription.from_dict(_mpc_graph(parameters={'start_auto': True}))
    assert [n.start_mode for n in unstated.controllers] == ['auto']    # taken from start_auto
    with pytest.raises(GraphError, match='start_mode auto disagrees with its start_auto false'):
        GraphDescription.from_dict(_mpc_graph(start_mode='auto'))
    with pytest.raises(GraphError, match='start_mode manual disagrees with its start_auto true'):
        GraphDescription.from_dict(_mpc_graph(start_mode='manual',
                                              parameters={'start_auto': True}))
    params = tmp_path / 'mpc.params.yaml'
    params.write_text(yaml.safe_dump({'/**': {'ros__parameters': {'start_auto': True}}}))
    with pytest.raises(GraphError, match='disagrees'):      # a params file counts too
        GraphDescription.from_dict(_mpc_graph(start_mode='manual',
                                              params_files=[str(params)]))
    with pytest.raises(GraphError, match='must be one of'):
        GraphDescription.from_dict(_mpc_graph(start_mode='on'))
    graph = GraphDescription.from_dict(_mpc_graph(start_mode='manual'))
    moved = graph.with_overrides({'mpc': {'start_auto': True}})
    assert [n.start_mode for n in moved.controllers] == ['auto']
