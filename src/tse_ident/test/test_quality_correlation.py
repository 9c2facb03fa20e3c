"""Quality correlation: window statistics, the log-log fit, the ranking and its refusals."""

import json
import math

import numpy as np
import pytest
from scipy import stats
from tse_bringup.lab_result import LabResult

from tse_ident.errors import DataError, RecordTooShortError
from tse_ident.quality_correlation import (DEFAULT_CHANNELS, LogLogFit, OutputCorrelation,
                                           SampleTable, Trace, blend_group, correlate,
                                           loglog_fit, rank_outputs, window_samples)
from tse_ident.quality_figures import FIGURE_NAMES, plot_correlation, write_figures


# ---------------------------------------------------------------------------------------------
# loglog_fit

def test_exact_power_law_is_recovered_with_a_perfect_fit():
    x = np.array([1.2, 1.8, 2.4, 3.2, 4.9])
    fit = loglog_fit(x, 700.0 * x ** -0.8)
    assert fit.slope == pytest.approx(-0.8, abs=1e-12)
    assert math.exp(fit.intercept) == pytest.approx(700.0, rel=1e-12)
    assert fit.r2 == pytest.approx(1.0)
    assert fit.excludes_zero
    np.testing.assert_allclose(fit.predict([2.0]), 700.0 * 2.0 ** -0.8, rtol=1e-12)
    assert fit.x_range == (1.2, 4.9)
    assert fit.dof == 3


def test_fit_matches_scipy_linregress_on_the_logs():
    rng = np.random.default_rng(3)
    x = rng.uniform(1.0, 5.0, 12)
    y = 210.0 * x ** -0.04 * np.exp(0.01 * rng.standard_normal(12))
    fit = loglog_fit(x, y, confidence=0.9)
    ref = stats.linregress(np.log(x), np.log(y))
    assert fit.n == 12
    assert fit.slope == pytest.approx(ref.slope, rel=1e-10)
    assert fit.intercept == pytest.approx(ref.intercept, rel=1e-10)
    assert fit.slope_se == pytest.approx(ref.stderr, rel=1e-10)
    assert fit.intercept_se == pytest.approx(ref.intercept_stderr, rel=1e-10)
    assert fit.r2 == pytest.approx(ref.rvalue ** 2, rel=1e-10)
    assert fit.p_value == pytest.approx(ref.pvalue, rel=1e-8)
    q = stats.t.ppf(0.95, 10)
    assert fit.slope_ci[0] == pytest.approx(ref.slope - q * ref.stderr, rel=1e-10)
    assert fit.slope_ci[1] == pytest.approx(ref.slope + q * ref.stderr, rel=1e-10)
    assert fit.t_value == pytest.approx(ref.slope / ref.stderr, rel=1e-10)
    assert fit.confidence == 0.9


def test_the_95_percent_interval_covers_the_true_slope_95_percent_of_the_time():
    rng = np.random.default_rng(7)
    x = np.array([1.8, 1.9, 2.4, 2.5, 3.2, 3.3, 1.7, 3.1])
    hits = 0
    trials = 600
    for _ in range(trials):
        y = 1000.0 * x ** -0.6 * np.exp(0.05 * rng.standard_normal(x.size))
        lo, hi = loglog_fit(x, y).slope_ci
        hits += lo <= -0.6 <= hi
    # binomial(600, 0.95): sd 0.9 %; a z-interval (n - 2 dof) would cover only ~ 91 %
    assert 0.925 <= hits / trials <= 0.975


def test_constant_output_has_zero_slope_and_no_correlation():
    fit = loglog_fit([1.0, 2.0, 3.0, 4.0], [5.0] * 4)
    assert (fit.slope, fit.r2, fit.p_value, fit.t_value) == (0.0, 0.0, 1.0, 0.0)
    assert not fit.excludes_zero


@pytest.mark.parametrize('x, y, err, match', [
    ([1.0, 2.0], [1.0, 2.0], RecordTooShortError, 'at least 3'),
    ([], [], RecordTooShortError, 'at least 3'),
    ([1.0, 2.0, 3.0], [1.0, 2.0], DataError, 'equal length'),
    ([[1.0, 2.0, 3.0]], [[1.0, 2.0, 3.0]], DataError, 'equal length'),
    ([1.0, 0.0, 3.0], [1.0, 2.0, 3.0], DataError, 'x: 1 value'),
    ([1.0, -2.0, 3.0], [1.0, 2.0, 3.0], DataError, 'positive'),
    ([1.0, 2.0, 3.0], [1.0, 2.0, -3.0], DataError, 'y: 1 value'),
    ([1.0, np.nan, 3.0], [1.0, 2.0, 3.0], DataError, 'positive'),
    ([1.0, 2.0, 3.0], [1.0, np.inf, 3.0], DataError, 'positive'),
    ([2.5, 2.5, 2.5], [1.0, 2.0, 3.0], DataError, 'constant'),
])
def test_bad_fit_inputs_are_refused(x, y, err, match):
    with pytest.raises(err, match=match):
        loglog_fit(x, y)


@pytest.mark.parametrize('confidence', [0.0, 1.0, -0.5, 1.5, math.nan, True, '0.95', None])
def test_bad_confidence_levels_are_refused(confidence):
    with pytest.raises(ValueError, match='confidence'):
        loglog_fit([1.0, 2.0, 3.0], [1.0, 2.0, 3.5], confidence=confidence)


def test_result_dataclasses_validate():
    from tse_ident.quality_correlation import LabSample, WindowStat
    for bad in [(math.nan, 1.0, 5), (1.0, -1.0, 5), (1.0, math.inf, 5), (1.0, 0.1, 0)]:
        with pytest.raises(ValueError, match='window statistics'):
            WindowStat(*bad)
    with pytest.raises(ValueError, match='distinct'):
        SampleTable(('a', 'a'), ())
    with pytest.raises(ValueError, match='distinct'):
        SampleTable((), ())
    stray = LabSample(0, LabResult(0.0, 1.0, 2.0), 0, math.nan, None,
                      {'b': WindowStat(1.0, 0.1, 5)})
    with pytest.raises(ValueError, match=r"\['b'\], which are not among"):
        SampleTable(('a',), (stray,))


def test_loglog_fit_dataclass_validates():
    with pytest.raises(ValueError, match='n >= 3'):
        LogLogFit(2, 0.0, 0.0, 1.0, 0.1, (0.8, 1.2), 10.0, 0.01, 0.9)
    with pytest.raises(ValueError, match='ordered'):
        LogLogFit(5, 0.0, 0.0, 1.0, 0.1, (1.2, 0.8), 10.0, 0.01, 0.9)


# ---------------------------------------------------------------------------------------------
# window statistics

def _trace(name, t, v):
    return Trace(name, np.asarray(t, float), np.asarray(v, float))


def test_window_mean_std_and_count_include_both_window_edges():
    t = np.arange(0.0, 100.0, 0.5)
    v = 1.0 + t                                  # window [10, 20]: 21 samples 11 ... 21
    src = {'a': _trace('a', t, v), 'feeder/blend': _trace('b', t, np.full(t.size, 0.52))}
    tab = window_samples([LabResult(10.0, 20.0, 2.0)], src, channels=['a'])
    s = tab.samples[0]
    assert s.stats['a'].n == 21
    assert s.stats['a'].mean == pytest.approx(16.0)
    assert s.stats['a'].std == pytest.approx(np.std(np.arange(11.0, 21.5, 0.5), ddof=1))
    assert s.blend == pytest.approx(0.52)
    assert s.group == '50 %'
    assert s.source == 0
    assert tab.dropped == ()


def test_short_and_nan_windows_are_dropped_with_their_reason_and_others_kept():
    t = np.arange(0.0, 100.0, 1.0)
    good = np.full(t.size, 5.0)
    holey = good.copy()
    holey[42] = np.nan
    lab = [LabResult(40.0, 45.0, 2.0),       # 6 samples: too few for 'a' at min 10
           LabResult(40.0, 60.0, 2.0)]       # 21 samples; 'b' has a NaN at 42
    src = {'a': _trace('a', t, good), 'b': _trace('b', t, holey)}
    tab = window_samples(lab, src, channels=['a', 'b'], blend_channel=None, min_samples=10)
    reasons = {(d.sample, d.channel): d.reason for d in tab.dropped}
    assert set(reasons) == {(0, 'a'), (0, 'b'), (1, 'b')}
    assert '6 samples' in reasons[0, 'a'] and 'need >= 10' in reasons[0, 'a']
    assert '1 of 21 samples' in reasons[1, 'b'] and 'NaN' in reasons[1, 'b']
    assert set(tab.samples[1].stats) == {'a'}
    assert math.isnan(tab.samples[1].blend) and tab.samples[1].group is None


def test_equal_stamps_are_allowed_and_counted():
    t = [0.0, 1.0, 1.0, 1.0, 2.0, 3.0]
    tab = window_samples([LabResult(1.0, 2.0, 2.0)], {'a': _trace('a', t, [9, 1, 2, 3, 4, 9])},
                         channels=['a'], blend_channel=None, min_samples=2)
    assert tab.samples[0].stats['a'].n == 4
    assert tab.samples[0].stats['a'].mean == pytest.approx(2.5)


def test_a_window_comes_from_its_own_record_else_from_the_only_other_one():
    t1 = np.arange(0.0, 100.0, 1.0)
    t2 = np.arange(100.0, 200.0, 1.0)
    run1 = {'a': _trace('a', t1, np.full(t1.size, 1.0))}
    run2 = {'a': _trace('a', t2, np.full(t2.size, 2.0))}
    t3 = np.arange(0.0, 50.0, 1.0)
    again = {'a': _trace('a', t3, np.full(t3.size, 3.0))}       # a second run from t = 0
    lab = [LabResult(60.0, 80.0, 2.0),    # read with run2 (arrived late): in run1 only
           LabResult(120.0, 140.0, 2.0),  # own record
           LabResult(10.0, 30.0, 2.5),    # own record 'again' spans it, run1 too
           LabResult(10.0, 30.0, 3.0),    # home run2: run1 and again both span it
           LabResult(300.0, 320.0, 3.0)]  # nobody spans it
    tab = window_samples(lab, [run1, run2, again], channels=['a'], home=[1, 1, 2, 1, 0],
                         blend_channel=None)
    means = [s.stats['a'].mean if 'a' in s.stats else None for s in tab.samples]
    assert means == [1.0, 2.0, 3.0, None, None]
    assert [s.source for s in tab.samples] == [0, 1, 2, -1, -1]
    reasons = {d.sample: d.reason for d in tab.dropped}
    assert 'spanned by records [0, 2]' in reasons[3]
    assert 'no record spans' in reasons[4]


@pytest.mark.parametrize('kw, match', [
    (dict(min_samples=1), 'min_samples'),
    (dict(min_samples=2.5), 'min_samples'),
    (dict(min_samples=True), 'min_samples'),
    (dict(blend_step=0.0), 'blend step'),
    (dict(blend_step=-0.1), 'blend step'),
    (dict(blend_step=math.nan), 'blend step'),
    (dict(channels=[]), 'no output channels'),
    (dict(channels=['a', 'a']), 'repeat'),
    (dict(home=[0, 0]), 'home has 2 entries'),
])
def test_bad_window_arguments_are_refused(kw, match):
    src = {'a': _trace('a', [0.0, 1.0], [1.0, 1.0])}
    kw.setdefault('channels', ['a'])
    with pytest.raises(ValueError, match=match):
        window_samples([LabResult(0.0, 1.0, 2.0)], src, **kw)


@pytest.mark.parametrize('t, v, match', [
    ([0.0, 2.0, 1.0], [1, 2, 3], 'back'),
    ([0.0, np.nan, 1.0], [1, 2, 3], 'finite'),
    ([0.0, 1.0], [1, 2, 3], 'equal length'),
])
def test_bad_traces_are_refused(t, v, match):
    with pytest.raises(DataError, match=match):
        Trace('x', t, v)


@pytest.mark.parametrize('blend, step, label', [
    (0.3, 0.05, '30 %'), (0.312, 0.05, '30 %'), (0.688, 0.05, '70 %'),
    (0.5, 0.1, '50 %'), (0.333, 0.01, '33 %'), (math.nan, 0.05, None),
])
def test_blend_groups_round_to_the_step(blend, step, label):
    assert blend_group(blend, step) == label


# ---------------------------------------------------------------------------------------------
# correlate

BLENDS = (0.3,) * 7 + (0.5,) * 7 + (0.7,) * 6
MI_BLEND = {w: math.exp(w * math.log(4.9) + (1 - w) * math.log(1.2)) for w in (0.3, 0.5, 0.7)}


def _synthetic_table(seed=0, slopes=None, sigma=None, n_visc=8):
    """Lab results and traces with known log-log slopes (level per 60 s segment)."""
    rng = np.random.default_rng(seed)
    slopes = slopes or {'p': -0.8, 't': -0.03, 'noise': 0.0}
    sigma = sigma or {'p': 0.01, 't': 0.002, 'noise': 0.05}
    n = len(BLENDS)
    mi = np.array([MI_BLEND[w] for w in BLENDS]) * np.exp(0.04 * rng.standard_normal(n))
    visc = 1270.0 * (mi / MI_BLEND[0.5]) ** -0.5
    t = np.arange(0.0, 60.0 * n, 1.0)
    seg = (t // 60).astype(int)
    src = {'feeder/blend': _trace('blend', t, np.array(BLENDS)[seg])}
    for ch, b in slopes.items():
        level = 100.0 * mi ** b * np.exp(sigma[ch] * rng.standard_normal(n))
        src[ch] = _trace(ch, t, level[seg] * (1 + 0.01 * rng.standard_normal(t.size)))
    lab = [LabResult(60.0 * k + 5, 60.0 * k + 55, float(mi[k]),
                     float(visc[k]) if k < n_visc else math.nan) for k in range(n)]
    return window_samples(lab, src, channels=list(slopes)), mi


def test_known_slopes_are_recovered_and_the_noise_channel_is_no_candidate():
    tab, _ = _synthetic_table()
    res = correlate(tab)
    for ch, b in (('p', -0.8), ('t', -0.03)):
        f = res[ch].mi_fit
        assert f.n == 20
        assert f.slope_ci[0] <= b <= f.slope_ci[1]
        assert res[ch].candidate and res[ch].reasons == ()
        # viscosity: ln eta = const - 0.5 ln MI, so the slope against eta is -2 b
        v = res[ch].viscosity_fit
        assert v.n == 8
        assert v.slope_ci[0] <= -2 * b <= v.slope_ci[1]
    noise = res['noise']
    assert not noise.candidate
    assert any('includes 0' in r for r in noise.reasons)
    assert any('< r2_min = 0.5' in r for r in noise.reasons)
    assert res.ranking == ('p', 't', 'noise')
    assert res.candidates == ('p', 't')
    assert res.recommendation().startswith('recommendation: controlled-variable candidates '
                                           'p, t (')
    assert (res.n_melt_index, res.n_viscosity) == (20, 8)


def test_window_means_that_line_up_below_the_noise_are_no_candidate():
    # a level that follows ln MI (R^2 above r2_min) but moves by less than the 1 %
    # sample noise over the MI range: the thesis's "too noisy" outputs
    tab, mi = _synthetic_table(slopes={'p': -0.8, 'quiet': 0.015},
                               sigma={'p': 0.01, 'quiet': 0.0002})
    res = correlate(tab)
    quiet = res['quiet']
    # a candidate by R^2 and the slope interval alone
    assert quiet.mi_fit.r2 >= 0.5 and quiet.mi_fit.excludes_zero
    assert quiet.change_to_noise < 1.0
    assert not quiet.candidate
    assert any('change/noise' in r and '< snr_min = 1' in r for r in quiet.reasons)
    assert res['p'].candidate and res['p'].change_to_noise > 10.0
    assert res.candidates == ('p',)
    # the ratio is the fitted change over the sampled MI range per within-window sigma
    f = quiet.mi_fit
    lo, hi = f.predict(np.array([mi.min(), mi.max()]))
    assert quiet.change_to_noise == pytest.approx(abs(hi - lo) / 1.0, rel=0.1)
    off = correlate(tab, snr_min=0.0)
    assert off['quiet'].candidate and off.candidates[0] == 'p'
    assert correlate(tab, snr_min=0.5 * quiet.change_to_noise)['quiet'].candidate
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match='snr_min'):
            correlate(tab, snr_min=bad)


def test_r2_min_decides_between_candidates():
    tab, _ = _synthetic_table()
    r2 = correlate(tab)['t'].mi_fit.r2
    res = correlate(tab, r2_min=min(1.0, r2 + 1e-6))
    assert res.candidates == ('p',)
    assert f'R^2 = {r2:.3f} < r2_min' in res['t'].reasons[0]
    assert correlate(tab, r2_min=1.0).candidates == ()
    assert 'no output qualifies' in correlate(tab, r2_min=1.0).recommendation()


def test_within_window_variability_per_blend_group():
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 300.0, 0.5)
    seg = (t // 100).astype(int)
    blend = np.array([0.3, 0.5, 0.7])[seg]
    cv = np.array([0.01, 0.03, 0.06])[seg]       # noise grows with HDPE1 (sec. 4.6.1)
    y = 1000.0 * (1.0 + cv * rng.standard_normal(t.size))
    lab = [LabResult(100.0 * k + 10 + 40 * j, 100.0 * k + 40 + 40 * j, 1.0 + k + 0.1 * j)
           for k in range(3) for j in range(2)]
    tab = window_samples(lab, {'y': _trace('y', t, y), 'feeder/blend':
                               _trace('b', t, blend)}, channels=['y'])
    var = correlate(tab)['y'].variability
    assert [g.group for g in var] == ['30 %', '50 %', '70 %']
    assert [g.n_windows for g in var] == [2, 2, 2]
    np.testing.assert_allclose([g.within_cv for g in var], [0.01, 0.03, 0.06], rtol=0.25)
    assert var[0].within_std < var[1].within_std < var[2].within_std
    assert all(g.mean == pytest.approx(1000.0, rel=0.01) for g in var)


def test_an_output_that_cannot_be_fitted_is_reported_not_fatal():
    tab, _ = _synthetic_table(slopes={'p': -0.8, 'zero': 0.0}, sigma={'p': 0.01, 'zero': 0.0},
                              n_visc=2)
    # 'zero' is a gauge reading around 0 psi: no logarithm
    samples = tuple(
        type(s)(s.index, s.result, s.source, s.blend, s.group,
                {**s.stats, 'zero': type(s.stats['zero'])(-1.0, 0.1, 50)})
        for s in tab.samples)
    res = correlate(SampleTable(tab.channels, samples))
    z = res['zero']
    assert z.mi_fit is None and 'positive' in z.mi_error
    assert not z.candidate and z.reasons[0].startswith('not fitted: ')
    assert res.candidates == ('p',)
    assert res.ranking == ('p', 'zero')
    assert res['p'].viscosity_fit is None and 'at least 3' in res['p'].viscosity_error


def test_refusals_of_the_whole_analysis():
    tab, _ = _synthetic_table()
    few = SampleTable(tab.channels, tab.samples[:2])
    with pytest.raises(RecordTooShortError, match='2 lab result'):
        correlate(few)
    same = tuple(type(s)(s.index, LabResult(0.0, 1.0, 2.0), s.source, s.blend, s.group,
                         s.stats) for s in tab.samples)
    with pytest.raises(DataError, match='constant regressor'):
        correlate(SampleTable(tab.channels, same))
    empty = tuple(type(s)(s.index, s.result, -1, s.blend, s.group, {}) for s in tab.samples)
    with pytest.raises(DataError, match='same clock'):
        correlate(SampleTable(tab.channels, empty))


@pytest.mark.parametrize('kw', [dict(r2_min=-0.1), dict(r2_min=1.1), dict(r2_min=math.nan),
                                dict(r2_min=True), dict(r2_min='0.5'), dict(confidence=1.0),
                                dict(confidence=0.0)])
def test_bad_criteria_are_refused(kw):
    tab, _ = _synthetic_table()
    with pytest.raises(ValueError, match='r2_min|confidence'):
        correlate(tab, **kw)


def _oc(ch, r2, t, candidate=True, n=10):
    fit = LogLogFit(n, 0.0, 0.1, -1.0, 1.0 / abs(t), (-1.5, -0.5), t, 0.01, r2)
    return OutputCorrelation(ch, fit, None, None, 'none', (), candidate,
                             () if candidate else ('R^2 low',))


def test_ranking_by_r2_ties_by_abs_t_candidates_first():
    outs = [_oc('low', 0.6, -4.0), _oc('tie_small_t', 0.9, 5.0), _oc('tie_big_t', 0.9, -8.0),
            _oc('not_cand', 0.95, -20.0, candidate=False),
            OutputCorrelation('unfit', None, 'n=2', None, 'none', (), False, ('not fitted',))]
    assert rank_outputs(outs) == ('tie_big_t', 'tie_small_t', 'low', 'not_cand', 'unfit')


def test_output_correlation_validates_its_verdict():
    with pytest.raises(ValueError, match='exactly one'):
        OutputCorrelation('x', None, None, None, None, (), False, ('r',))
    with pytest.raises(ValueError, match='reasons'):
        _oc('x', 0.9, 5.0, candidate=False).__class__('x', None, 'e', None, None, (), False)
    with pytest.raises(ValueError, match='candidate has no reasons'):
        OutputCorrelation('x', None, 'e', None, None, (), True, ('r',))


def test_json_and_markdown_of_the_result():
    tab, _ = _synthetic_table()
    res = correlate(tab)
    d = json.loads(json.dumps(res.to_dict(), allow_nan=False))
    assert d['ranking'] == ['p', 't', 'noise'] and d['candidates'] == ['p', 't']
    assert d['criteria']['r2_min'] == 0.5 and d['criteria']['confidence'] == 0.95
    assert d['groups'] == ['30 %', '50 %', '70 %']
    assert len(d['samples']) == 20 and d['samples'][19]['viscosity_pa_s'] is None
    out = {o['channel']: o for o in d['outputs']}
    assert out['noise']['candidate'] is False and out['noise']['reasons']
    assert out['p']['melt_index_fit']['slope'] == pytest.approx(res['p'].mi_fit.slope)
    md = res.to_markdown()
    assert '| output | n | slope [95 % CI] | R^2 | p | change/noise | candidate |' in md
    rows = [ln for ln in md.splitlines() if ln.startswith('| p |')]
    assert rows[0].endswith('| yes |')
    assert any(ln.startswith('| noise | 20 |') and '| no: ' in ln for ln in md.splitlines())


def test_default_channels_are_the_six_outputs_of_fig_4_3():
    assert DEFAULT_CHANNELS == ('die/melt_pressure', 'die/melt_temperature',
                                'zone_a/melt_temperature', 'zone_a/melt_pressure',
                                'zone_b/melt_pressure', 'drive/torque')


# ---------------------------------------------------------------------------------------------
# figures

def test_figures_are_written_as_png(tmp_path):
    tab, _ = _synthetic_table(n_visc=0)
    res = correlate(tab)
    paths = write_figures(res, tmp_path / 'fig')
    assert {p.name for p in paths.values()} == set(FIGURE_NAMES.values())
    for p in paths.values():
        assert p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n' and p.stat().st_size > 10_000
    with pytest.raises(ValueError, match='against'):
        plot_correlation(res, tmp_path / 'x.png', against='torque')
