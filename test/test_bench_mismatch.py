"""bench/bench_mismatch.py's core on one ch. 6 and one ch. 7 plant, and a target that fails.

Short runs (ch. 7 treads of 50 s) so that the test stays well under 20 s; the figures are
not the bench's, only its table and its checks.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from pathlib import Path

import pytest

from tse_sim.mismatch_set import PlantVariant, ch6_overrides

BENCH = Path(__file__).resolve().parents[1] / 'bench' / 'bench_mismatch.py'


@pytest.fixture(scope='module')
def bench():
    sys.path.insert(0, str(BENCH.parent))
    try:
        spec = importlib.util.spec_from_file_location('bench_mismatch', BENCH)
        mod = importlib.util.module_from_spec(spec)
        sys.modules['bench_mismatch'] = mod      # the workers of --jobs find its cells here
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.modules.pop('bench_mismatch', None)
        sys.path.remove(str(BENCH.parent))


def _args(**kw) -> argparse.Namespace:
    base = dict(seed=0, ch6_plants='gain_x1.3', ch7_plants='hammerstein',
                ch6_controllers='mpc_tuned', ch7_controllers='npi,nmpc_global',
                ch6_scenarios='pm_step', hold=50.0, settle=50.0, page='mismatch')
    return argparse.Namespace(**{**base, **kw})


def test_bench_core_writes_both_tables(bench, tmp_path):
    args = _args()
    out = bench.run_bench(args, {6, 7})
    (row6,) = out['ch6']['rows']
    assert row6[:4] == ['mpc_tuned', 'gain_x1.3', 'pm_step', '0']
    assert float(row6[4]) > 0.0 and float(row6[5]) > 0.0       # IAE T_m, IAE P_m
    assert row6[9] == '0'                                       # violations
    run = out['ch6']['runs'][0]
    assert set(run['targets_met']) == {'P_m_within_5_in_180s', 'zero_violations'}
    assert run['inputs']['N']['setpoint']['samples'] > 1000      # counted on the held N
    rows7 = {r[0]: r for r in out['ch7']['rows']}
    assert set(rows7) == {'npi', 'nmpc_global'}
    for r in rows7.values():
        assert r[1:3] == ['hammerstein', '0']
        assert float(r[3]) > 0.0 and float(r[4]) > 0.0           # IAE, TV(N)
    (verdict,) = out['ch7']['verdicts']
    assert verdict[:2] == ['hammerstein', '0'] and verdict[2] in ('met', 'NOT met')
    assert 'IAE' in verdict[3] and 'TV(N)' in verdict[3]
    (summary,) = out['ch7']['summary']
    assert summary[1] == ('1 of 1' if verdict[2] == 'met' else '0 of 1')
    page = bench.write_page(args, out)
    path = page.write(tmp_path, out)
    text = path.read_text()
    for head in ('IAE T_m °C·s', 'settle/recover P_m s', 'TV(N) rpm', 'worst kick',
                 'targets failed'):
        assert head in text
    assert f'| mpc_tuned | gain_x1.3 | pm_step | 0 | {row6[4]} |' in text
    assert 'plants met on every seed' in text
    json.loads(path.with_suffix('.json').read_text())


def test_hammerstein_staircase_goes_to_the_same_speeds(bench):
    from tse_sim.mismatch_set import variant
    v = variant('hammerstein')
    plant = v.build()
    stair = bench.staircase_for(v, plant, 900.0, 600.0)
    shipped = bench.speed_range_staircase(900.0, 600.0)
    assert [s.start_s for s in stair.steps] == [s.start_s for s in shipped.steps]
    assert stair.steps[0].setpoint_c == pytest.approx(211.0, abs=0.01)    # 140 rpm
    assert stair.steps[5].setpoint_c < 207.0          # about 105 rpm on the Hammerstein map


def test_a_drastically_wrong_gain_fails_the_target(bench):
    wrong = PlantVariant('pm_feed_x0.2', 6, 'g22 gain x0.2', 'thesis_ch6',
                         ch6_overrides(pm_feed_gain=0.2))
    res = bench.run_ch6('mpc_tuned', wrong, 'pm_step')
    assert res['targets_met']['P_m_within_5_in_180s'] is False
    assert res['all_met'] is False


def test_a_seed_that_fails_is_counted_not_averaged(bench, monkeypatch):
    """Seed 1 misses the IAE target (records built to fail it), seed 0 meets it: the plant
    is met on 1 of 2 seeds and seed 1 is named, although the mean would pass."""
    calls = []

    def fake_run_ch7(controller, pv, seed, hold_s, settle_s, extra, global_set):
        calls.append((extra, global_set))
        iae = {'npi': 1000.0, 'nmpc_global': 900.0 if seed == 0 else 1150.0}[controller]
        tv = {'npi': 1500.0, 'nmpc_global': 300.0}[controller]
        return {'iae': iae, 'tv_n': tv, 'worst_dip': 0.0, 'worst_overshoot': 0.0,
                'worst_kick': 0.0, 'violations': 0, 'setpoints_c': [], 'wall_s': 0.0}
    monkeypatch.setattr(bench, 'run_ch7', fake_run_ch7)
    args = _args(seeds=2, global_set=['move_weight=0.2'], no_drift=True)
    out = bench.run_bench(args, {7})
    assert [v[1:3] for v in out['ch7']['verdicts']] == [['0', 'met'], ['1', 'NOT met']]
    assert out['ch7']['summary'] == [['hammerstein', '1 of 2', '1']]
    assert 'over 1.10' in out['ch7']['verdicts'][1][3]
    assert len(out['ch7']['rows']) == 4 and {r[2] for r in out['ch7']['rows']} == {'0', '1'}
    # the variations reach every run and the page names them
    assert calls == [(bench.NO_DRIFT, ('move_weight=0.2',))] * 4
    note = bench.write_page(args, out).note
    assert 'Seeds 0–1' in note and '`move_weight=0.2` (not as shipped)' in note
    assert '--no-drift' in note


def test_static_gain_table_shows_where_the_plant_is_more_sensitive(bench):
    """Between the regime centres eq. 7.3's static gain is a fraction of Table 7.1's local
    gains (the Hammerstein plant's); at 100 rpm (regime 1 alone) they agree."""
    rows = {r[0]: r for r in bench.static_gain_rows()}
    assert float(rows['120'][3]) > 4.0
    assert float(rows['100'][3]) == pytest.approx(1.0, abs=0.05)
    assert all(float(r[2]) > 0.1 for r in rows.values())       # Table 7.1: 0.11-0.14


def test_worker_processes_give_the_same_table(bench):
    """``--jobs 2`` sends each cell (a Hammerstein plant too: its factory is a closure) to a
    worker process; the rows are those of the run in this process, in the same order."""
    one = bench.run_bench(_args(jobs=1), {7})
    two = bench.run_bench(_args(jobs=2), {7})
    assert two['ch7']['rows'] == one['ch7']['rows']
    assert two['ch7']['summary'] == one['ch7']['summary']
