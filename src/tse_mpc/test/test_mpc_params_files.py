"""The shipped tunings of the ``mpc`` node as the graphs give them (no ROS): the thesis file
over the robust defaults is the thesis's MPC, as ``MpcSettings``' own defaults are."""
from __future__ import annotations

from importlib.resources import files

import yaml

from tse_bringup.graph_description import GraphDescription
from tse_mpc.mpc_core import MpcSettings
from tse_mpc.mpc_node import MpcNode, mpc_parameters


def _settings(overrides: dict) -> tuple[dict, MpcSettings]:
    p = mpc_parameters(overrides)
    return p, MpcNode.settings_from(p)


def test_the_thesis_file_gives_the_thesis_mpc():
    text = files('tse_mpc').joinpath('config/mpc_node.thesis.params.yaml').read_text()
    p, s = _settings(yaml.safe_load(text)['/**']['ros__parameters'])
    core = MpcSettings()               # the core's defaults are the thesis's tuning
    assert p['model_file'] == 'thesis_ch6'
    assert (s.prediction_horizon, s.control_horizon) == (core.prediction_horizon,
                                                        core.control_horizon) == (70, 1)
    assert s.output_weights == core.output_weights == (3.0, 1.0)
    assert s.move_weights == core.move_weights == (0.01, 0.1)
    assert s.setpoint_time_constant_s == (0.0, 0.0)
    assert s.reference_time_constant_s == (0.0, 0.0)


def test_the_defaults_are_the_robust_tuning_and_its_graph_adds_nothing():
    p, s = _settings({})
    assert p['model_file'] == 'thesis_ch6_coupled'
    assert (s.prediction_horizon, s.control_horizon) == (300, 1)
    assert s.output_weights == (3.0, 0.05) and s.move_weights == (0.001, 0.1)
    assert s.setpoint_time_constant_s == (120.0, 0.0)
    node = next(n for n in GraphDescription.load('closed_loop_mpc_robust').nodes
                if n.name == 'mpc_robust')
    assert mpc_parameters(node.effective_parameters()) == p


def test_the_graphs_load_the_tuning_they_name():
    for graph, node, model, horizon in [('closed_loop_mpc', 'mpc', 'thesis_ch6', 70),
                                        ('closed_loop_quality', 'mpc', 'thesis_ch6', 70),
                                        ('closed_loop_mpc_tuned', 'mpc_tuned',
                                         'thesis_ch6_coupled', 70),
                                        ('closed_loop_mpc_robust', 'mpc_robust',
                                         'thesis_ch6_coupled', 300)]:
        desc = next(n for n in GraphDescription.load(graph).nodes if n.name == node)
        p = mpc_parameters(desc.effective_parameters())
        assert (p['model_file'], p['prediction_horizon']) == (model, horizon), graph
