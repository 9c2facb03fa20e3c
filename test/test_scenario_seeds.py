"""``tse scenario --seeds``: a failed seed stays in the summary and the results page.

A real two-seed run of a tiny scenario (simulator and recorder, 10 s of sim time at 50x);
its report raises on odd seeds, so seed 1 fails the way a run whose bag is unusable does,
and seed 2 must still run.
"""
from __future__ import annotations

import json

import pytest
from tse_bringup import cli
from tse_bringup.seed_summary import SeedOutcome, aggregate_metrics, results_page, summarise

pytestmark = pytest.mark.slow

SCENARIO = """\
scenario: seeds_check
description: simulator and recorder, nothing done
graph: sim_recorded
duration_s: 10.0
real_time_factor: 50.0
actions: []
report: tse_bringup.testing.scenario_reports:odd_seed_fails_report
"""


def test_failed_seed_is_kept_counted_and_makes_the_exit_code_1(tmp_path, capsys, domain_id):
    yaml_file = tmp_path / 'seeds_check.yaml'
    yaml_file.write_text(SCENARIO)
    results = tmp_path / 'results'
    code = cli.main(['scenario', str(yaml_file), '--seed', '1', '--seeds', '2', '--quiet',
                     '--out', str(tmp_path / 'runs'), '--domain-id', str(domain_id),
                     '--results-dir', str(results)])
    out = capsys.readouterr()
    assert code == 1, out.err
    summary = json.loads(out.out)
    assert summary['seeds'] == [1, 2] and summary['failed_seeds'] == [1]   # seed 2 still ran
    assert summary['targets'] == {'has_samples': {'met': 1, 'of': 2}}
    failed, ok = summary['runs']
    assert ok['metrics']['samples']['melt_temperature'] > 0
    assert failed['error'] == 'RuntimeError: seed 1 refused by the test report'
    assert 'seed 1 FAILED' in out.err and 'failed seeds: [1] of [1, 2]' in out.err
    page = (results / 'scenario_seeds_check_run.md').read_text()
    assert '**failed: 1** (counted as not met)' in page
    assert '| has_samples | 1 of 2 |' in page
    assert 'Seed 1 failed: `RuntimeError: seed 1 refused by the test report`' in page
    assert 'Written by `tse scenario ' in page and '--seeds 2' in page


def test_summary_counts_failed_seeds_as_not_met_and_aggregates_the_rest():
    a = SeedOutcome(0, {'iae': 10.0, 'settle': float('inf'), 'targets_met': {'fast': True}})
    b = SeedOutcome(1, {'iae': 14.0, 'settle': 30.0, 'targets_met': {'fast': False}})
    c = SeedOutcome(2, error='RuntimeError: node mpc died')
    s = summarise('tm_step', 'mpc', [a, b, c])
    assert s['failed_seeds'] == [2] and s['targets'] == {'fast': {'met': 1, 'of': 3}}
    assert s['aggregate']['iae'] == pytest.approx(
        {'mean': 12.0, 'std': 2.8284271, 'min': 10.0, 'max': 14.0, 'n': 2})
    assert s['aggregate']['settle']['n'] == 1                         # inf left out, said so
    assert s['runs'][2]['error'] == 'RuntimeError: node mpc died'
    assert 'metrics' not in s['runs'][2]
    md = results_page(s, command='tse scenario tm_step --seeds 3').markdown()
    assert '| fast | 1 of 3 |' in md and '**failed: 2**' in md
    assert '| iae | 10 | 14 | 12 | 10 – 14 |' in md


def test_aggregate_of_no_seed_is_empty():
    assert aggregate_metrics([]) == {}
