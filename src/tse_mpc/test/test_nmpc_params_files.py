"""The shipped tunings of the ``nmpc`` node as the graphs give them (no ROS): the node's
defaults are the global n-MPC, the thesis file over them is the thesis's fused n-MPC, as
``NmpcSettings``' own defaults are."""
from __future__ import annotations

from importlib.resources import files

import yaml

from tse_bringup.base_node import parameters_with_defaults
from tse_bringup.graph_description import GraphDescription
from tse_mpc.multimodel_node import common_specs
from tse_mpc.nmpc_control import NmpcSettings
from tse_mpc.nmpc_node import nmpc_factory, nmpc_specs

TUNING = ('variant', 'horizon', 'control_horizon', 'output_weight', 'move_weight',
          'input_weight', 'disturbance_noise_ratio', 'membership_shape', 'global_solver')


def _parameters(overrides: dict) -> dict:
    return parameters_with_defaults(overrides, common_specs() + nmpc_specs(), 'nmpc')


def _graph_parameters(graph: str) -> dict:
    node = next(n for n in GraphDescription.load(graph).nodes
                if n.module == 'tse_mpc.nmpc_node')
    return _parameters(node.effective_parameters())


def test_the_thesis_file_gives_the_thesis_n_mpc():
    text = files('tse_mpc').joinpath('config/nmpc_node.thesis.params.yaml').read_text()
    p = _parameters(yaml.safe_load(text)['/**']['ros__parameters'])
    core = NmpcSettings()             # the core's defaults are the thesis's n-MPC
    assert {k: p[k] for k in TUNING} == {k: getattr(core, k) for k in TUNING}
    assert (p['variant'], p['horizon'], p['control_horizon'], p['move_weight']) == (
        'fused', 10, 1, 1.0)


def test_the_defaults_are_the_global_n_mpc_and_its_graph_adds_only_scheduling():
    p = _parameters({})
    assert {k: p[k] for k in TUNING} == {
        'variant': 'global', 'horizon': 100, 'control_horizon': 6, 'output_weight': 1.0,
        'move_weight': 0.15, 'input_weight': 0.01, 'disturbance_noise_ratio': 0.2,
        'membership_shape': 'triangular', 'global_solver': 'gauss_newton'}
    shipped = _graph_parameters('closed_loop_nmpc_global')
    assert {k: v for k, v in shipped.items() if v != p[k]} == {'step_priority': 20,
                                                              'nice': -10}
    _, built = nmpc_factory({})           # the defaults make a controller
    assert built['variant'] == 'global'


def test_the_ch7_reproduction_graphs_run_the_thesis_tuning():
    thesis = {k: getattr(NmpcSettings(), k) for k in TUNING}
    for graph, differs in [('closed_loop_nmpc', {}),
                           ('closed_loop_nmpc_blended', {'variant': 'blended'}),
                           ('closed_loop_nmpc_tuned', {'move_weight': 0.5}),
                           ('closed_loop_mpc130', {})]:
        p = _graph_parameters(graph)
        assert {k: p[k] for k in TUNING} == {**thesis, **differs}, graph
    assert _graph_parameters('closed_loop_mpc130')['regimes'] == ['regime2']
