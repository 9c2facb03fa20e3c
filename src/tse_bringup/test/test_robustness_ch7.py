"""``tse scenario speed_range --controller C --robustness N`` for the ch. 7 controllers."""
from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from tse_bringup import robustness_ch7 as rc7
from tse_bringup.cli import main
from tse_bringup.robustness_run import EXIT_BAD_ARGS, EXIT_DRAW_FAILED
from tse_bringup.scenario import Action, Scenario
from tse_mpc.local_model_draws import LocalModelDraw
from tse_mpc.speed_range import speed_range_staircase


def test_the_shipped_scenario_is_the_speed_range_staircase() -> None:
    stair = rc7.staircase_of(Scenario.load('speed_range', controller='nmpc_global'))
    ref = speed_range_staircase()
    assert [s.setpoint_c for s in stair.steps] == [s.setpoint_c for s in ref.steps]
    assert [s.start_s for s in stair.steps] == [s.start_s for s in ref.steps]
    assert stair.duration_s == ref.duration_s
    short = Scenario.load('speed_range', controller='nmpc_global')
    cut = rc7.staircase_of(SimpleNamespace(name='x', actions=short.actions, duration_s=1500.0))
    assert [s.start_s for s in cut.steps] == [0.0, 600.0] and cut.duration_s == 1500.0
    other = SimpleNamespace(name='odd', duration_s=100.0, actions=(
        Action(5.0, 'set', {'node': 'n', 'param': 'setpoint.melt_temperature', 'value': 210.0}),
        Action(9.0, 'publish', {'topic': 'x', 'value': 1.0})))
    with pytest.raises(ValueError, match='no pure-Python counterpart'):
        rc7.staircase_of(other)


def test_controllers_are_built_as_their_graph_configures_them() -> None:
    g = rc7.controller_setup('closed_loop_nmpc_global', 'nmpc_global')
    assert g.parameters['move_weight'] == 0.15 and g.ts_s == 4.0
    assert (g.limits.u_min_rpm, g.limits.u_max_rpm, g.limits.rate_rpm_s) == (95.0, 165.0, 5.0)
    ctrl = g.factory()
    assert ctrl.mpc.settings.variant == 'global' and ctrl.mpc.settings.move_weight == 0.15
    assert ctrl.mpc.settings.global_solver == 'gauss_newton'
    assert g.factory() is not ctrl                       # a fresh controller per run
    p = rc7.controller_setup('closed_loop_npi', 'npi')
    assert type(p.factory()).__name__ == 'NpiLoopController'
    with pytest.raises(ValueError, match='not an n-PI or n-MPC'):
        rc7.controller_setup('closed_loop_mpc', 'mpc')
    assert rc7.is_ch7_controller(Scenario.load('speed_range', controller='npi'))
    assert not rc7.is_ch7_controller(Scenario.load('tm_step'))


def _fake_runs(monkeypatch, figures: dict[str, dict]) -> None:
    def one_run(setup, overrides, stair, seed, memberships, band):
        f = figures[setup.name]
        if isinstance(f, Exception):
            raise f
        return {'iae': f['iae'], 'tv_n': f['tv_n'], 'violations': f.get('violations', 0),
                'worst_dip_c': 0.0, 'worst_overshoot_c': 0.0, 'wall_s': 1.0,
                'x_real_time': 1000.0}
    monkeypatch.setattr(rc7, '_one_run', one_run)


@pytest.mark.parametrize('mine, met, failed', [
    ({'iae': 100.0, 'tv_n': 30.0}, True, ''),
    ({'iae': 111.0, 'tv_n': 30.0}, False, 'iae_within_10pct_of_npi'),
    ({'iae': 100.0, 'tv_n': 34.0}, False, 'tv_at_most_a_third_of_npi'),
    ({'iae': 100.0, 'tv_n': 30.0, 'violations': 1}, False, 'zero_violations'),
])
def test_the_verdict_of_a_draw_fails_on_each_target(monkeypatch, mine, met, failed) -> None:
    _fake_runs(monkeypatch, {'nmpc_global': mine, 'npi': {'iae': 100.0, 'tv_n': 100.0}})
    setups = {'nmpc_global': SimpleNamespace(name='nmpc_global'),
              'npi': SimpleNamespace(name='npi')}
    draw = LocalModelDraw(0, (-0.92, -0.92, -0.93), (0.0108, 0.0105, 0.0079))
    r = rc7.run_draw(draw, setups, None, 0, None, 0.1, 'nmpc_global')
    assert r['met'] is met
    assert [k for k, v in r['targets'].items() if not v] == ([failed] if failed else [])


def test_a_short_run_writes_json_and_page(tmp_path, capsys) -> None:
    rc = main(['scenario', 'speed_range', '--controller', 'nmpc_global', '--robustness', '2',
               '--duration', '700', '--seed', '4', '--out', str(tmp_path / 'runs'),
               '--results-dir', str(tmp_path / 'res')])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert '[draw 1/2]' in err and '[draw 2/2]' in err
    (path,) = (tmp_path / 'runs' / 'speed_range').glob('robustness-*/robustness.json')
    data = json.loads(path.read_text())
    assert data['controller'] == 'nmpc_global' and data['draw_seed'] == 4
    assert data['summary']['draws'] == 2 and len(data['draws']) == 2
    for d in data['draws']:
        assert set(d['runs']) == {'nmpc_global', 'npi'} and not d['failed']
        assert all(np.isfinite(r['iae']) and r['iae'] > 0 for r in d['runs'].values())
    page = (tmp_path / 'res' / 'robustness_speed_range_nmpc_global.md').read_text()
    assert '**all targets**' in page and 'Per draw.' in page
    assert (tmp_path / 'res' / 'robustness_speed_range_nmpc_global.png').stat().st_size > 0


def test_a_failed_run_is_reported_and_the_exit_code_says_so(tmp_path, monkeypatch,
                                                            capsys) -> None:
    _fake_runs(monkeypatch, {'nmpc_global': {'iae': 1.0, 'tv_n': 1.0},
                             'npi': RuntimeError('plant blew up')})
    rc = main(['scenario', 'speed_range', '--controller', 'nmpc_global', '--robustness', '3',
               '--out', str(tmp_path)])
    out = capsys.readouterr()
    assert rc == EXIT_DRAW_FAILED
    summary = json.loads(out.out)
    assert summary['failed'] == 3 and summary['ran'] == 3
    assert summary['all_targets'] == {'met': 0, 'of': 3, 'fraction': 0.0}
    assert 'plant blew up' in out.err


@pytest.mark.parametrize('extra, message', [
    (['--robustness', '0'], 'must be >= 1'),
    (['--robustness', '2', '--model', 'x.json'], '--model is for the ch. 6 channels'),
    (['--robustness', '2', '--no-noise'], '--no-noise and --nominal-model are for the ch. 6'),
    (['--robustness', '2', '--nominal-model', 'thesis_ch6_coupled'], 'for the ch. 6 loop'),
])
def test_bad_arguments_are_exit_2(tmp_path, capsys, extra, message) -> None:
    rc = main(['scenario', 'speed_range', '--controller', 'npi', *extra, '--out',
               str(tmp_path)])
    assert rc == EXIT_BAD_ARGS and message in capsys.readouterr().err
