"""``tse scenario NAME --robustness N``: parses, runs a tiny Monte Carlo, writes its files."""
from __future__ import annotations

import json
import sys

import numpy as np

from tse_bringup.cli import main
from tse_bringup.robustness_run import loop_scenario
from tse_bringup.scenario import Scenario

FIT = {
    'structure': 'armax', 'ts': 1.0, 'nk': 1,
    'A': [1.0, -1.0585, 0.07528], 'B': [0.0, -5.689e-05, 7.980e-05], 'F': [1.0],
    'C': [1.0, -0.2619, -0.2851], 'D': [1.0],
    'parameter_names': ['a1', 'a2', 'b1', 'b2', 'c1', 'c2'],
    'covariance': (np.diag([0.0505, 0.0496, 7.15e-6, 8e-6, 0.049, 0.021]) ** 2).tolist(),
    'input': 'drive/screw_speed', 'output': 'die/melt_temperature',
}


def test_scenarios_map_onto_the_loop():
    sc = loop_scenario(Scenario.load('tm_step', controller='pi'))
    assert (sc.name, sc.duration_s, sc.enable_at_s) == ('tm_step', 900.0, 5.0)
    assert sc.setpoint_changes == ((120.0, 212.0, 350.0),)
    pp = loop_scenario(Scenario.load('pp_disturbance'), duration_s=600.0)
    assert (pp.disturbance_at_s, pp.duration_s, pp.setpoint_changes) == (305.0, 600.0, ())


def test_help_says_what_the_exit_code_means(capsys):
    try:
        main(['scenario', '--help'])
    except SystemExit:
        pass
    out = ' '.join(capsys.readouterr().out.split())
    assert '--robustness N' in out and 'not whether every draw met its targets' in out


def test_tiny_run_writes_json_and_page(tmp_path, capsys):
    fit = tmp_path / 'tm.json'
    fit.write_text(json.dumps(FIT))
    had_rclpy = 'rclpy' in sys.modules          # other tests of the session may import it
    rc = main(['scenario', 'tm_step', '--robustness', '2', '--duration', '60', '--model',
               str(fit), '--seed', '3', '--out', str(tmp_path / 'runs'), '--results-dir',
               str(tmp_path / 'res')])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert had_rclpy or 'rclpy' not in sys.modules     # this path needs no ROS
    assert '[tse] draw 1/2' in err and '[tse] draw 2/2' in err and 'all targets' in err
    (path,) = (tmp_path / 'runs' / 'tm_step').glob('robustness-mpc-*/robustness.json')
    data = json.loads(path.read_text())
    assert data['summary']['draws'] == 2 and len(data['draws']) == 2
    assert data['seed'] == 3 and data['duration_s'] == 60.0
    assert set(data['summary']['targets']) == {'T_m_within_0.2_in_300s',
                                               'P_m_moves_less_than_noise', 'zero_violations'}
    page = (tmp_path / 'res' / 'robustness_tm_step_mpc.md').read_text()
    assert 'rejected as unstable' in page and '**all targets**' in page
    assert (tmp_path / 'res' / 'robustness_tm_step_mpc.json').exists()


def test_bad_model_is_exit_2(tmp_path, capsys):
    fit = tmp_path / 'bad.json'
    fit.write_text(json.dumps(dict(FIT, covariance=None)))
    rc = main(['scenario', 'tm_step', '--robustness', '2', '--model', str(fit), '--out',
               str(tmp_path)])
    assert rc == 2 and 'no covariance' in capsys.readouterr().err


def test_a_graph_controller_runs_with_the_parameters_its_graph_gives_it(tmp_path, capsys):
    """``--controller mpc_tuned``: the node ``mpc_tuned`` of ``closed_loop_mpc_tuned`` with
    its params file (model with the N -> P_m path, lighter moves), not the thesis MPC."""
    fit = tmp_path / 'tm.json'
    fit.write_text(json.dumps(FIT))
    iae = {}
    for ctrl in ('mpc', 'mpc_tuned'):
        rc = main(['scenario', 'tm_step', '--controller', ctrl, '--robustness', '2',
                   '--duration', '300', '--model', str(fit), '--seed', '3', '--out',
                   str(tmp_path / 'runs'), '--results-dir', str(tmp_path / 'res')])
        err = capsys.readouterr().err
        assert rc == 0, err
        (path,) = (tmp_path / 'runs' / 'tm_step').glob(f'robustness-{ctrl}-*/robustness.json')
        data = json.loads(path.read_text())
        iae[ctrl] = {d['draw']: d['cv']['T_m']['iae'] for d in data['draws'] if 'cv' in d}
    assert 'controller: node mpc_tuned of graph closed_loop_mpc_tuned' in err
    assert 'model_file=thesis_ch6_coupled' in err and 'weights.melt_pressure=0.001' in err
    assert (tmp_path / 'res' / 'robustness_tm_step_mpc_tuned.md').exists()
    # the same plants and noise: the tuned speed loop (100x lighter moves) is faster
    assert iae['mpc'].keys() == iae['mpc_tuned'].keys() and iae['mpc'], iae
    assert all(iae['mpc_tuned'][k] < 0.8 * iae['mpc'][k] for k in iae['mpc']), iae


def test_a_controller_that_is_not_an_mpc_node_is_refused_with_the_reason():
    from types import SimpleNamespace

    import pytest

    from tse_bringup.robustness_run import graph_controller_factory

    with pytest.raises(ValueError, match='npi is a tse_mpc.npi_node node'):
        graph_controller_factory(SimpleNamespace(graph='closed_loop_npi', controller='npi'))
    with pytest.raises(ValueError, match='has no node'):
        graph_controller_factory(SimpleNamespace(graph='closed_loop_mpc', controller='nope'))
