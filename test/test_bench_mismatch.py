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
        spec.loader.exec_module(mod)
        yield mod
    finally:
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
    assert row6[:3] == ['mpc_tuned', 'gain_x1.3', 'pm_step']
    assert float(row6[3]) > 0.0 and float(row6[4]) > 0.0       # IAE T_m, IAE P_m
    assert row6[8] == '0'                                       # violations
    run = out['ch6']['runs'][0]
    assert set(run['targets_met']) == {'P_m_within_5_in_180s', 'zero_violations'}
    assert run['inputs']['N']['setpoint']['samples'] > 1000      # counted on the held N
    rows7 = {r[0]: r for r in out['ch7']['rows']}
    assert set(rows7) == {'npi', 'nmpc_global'}
    for r in rows7.values():
        assert r[1] == 'hammerstein'
        assert float(r[2]) > 0.0 and float(r[3]) > 0.0           # IAE, TV(N)
    (verdict,) = out['ch7']['verdicts']
    assert verdict[0] == 'hammerstein' and verdict[1] in ('met', 'NOT met')
    assert 'IAE' in verdict[2] and 'TV(N)' in verdict[2]
    page = bench.write_page(args, out)
    path = page.write(tmp_path, out)
    text = path.read_text()
    for head in ('IAE T_m °C·s', 'settle/recover P_m s', 'TV(N) rpm', 'worst kick',
                 'targets failed'):
        assert head in text
    assert f'| mpc_tuned | gain_x1.3 | pm_step | {row6[3]} |' in text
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
