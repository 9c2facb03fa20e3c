"""Invalid seeds and non-finite metrics in the multi-seed summary, the page and the exit code.

A seed whose run checks failed is listed with them, meets no target, is kept out of the
aggregate; a settling time that never came (``inf``) shows per seed and is counted.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from tse_bringup import cli
from tse_bringup.scenario import Scenario
from tse_bringup.scenario_runner import ScenarioRun
from tse_bringup.seed_summary import SeedOutcome, aggregate_metrics, results_page, summarise

BAD_CHECK = {'name': 'controller_steps', 'passed': False,
             'figures': {'steps': 730, 'expected': 890.0, 'largest_gap_s': 18.3},
             'threshold': 'steps within 2% of span/period', 'reason': ''}


def outcomes():
    good = SeedOutcome(0, {'iae': 10.0, 'settle': 40.0, 'targets_met': {'fast': True}})
    never = SeedOutcome(1, {'iae': 14.0, 'settle': float('inf'),
                            'targets_met': {'fast': False}})
    invalid = SeedOutcome(2, {'iae': 1.0, 'settle': 5.0, 'targets_met': {'fast': True}},
                          valid=False, failed_checks=[BAD_CHECK])
    return [good, never, invalid]


def test_invalid_seed_meets_nothing_and_is_not_averaged():
    s = summarise('tm_step', 'mpc', outcomes())
    assert s['invalid_seeds'] == [2] and s['failed_seeds'] == []
    assert s['targets'] == {'fast': {'met': 1, 'of': 3}}        # seed 2 "met" it: not counted
    assert s['aggregate_seeds'] == [0, 1]
    assert s['aggregate']['iae']['mean'] == pytest.approx(12.0)   # 1.0 of seed 2 left out
    assert s['runs'][2]['valid'] is False
    assert s['runs'][2]['failed_checks'][0]['name'] == 'controller_steps'
    assert s['runs'][0]['valid'] is True and 'failed_checks' not in s['runs'][0]
    assert s['per_seed']['settle'] == {'0': 40.0, '1': float('inf'), '2': 5.0}


def test_a_target_only_an_invalid_seed_reported_is_listed_unmet():
    only = SeedOutcome(0, {'targets_met': {'fast': True}}, valid=False)
    assert summarise('x', None, [only])['targets'] == {'fast': {'met': 0, 'of': 1}}


def test_never_settling_is_shown_and_counted():
    agg = aggregate_metrics([{'settle': 40.0}, {'settle': float('inf')}])
    assert agg['settle'] == {'mean': 40.0, 'std': 0.0, 'min': 40.0, 'max': 40.0, 'n': 1,
                             'non_finite': 1}
    assert aggregate_metrics([{'settle': float('inf')}] * 2) == {
        'settle': {'n': 0, 'non_finite': 2}}                     # kept, not dropped


def test_results_page_lists_invalid_seeds_and_non_finite_values():
    md = results_page(summarise('tm_step', 'mpc', outcomes())).markdown()
    assert '**Invalid (run checks failed): 2**' in md
    assert '| metric | seed 0 | seed 1 | seed 2 (invalid) | mean | min – max |' in md
    assert '| settle | 40 | inf | 5 | 40 (1 seeds; 1 not finite) | 40 – 40 |' in md
    assert 'Seed 2 is invalid: its run checks failed' in md
    assert '| controller_steps | steps 730, expected 890, largest_gap_s 18.3 |' in md
    allinf = [SeedOutcome(k, {'settle': float('inf')}) for k in range(2)]
    assert '| settle | inf | inf | none finite (2 seeds) | — |' in results_page(
        summarise('x', None, allinf)).markdown()


def _fake_run(valid: bool):
    def run_scenario(scenario: Scenario, run_dir: Path, *, seed: int = 0, **_kw):
        run = ScenarioRun(scenario=scenario, run_dir=Path(run_dir), bag_path=Path(run_dir) /
                          'bag', seed=seed, namespace='/tse',
                          metrics={'targets_met': {'fast': True}})
        run.run_checks = {'controller_steps': BAD_CHECK} if not valid else {}
        run.valid = valid
        return run
    return run_scenario


@pytest.mark.parametrize('valid, code', [(True, 0), (False, 3)])
def test_tse_scenario_exits_3_when_a_seed_is_invalid(tmp_path, capsys, monkeypatch, valid,
                                                     code):
    import tse_bringup.scenario_runner as runner
    monkeypatch.setattr(runner, 'run_scenario', _fake_run(valid))
    yaml_file = tmp_path / 'fake.yaml'
    yaml_file.write_text('scenario: fake\ngraph: sim_recorded\nduration_s: 1.0\n')
    assert cli.main(['scenario', str(yaml_file), '--quiet', '--out', str(tmp_path),
                     '--domain-id', '5']) == code
    out = capsys.readouterr()
    summary = json.loads(out.out)
    assert summary['invalid_seeds'] == ([] if valid else [0])
    assert summary['targets']['fast']['met'] == (1 if valid else 0)
    if not valid:
        assert 'seed 0 INVALID' in out.err and 'FAIL controller_steps' in out.err


def test_help_names_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        cli.main(['scenario', '--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert '3 no seed failed but one is invalid' in text and "'valid'" in text


def test_metrics_json_of_an_invalid_run_meets_no_target(tmp_path):
    from tse_bringup.scenario_runner import run_summary
    scenario = Scenario.from_dict({'scenario': 'fake', 'graph': 'sim_recorded',
                                   'duration_s': 1.0})
    run = _fake_run(False)(scenario, tmp_path, seed=4)
    d = run_summary(run)
    assert d['valid'] is False and d['failed_checks'] == ['controller_steps']
    assert d['targets_met'] == {'fast': False}                 # the report said True
    assert d['metrics']['targets_met'] == {'fast': True}       # kept as the report gave it
    assert d['run_checks']['controller_steps']['figures']['largest_gap_s'] == 18.3
    assert run_summary(_fake_run(True)(scenario, tmp_path))['targets_met'] == {'fast': True}
