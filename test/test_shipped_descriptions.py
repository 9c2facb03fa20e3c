"""Every shipped graph and scenario loads, names installed modules, and fits together."""
from __future__ import annotations

import importlib.util

import pytest

from tse_bringup.graph_description import GraphDescription, shipped_graphs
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
