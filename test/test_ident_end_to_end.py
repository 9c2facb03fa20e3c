"""Identification end to end: excitation scenarios on the node graph, fits, 2x2 model file, MPC.

The pure parts (model choice, bag reading, the combiner) are tested on records simulated from
the thesis's transfer functions (eq. 6.5-6.8); ``test_short_excitation_runs_give_a_model_the_
mpc_accepts`` runs a short version of the whole chain on the full node graph (simulator,
excitation node, recorder; accelerated) and checks the identified gains and that the MPC
builds on the combined model file. The long version with the closed-loop IAE comparison is
``bench/bench_ident_end_to_end.py``.
"""
from __future__ import annotations

import dataclasses
import json
import math
import re

import control
import numpy as np
import pytest
from scipy.signal import lfilter

from tse_ident.end_to_end import (CombineError, check_mpc_model, combine_fits, combine_runs)
from tse_ident.errors import DataError
from tse_ident.excitation_design import rbs
from tse_ident.pem import PolyModel
from tse_ident.records import IdData, write_bag
from tse_ident.excitation_report import (RECIPES, TOPICS, ExperimentRecord, SelectionRule,
                                       admissibility, fit_channel, load_experiment, load_fits)
from tse_mpc.model_file import load_model_file

DT = 0.1
G11, G12, G22 = (RECIPES[k].thesis_tf for k in ('tm_speed', 'tm_feed', 'pm_feed'))
DELAY = {'tm_feed': 56.0, 'pm_feed': 24.0}


def _channel(tf, u, delay_s: float = 0.0) -> np.ndarray:
    """Response of the continuous ``tf`` (ZOH at 0.1 s, dead time) to ``u`` from rest."""
    d = control.c2d(control.tf(*tf), DT, 'zoh')
    num, den = np.ravel(d.num[0][0]), np.ravel(d.den[0][0])
    k = int(round(delay_s / DT))
    shifted = np.concatenate([np.zeros(k), u[:u.size - k]])
    return lfilter(num, den, shifted)


def _record(kind: str, n_values: int, hold_s: float, *, seed: int = 1, pre_s: float = 60.0,
            band=(0.0, 0.3), delays: dict[str, float] | None = None) -> ExperimentRecord:
    """A synthetic experiment: RBS on one input, the other at nominal, white sensor noise.

    ``delays``: dead times (s) of ``tm_feed`` / ``pm_feed`` other than the thesis's.
    """
    delay = {**DELAY, **(delays or {})}
    rng = np.random.default_rng(seed)
    levels = (120.0, 160.0) if kind == 'speed' else (4.0, 8.0)
    seq = rbs(n_values, band, levels, hold_s, rng=rng)
    x = np.concatenate([np.full(int(pre_s / DT), 140.0 if kind == 'speed' else 6.0),
                        seq.sample(DT)])
    n = x.size
    speed = x if kind == 'speed' else np.full(n, 140.0)
    feed = x if kind == 'feed' else np.full(n, 6.0)
    tm = (211.0 + _channel(G11, speed ** 1.8 - 140.0 ** 1.8)
          + _channel(G12, feed - 6.0, delay['tm_feed']) + 0.02 * rng.standard_normal(n))
    pm = 350.0 + _channel(G22, feed - 6.0, delay['pm_feed']) + 3.0 * rng.standard_normal(n)
    k0 = int(pre_s / DT)
    signals = {TOPICS['screw_speed']: speed, TOPICS['feed_rate']: feed,
               TOPICS['melt_temperature']: tm, TOPICS['melt_pressure']: pm}
    data = IdData(DT, {k: v[k0:] for k, v in signals.items()}, t0=pre_s)
    nominal = {name: float(np.mean(signals[t][:k0])) for name, t in TOPICS.items()}
    meta = {'state': 'done', 't_start_s': pre_s,
            'channels': [{'topic': f'{kind}/command', 'sequence': seq.to_dict()}]}
    return ExperimentRecord(data, nominal, meta, f'synthetic_{kind}')


@pytest.fixture(scope='module')
def speed_record():
    return _record('speed', 30, 60.0)


@pytest.fixture(scope='module')
def feed_record():
    return _record('feed', 40, 60.0)


def _poly(A, B, ts=1.0) -> PolyModel:
    return PolyModel.from_polynomials('oe', ts, B=B, F=A)


@pytest.mark.parametrize('A, ts, match', [
    ([1.0, -0.5], 1.0, r'time constant 1.44 s < 4 s'),          # -1/ln(0.5) = 1.4427 s
    ([1.0, 0.3], 1.0, r'pole -0.3 on the non-positive real axis'),
    ([1.0, -1.01], 1.0, r'unstable pole'),
])
def test_admissibility_names_the_reason(A, ts, match):
    reason = admissibility(_poly(A, [0.0, 1.0], ts))
    assert reason is not None and re.search(match, reason), reason


def test_admissibility_accepts_slow_poles_and_checks_resampling():
    assert admissibility(_poly([1.0, -0.9], [0.0, 1.0])) is None           # tau = 9.5 s
    # at 2 s (not the MPC's 1 s) B longer than the denominator has no ZOH equivalent
    reason = admissibility(_poly([1.0, -0.9], [0.0, 1.0, 0.5], ts=2.0))
    assert reason is not None and 'resampling to 1 s' in reason
    assert admissibility(_poly([1.0, -0.9], [0.0, 1.0, 0.5], ts=2.0),
                         SelectionRule(mpc_ts=2.0)) is None


def test_selection_rule_rejects_bad_values():
    with pytest.raises(ValueError, match='mpc_ts'):
        SelectionRule(mpc_ts=0.0)
    with pytest.raises(ValueError, match='min_time_constant_s'):
        SelectionRule(min_time_constant_s=float('nan'))


def test_speed_channel_recovers_the_thesis_gain(speed_record):
    fit = fit_channel(speed_record, RECIPES['tm_speed'])
    s = fit.summary()
    assert fit.admissible
    # the record is made of eq. 6.5 exactly: the DC gain comes back within 3 %
    np.testing.assert_allclose(fit.gain, 4.367e-6 / 0.003288, rtol=0.03)
    assert s['fit_validation_percent'] > 85.0          # thesis eq. 4.13: 89 %
    assert fit.candidates[0]['candidate'] == 'armax(2,2,2,1)@1s'       # the thesis's first
    assert sum(r['selected'] for r in fit.candidates) == 1
    assert fit.model.metadata['recipe'] == 'tm_speed'
    np.testing.assert_allclose(fit.input_nominal, 140.0)


@pytest.mark.parametrize('key, gain, rtol', [
    ('pm_feed', 0.6405 / 0.01437, 0.03),
    ('tm_feed', 9.7e-4 / 0.002571, 0.10),       # tau 99 s: 40 min hold only ~24 time constants
])
def test_feed_channels_recover_gain_and_dead_time(feed_record, key, gain, rtol):
    fit = fit_channel(feed_record, RECIPES[key])
    assert fit.admissible
    np.testing.assert_allclose(fit.gain, gain, rtol=rtol)
    # the model's delay is the physical dead time plus the ZOH sample (THESIS.md sec. 3)
    np.testing.assert_allclose((fit.model.nk - 1) * fit.model.ts, DELAY[key], atol=2.0)


@pytest.mark.parametrize('key', ['pm_feed', 'tm_feed'])
def test_the_delay_search_finds_the_dead_time_and_is_reported_either_way(feed_record, key):
    physics = fit_channel(feed_record, RECIPES[key])
    d = physics.summary()['delay_search']
    assert d['used'] is False and d['dead_time_physics_s'] == DELAY[key]
    # ARX(2,2,nk) on the filtered, detrended record: within 4 s of the true dead time
    assert abs(d['dead_time_found_s'] - DELAY[key]) <= 4.0, d
    searched = fit_channel(feed_record, RECIPES[key], delays='search')
    s = searched.summary()
    assert s['delay_search']['used'] is True
    assert searched.dead_time_s == pytest.approx(d['dead_time_found_s'], abs=searched.model.ts)
    for row in searched.candidates:        # every candidate at the found delay, at its ts
        nk, ts = re.fullmatch(r'armax\(\d+,\d+,\d+,(\d+)\)@([\d.]+)s', row['candidate']).groups()
        assert (int(nk) - 1) * float(ts) == pytest.approx(d['dead_time_found_s'],
                                                          abs=float(ts) / 2), row


def test_searched_delays_follow_a_plant_whose_dead_time_is_not_the_thesis(tmp_path):
    """P_m/F with 40 s of dead time, not 24 s: the physics candidates keep 24 s and fit
    worse; the searched ones find about 40 s and fit as well as on the thesis's plant."""
    record = _record('feed', 40, 60.0, delays={'pm_feed': 40.0})
    physics = fit_channel(record, RECIPES['pm_feed'])
    searched = fit_channel(record, RECIPES['pm_feed'], delays='search')
    assert physics.dead_time_s == 24.0
    assert abs(searched.dead_time_s - 40.0) <= 4.0, searched.summary()['delay_search']
    assert searched.fit_validation_percent > physics.fit_validation_percent + 5.0, (
        searched.fit_validation_percent, physics.fit_validation_percent)
    assert searched.fit_validation_percent > 85.0
    with pytest.raises(ValueError, match='delays must be one of'):
        fit_channel(record, RECIPES['pm_feed'], delays='guess')


def test_fit_channel_refuses_bad_estimation_fraction(speed_record):
    with pytest.raises(ValueError, match='estimation_fraction'):
        fit_channel(speed_record, RECIPES['tm_speed'], estimation_fraction=1.0)


@pytest.fixture(scope='module')
def fits(speed_record, feed_record):
    return {k: fit_channel(speed_record if k == 'tm_speed' else feed_record, RECIPES[k])
            for k in ('tm_speed', 'tm_feed', 'pm_feed')}


def test_combined_model_is_the_thesis_2x2_and_the_mpc_accepts_it(fits):
    spec = combine_fits(fits)
    assert spec.input_names == ('screw_speed', 'feed_rate')
    assert spec.output_names == ('melt_temperature', 'melt_pressure')
    assert {c.label for c in spec.channels} == {'melt_temperature<-screw_speed',
                                                 'melt_temperature<-feed_rate',
                                                 'melt_pressure<-feed_rate'}
    assert spec.inputs[0].transform.kind == 'power' and spec.inputs[0].transform.exponent == 1.8
    # T_m's nominal is measured by both runs: the model takes their mean
    expected = (fits['tm_speed'].output_nominal + fits['tm_feed'].output_nominal) / 2
    np.testing.assert_allclose(spec.outputs[0].nominal, expected)
    check_mpc_model(spec)


def test_combine_names_what_is_missing_or_refused(fits):
    with pytest.raises(CombineError, match=r"\['tm_feed'\] missing"):
        combine_fits({k: v for k, v in fits.items() if k != 'tm_feed'})
    bad = dict(fits, pm_feed=dataclasses.replace(fits['pm_feed'], admissible=False))
    with pytest.raises(CombineError, match=r"\['pm_feed'\] are not admissible"):
        combine_fits(bad)


def test_a_fast_pole_behind_a_long_dead_time_builds_but_is_not_admissible(fits):
    # a 1.46 s mode on the 24 s dead-time chain: the realisation is minimal and the MPC
    # builds on it, but the selection rule keeps such candidates out (a mode that fast is not
    # resolved at the controller's 1 s sample time)
    from tse_ident.excitation_report import admissibility
    fast = fits['pm_feed'].model.replace(A=np.array([1.0, -1.4, 0.4512]),
                                         A_std=np.zeros(3), ts=1.0)
    spec = combine_fits(dict(fits, pm_feed=dataclasses.replace(fits['pm_feed'], model=fast)))
    check_mpc_model(spec)
    assert 'time constant 1.46 s < 4 s' in admissibility(fast)


def _bag(tmp_path, meta_state='done', gap=True):
    rec = _record('speed', 12, 40.0, pre_s=60.0)
    t = np.arange(1, int(600 / DT)) * DT
    rng = np.random.default_rng(0)
    channels = {}
    for name, topic in TOPICS.items():
        v = 100.0 + rng.standard_normal(t.size)
        tt = t.copy()
        if gap and name == 'melt_pressure':
            keep = (tt < 300.0) | (tt > 303.0)          # 3 s lost by the recorder
            tt, v = tt[keep], v[keep]
        # the recorder's held sample carries the first sample's stamp
        channels[f'/tse/{topic}'] = (np.concatenate([[tt[0]], tt]),
                                     np.concatenate([[-1.0], v]))
    meta = dict(rec.metadata, state=meta_state, t_start_s=120.0)
    strings = {'/tse/excitation/metadata': [(0.1, json.dumps(dict(meta, t_start_s=None,
                                                                  state='idle'))),
                                            (590.0, json.dumps(meta))]}
    return write_bag(tmp_path / 'bag', channels, strings=strings)


def test_identify_record_writes_fits_reports_model_file_and_figure(tmp_path, feed_record):
    from tse_ident.excitation_report import identify_record

    fits_, metrics, figures = identify_record(feed_record, ['pm_feed'], tmp_path / 'ident',
                                              name='rbs_feed')
    assert (tmp_path / 'ident' / 'pm_feed' / 'report.md').is_file()
    assert figures == [tmp_path / 'rbs_feed_ident.png'] and figures[0].is_file()
    spec = load_model_file(metrics['model_file'])
    assert [c.label for c in spec.channels] == ['melt_pressure<-feed_rate']
    back = load_fits(tmp_path / 'ident')['pm_feed']
    np.testing.assert_allclose(back.gain, fits_['pm_feed'].gain)
    np.testing.assert_allclose(back.fit_validation_percent,
                               metrics['channels']['pm_feed']['fit_validation_percent'],
                               atol=0.01)


def test_restamp_bursts_spreads_a_burst_over_its_gap_and_drops_the_held_sample():
    from tse_ident.records import restamp_bursts

    t = np.array([0.1, 0.1, 0.2, 0.3, 0.4, 0.4, 0.4, 0.7, 0.8])
    t_new, keep = restamp_bursts(t, 0.1)
    np.testing.assert_allclose(t_new, [0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8])
    np.testing.assert_array_equal(keep, [False] + [True] * 8)
    t_new, keep = restamp_bursts(np.array([1.0, 1.0, 1.0, 1.1]), 0.1)   # no room: last kept
    np.testing.assert_allclose(t_new, [1.0, 1.1])
    np.testing.assert_array_equal(keep, [False, False, True, True])


def test_load_experiment_cuts_the_window_and_bridges_short_gaps(tmp_path):
    rec = load_experiment(_bag(tmp_path))
    np.testing.assert_allclose(rec.data.t0, 120.0)
    np.testing.assert_allclose(rec.data.ts, DT)
    gaps = rec.gaps['die/melt_pressure']
    assert gaps['count'] == 1 and 3.0 <= gaps['longest_s'] <= 3.2
    assert rec.gaps['die/melt_temperature']['count'] == 0
    assert np.all(np.isfinite(rec.data['die/melt_pressure']))
    # nominal: mean of the 50 s before the start; the duplicate-stamp sample is not kept
    assert 99.0 < rec.nominal['melt_pressure'] < 101.0


def test_load_experiment_refuses_an_aborted_or_unstarted_run(tmp_path):
    with pytest.raises(DataError, match='aborted'):
        load_experiment(_bag(tmp_path / 'a', meta_state='aborted'))
    plain = write_bag(tmp_path / 'plain', {'/tse/die/melt_pressure': ([0.1, 0.2], [1.0, 2.0])})
    with pytest.raises(DataError, match='excitation/metadata'):
        load_experiment(plain)


@pytest.mark.slow
def test_short_excitation_runs_give_a_model_the_mpc_accepts(tmp_path, domain_id):
    """Two short RBS runs on the node graph at x50 -> fits -> 2x2 file -> MPC builds.

    x50, not x100: on the shared 2-core machine the graph no longer keeps x100 without losing
    samples, and the lost samples bias the fit (T_m/N gain +32 %, on main as well).
    """
    from tse_bringup.scenario import Scenario
    from tse_bringup.scenario_runner import run_scenario

    design = {'design.n_values': 14, 'design.hold_s': 40.0, 'design.band': [0.0, 0.4],
              'start_delay_s': 20.0}
    runs = {}
    for name in ('rbs_speed', 'rbs_feed'):
        kind = name.split('_')[1]
        # the shipped scenario, shorter, faster, with the quick report (no Markdown pages)
        sc = dataclasses.replace(Scenario.load(name), real_time_factor=50.0,
                                 duration_s=20.0 + 14 * 40.0 + 40.0,
                                 report=f'tse_ident.excitation_report:{kind}_excitation_fits')
        runs[name] = run_scenario(sc, tmp_path / name, domain_id=domain_id, progress=False,
                                  extra_overrides={'excitation': design})
    speed = runs['rbs_speed'].metrics
    assert speed['excitation']['state'] == 'done'
    # the excitation node designed the RBS from its parameters (scenario seed 2)
    played = load_experiment(tmp_path / 'rbs_speed' / 'bag').metadata['channels'][0]
    expected = rbs(14, (0.0, 0.4), (120.0, 160.0), 40.0, rng=np.random.default_rng(2))
    assert played['topic'] == 'drive/screw_speed/command'
    np.testing.assert_array_equal(played['sequence']['values'], expected.values)
    assert (tmp_path / 'rbs_speed' / 'rbs_speed_ident.png').is_file()
    assert (tmp_path / 'rbs_feed' / 'ident' / 'model_rbs_feed.yaml').is_file()
    got = {**load_fits(tmp_path / 'rbs_speed' / 'ident'),
           **load_fits(tmp_path / 'rbs_feed' / 'ident')}
    assert set(got) == {'tm_speed', 'pm_speed', 'pm_feed', 'tm_feed'}
    # 10 min of data per input: the gains of the fast channels come back within 15 %
    for key in ('tm_speed', 'pm_feed'):
        assert math.isclose(got[key].gain, got[key].recipe.thesis_gain, rel_tol=0.15), \
            (key, got[key].summary())
    assert got['tm_feed'].gain > 0.0
    spec, path = combine_runs([tmp_path / 'rbs_speed', tmp_path / 'rbs_feed'],
                              tmp_path / 'identified.yaml')
    loaded = load_model_file(path)
    assert loaded.input_names == ('screw_speed', 'feed_rate')
    check_mpc_model(loaded)
    # the same bags identified again at the searched dead times: found, used, and accepted
    from tse_ident.end_to_end import delay_table, refit_with_searched_delays
    searched = {**refit_with_searched_delays(tmp_path / 'rbs_speed'),
                **refit_with_searched_delays(tmp_path / 'rbs_feed')}
    table = delay_table(got, searched, 'search')
    print('dead times (thesis, found, model):',
          {k: (d['thesis_s'], d['found_s'], d['model_s']) for k, d in table.items()})
    for key, d in table.items():
        assert d['model_s'] == pytest.approx(d['found_s'], abs=searched[key].model.ts), d
        assert d['thesis_s'] == got[key].dead_time_s
    # 10 min of RBS: P_m/F's 24 s dead time is found within 6 s
    assert abs(table['pm_feed']['found_s'] - 24.0) <= 6.0, table['pm_feed']
    # delays on both channels of T_m can make the assembled realisation non-minimal: then the
    # MPC (node parameter realisation) must reduce it, as tse ident e2e --delays search does
    runs_ = [tmp_path / 'rbs_speed', tmp_path / 'rbs_feed']
    try:
        combine_runs(runs_, tmp_path / 'identified_searched.yaml', fits_dir='ident_delay_search')
    except CombineError as exc:
        assert 'not minimal' in str(exc), exc
        _, path2 = combine_runs(runs_, tmp_path / 'identified_searched.yaml',
                                fits_dir='ident_delay_search', realisation='reduce')
        check_mpc_model(load_model_file(path2), 'reduce')


def _rows(values, cv):
    other = 'P_m' if cv == 'T_m' else 'T_m'
    return [{'seed': i, 'iae': {cv: v, other: 2.0 * v}, 'total_wall_s': 1.0}
            for i, v in enumerate(values)]


def test_comparison_is_the_ratio_of_mean_iae_of_the_stepped_variable():
    from tse_ident.end_to_end import _comparison, format_table

    cl = {'tm_step': {'thesis': _rows([100.0, 120.0], 'T_m'),
                      'identified': _rows([110.0, 130.0], 'T_m')},
          'pm_step': {'thesis': _rows([3000.0], 'P_m'), 'identified': _rows([3700.0], 'P_m')}}
    comp = _comparison(cl)
    np.testing.assert_allclose(comp['tm_step']['ratio'], 120.0 / 110.0)
    np.testing.assert_allclose(comp['tm_step']['iae_P_m_identified'], 240.0)
    assert comp['tm_step']['target_met'] and not comp['pm_step']['target_met']   # 1.233 > 1.2
    table = format_table({'closed_loop': cl, 'comparison': comp})
    assert 'NOT met' in table and '1.091' in table


def test_an_invalid_or_unfinished_run_is_counted_and_meets_no_target():
    from tse_ident.end_to_end import _comparison, format_table

    bad = _rows([100.0, 90.0], 'T_m')
    bad[1]['valid'] = False                       # a starved run: not averaged in
    comp = _comparison({'tm_step': {'thesis': _rows([100.0, 100.0], 'T_m'),
                                    'identified': bad}})['tm_step']
    assert comp['invalid_runs'] == 1 and comp['iae_identified'] == 100.0
    assert not comp['target_met']                 # ratio 1.0, but one run is invalid
    table = format_table({'comparison': {'tm_step': comp}})
    assert '1 INVALID run(s)' in table
    never = _rows([100.0, math.nan], 'T_m')       # a run without a number is not left out
    comp = _comparison({'tm_step': {'thesis': _rows([100.0, 100.0], 'T_m'),
                                    'identified': never}})['tm_step']
    assert math.isnan(comp['iae_identified']) and not comp['target_met']


def test_the_dead_time_table_is_printed_with_the_model_files_choice(feed_record):
    from tse_ident.end_to_end import delay_table, format_table

    physics = {'pm_feed': fit_channel(feed_record, RECIPES['pm_feed'])}
    searched = {'pm_feed': fit_channel(feed_record, RECIPES['pm_feed'], delays='search')}
    table = delay_table(physics, searched, 'search')['pm_feed']
    assert table['thesis_s'] == 24.0 and table['model_s'] == searched['pm_feed'].dead_time_s
    text = format_table({'delays': {'pm_feed': table}})
    assert 'takes the searched ones' in text
    row = next(r for r in text.splitlines() if r.startswith('pm_feed'))
    assert row.split()[1:3] == ['24', f'{table["found_s"]:.0f}'], row


@pytest.mark.parametrize('kwargs, match', [
    ({'excitation_rtf': 500.0}, 'excitation_rtf'),
    ({'closed_loop': ('regulation',)}, 'unknown scenario'),
    ({'seeds': ()}, 'seeds'),
    ({'closed_loop_attempts': 0}, 'closed_loop_attempts'),
])
def test_end_to_end_settings_refuse_bad_values(tmp_path, kwargs, match):
    from tse_ident.end_to_end import EndToEndSettings

    with pytest.raises(ValueError, match=match):
        EndToEndSettings(out_dir=tmp_path, **kwargs)
