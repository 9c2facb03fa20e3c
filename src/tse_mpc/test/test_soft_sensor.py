"""Soft sensor core: file schema, residuals against the process model, estimate, lab bias
aligned to the sample window, rejections, holds and flags."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from tse_bringup.lab_result import LabResult
from tse_mpc.lti_model import discretise
from tse_mpc.model_file import load_model_file, model_from_dict, model_to_dict
from tse_mpc.soft_sensor import (bin_record, compute_residuals, DEFAULT_SOFT_SENSOR_FILE,
                                 load_process_model, load_soft_sensor_file, Regression,
                                 ResidualTracker, save_soft_sensor_file, SoftSensor,
                                 soft_sensor_from_dict, soft_sensor_to_dict,
                                 SoftSensorFileError, SoftSensorModel, SoftSensorSettings,
                                 TickAverager, window_mask)

K_ETA = 0.545                      # eta ~ MI^-0.545 (assumed material law of the tests)
A_T = -1.0 / (8.0 * K_ETA)         # T_m += 8 ln(eta/eta_ref)  =>  ln MI = c0 - r_T / (8 k)
C0 = math.log(4.9)
NOMINAL = [211.0, 350.0, 140.0, 6.0]


@pytest.fixture(scope='module')
def spec():
    return load_model_file('thesis_ch6')


def _regression(coeffs, sigma=0.03, cov_diag=(1e-4, 1e-3, 1e-7)):
    return Regression(coefficients=tuple(coeffs), covariance=tuple(
        tuple(cov_diag[i] if i == j else 0.0 for j in range(3)) for i in range(3)),
        residual_sigma=sigma, r_squared=0.99, samples=24)


def _model(coeffs=(C0, A_T, 0.0), visc=(math.log(917.0), 0.125, 0.0), kappa=-K_ETA,
           name='thesis_ch6', ts=1.0):
    return SoftSensorModel(
        name='test_sensor', ts=ts, process_model_name=name, process_model_file=name,
        melt_index=_regression(coeffs),
        viscosity=None if visc is None else _regression(visc, sigma=0.02),
        viscosity_per_ln_melt_index=kappa,
        provenance={'record': 'test', 'samples': 24, 'r_squared': 0.99,
                    'date': '2026-01-01T00:00:00Z'})


def _sensor(spec, model=None, **settings):
    base = dict(warmup_s=0.0, residual_filter_tau_s=0.0)
    base.update(settings)
    return SoftSensor(model or _model(), spec, SoftSensorSettings(**base))


def _process_run(spec, n, f):
    """T_m, P_m (engineering units) of the process model itself, from rest under u[0]."""
    m = discretise(spec, 1.0, minimal='none')
    u = spec.inputs_to_model(np.column_stack([n, f]))
    return m.simulate(u, m.steady_state(u[0])) + spec.output_nominal()


def _steps(n_ticks, seed=3):
    rng = np.random.default_rng(seed)
    n, f = np.full(n_ticks, 140.0), np.full(n_ticks, 6.0)
    for k in range(50, n_ticks, 150):
        n[k:] = rng.uniform(120.0, 160.0)
        f[k:] = rng.uniform(4.5, 7.5)
    return n, f


def _run(sensor, values_fn, ticks, t0=0.0):
    return [sensor.step(t0 + k, values_fn(k)) for k in range(ticks)]


# -- the file ------------------------------------------------------------------------------
def test_file_round_trip_and_the_shipped_fit(spec, tmp_path):
    model = _model()
    path = save_soft_sensor_file(model, tmp_path / 'ss.yaml', header='a header\nline two')
    text = path.read_text()
    assert text.startswith('# a header\n# line two\nschema: tse-soft-sensor/1\n')
    assert load_soft_sensor_file(path) == model
    shipped = load_soft_sensor_file(DEFAULT_SOFT_SENSOR_FILE)
    assert shipped.process_model_name == 'thesis_ch6' and shipped.ts == 1.0
    assert load_process_model(shipped).name == 'thesis_ch6'
    # fitted on a simulated training day (bench/bench_soft_sensor.py), not written by hand:
    # the die pressure carries the material (a higher P_m than the model means a lower MI)
    mi = shipped.melt_index
    assert 'bench_soft_sensor' in shipped.description
    se = np.sqrt(np.diag(mi.covariance))
    assert mi.coefficients[2] < 0.0 and abs(mi.coefficients[2]) > 5 * se[2]
    assert mi.r_squared > 0.9 and mi.samples >= 40


def _bad(edit):
    d = soft_sensor_to_dict(_model())
    edit(d)
    return d


def _set(path, value):
    def edit(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value
    return edit


def _drop(path):
    def edit(d):
        node = d
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]
    return edit


@pytest.mark.parametrize('edit, match', [
    (_set(['schema'], 'tse-model/1'), "schema: expected 'tse-soft-sensor/1'"),
    (_drop(['melt_index']), 'melt_index: missing'),
    (_drop(['provenance', 'date']), r'provenance.date: missing'),
    (_drop(['process_model', 'file']), r'process_model.file: missing'),
    (_drop(['melt_index', 'covariance']), r'melt_index.covariance: missing'),
    (_set(['melt_index', 'coefficients'], [1.0, float('nan'), 0.0]),
     r'melt_index.coefficients\[1\]: must be finite'),
    (_set(['melt_index', 'coefficients'], [1.0, float('inf'), 0.0]),
     r'melt_index.coefficients\[1\]: must be finite'),
    (_set(['melt_index', 'coefficients'], [1.0, 2.0]), 'expected 3 numbers'),
    (_set(['melt_index', 'coefficients'], [1.0, 'x', 0.0]), 'expected a number'),
    (_set(['melt_index', 'covariance'], [[1.0, 0.0], [0.0, 1.0]]), 'expected a 3x3'),
    (_set(['melt_index', 'covariance'], [[1.0, 0.5, 0], [0, 1.0, 0], [0, 0, 1.0]]),
     'must be symmetric'),
    (_set(['melt_index', 'covariance'], [[1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]]),
     'positive semi-definite'),
    (_set(['melt_index', 'residual_sigma'], -0.1), 'residual_sigma: must be >= 0'),
    (_set(['melt_index', 'samples'], 0), 'samples: expected an integer >= 1'),
    (_set(['viscosity', 'per_ln_melt_index'], float('nan')), 'must be finite'),
    (_drop(['viscosity', 'per_ln_melt_index']), r'viscosity.per_ln_melt_index: missing'),
    (_set(['ts'], 0.0), 'ts: must be > 0'),
    (_set(['ts'], float('nan')), 'ts: must be finite'),
    (_set(['regressors'], ['1', 'r_P', 'r_T']), 'regressors: expected'),
    (_set(['extra'], 1), r'unknown key\(s\) \[.extra.\]'),
    (_set(['provenance', 'samples'], 'many'), 'provenance.samples'),
    (_set(['provenance'], 'text'), 'provenance: expected a mapping'),
    (_set(['name'], ''), 'name: expected a non-empty string'),
], ids=lambda v: v if isinstance(v, str) else None)
def test_bad_files_are_refused_with_the_key(edit, match):
    with pytest.raises(SoftSensorFileError, match=match):
        soft_sensor_from_dict(_bad(edit))


def test_bad_file_on_disk_names_the_file(tmp_path):
    path = tmp_path / 'broken.yaml'
    path.write_text('schema: [unclosed\n')
    with pytest.raises(SoftSensorFileError, match='broken.yaml: not valid YAML'):
        load_soft_sensor_file(path)
    path.write_text(yaml.safe_dump(_bad(_drop(['ts']))))
    with pytest.raises(SoftSensorFileError, match=r'broken.yaml: ts: missing'):
        load_soft_sensor_file(path)
    with pytest.raises(FileNotFoundError, match='no_such_sensor'):
        load_soft_sensor_file('no_such_sensor')


def test_viscosity_block_is_optional():
    d = soft_sensor_to_dict(_model(visc=None))
    assert d['viscosity'] is None
    assert soft_sensor_from_dict(d).viscosity is None


# -- settings ------------------------------------------------------------------------------
@pytest.mark.parametrize('kwargs, match', [
    (dict(bias_gain=1.5), r'bias_gain: must be \[0, 1\]'),
    (dict(bias_gain=-0.1), r'bias_gain: must be \[0, 1\]'),
    (dict(bias_gain=float('nan')), 'bias_gain: expected a finite number'),
    (dict(bias_gain='0.5'), 'bias_gain: expected a finite number'),
    (dict(outlier_limit_ln=0.0), 'outlier_limit_ln: must be > 0'),
    (dict(stale_timeout_s=0.0), 'stale_timeout_s: must be > 0'),
    (dict(history_s=10.0), r'history_s: must be \[60, inf\]'),
    (dict(hold_sigma_growth_per_min=-1.0), 'hold_sigma_growth_per_min'),
    (dict(plausible_min=(100.0, 0.0, 1.0)), 'plausible_min: expected 4 finite numbers'),
    (dict(plausible_min=(400.0, 0.0, 1.0, 0.05)), 'plausible band of melt_temperature'),
    (dict(plausible_min=(100.0, 0.0, 0.0, 0.05)), 'screw_speed: min must be > 0'),
    (dict(plausible_max=(350.0, float('inf'), 1200.0, 100.0)), 'plausible_max: expected'),
])
def test_settings_are_validated(kwargs, match):
    with pytest.raises(ValueError, match=match):
        SoftSensorSettings(**kwargs)


def test_sensor_refuses_a_foreign_process_model_or_tick(spec):
    with pytest.raises(ValueError, match="fitted with process model 'other'"):
        SoftSensor(_model(name='other'), spec)
    with pytest.raises(ValueError, match='fitted at a tick of 1 s'):
        SoftSensor(_model(), spec, ts_s=0.5)
    with pytest.raises(ValueError, match="was fitted with 'other'"):
        load_process_model(_model(name='other'), 'thesis_ch6')
    d = model_to_dict(spec)
    d['outputs'][1]['name'] = 'torque'
    for ch in d['channels']:
        if ch['output'] == 'melt_pressure':
            ch['output'] = 'torque'
    with pytest.raises(ValueError, match='the soft sensor needs'):
        ResidualTracker(model_from_dict(d))


# -- per-tick inputs -----------------------------------------------------------------------
def test_tick_averager_means_finite_samples_and_carries_the_last_value():
    avg = TickAverager()
    v, st = avg.take()
    assert math.isnan(v) and st is None                     # missing before any sample
    for x, t in ((210.0, 0.1), (212.0, 0.2), (float('nan'), 0.3)):
        avg.add(x, t)
    assert avg.take() == (211.0, 0.3)
    assert avg.take() == (211.0, 0.3)                       # no sample: the last repeats
    avg.add(float('nan'), 2.5)
    v, st = avg.take()
    assert math.isnan(v) and st == 2.5                      # only NaN: NaN (hold: NaN)


def test_bin_record_is_the_tick_averager_on_a_record():
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.05, 0.4, 300))
    t = t[(t < 20.0) | (t > 30.0)]                           # a 10 s gap
    cols = [rng.normal(211, 1, t.size), rng.normal(350, 5, t.size),
            rng.normal(140, 1, t.size), rng.normal(6, 0.1, t.size)]
    cols[0][rng.random(t.size) < 0.2] = np.nan
    rec = bin_record(t, *cols, ts_s=1.0)
    avgs = [TickAverager(), TickAverager()]
    latest = [(math.nan, None), (math.nan, None)]
    i = 0
    for k, tk in enumerate(rec.t):
        while i < t.size and t[i] <= tk + 1e-9:
            for j in range(2):
                avgs[j].add(cols[j][i], t[i])
            for j in range(2):
                latest[j] = (cols[j + 2][i], t[i])
            i += 1
        expect = [a.take() for a in avgs] + latest
        for j, (v, st) in enumerate(expect):
            got_v, got_st = rec.values[k, j], rec.stamps[k, j]
            assert (math.isnan(v) and math.isnan(got_v)) or v == pytest.approx(got_v), (k, j)
            assert (st is None and math.isnan(got_st)) or st == got_st, (k, j)
    assert rec.t[0] == t[0] and np.all(np.diff(rec.t) == pytest.approx(1.0))


@pytest.mark.parametrize('args, match', [
    (([0.0], [1.0], [1.0], [1.0], [1.0]), 'at least 2 samples'),
    (([0.0, 0.0], [1, 1], [1, 1], [1, 1], [1, 1]), 'strictly increasing'),
    (([0.0, 1.0], [1, 1], [1], [1, 1], [1, 1]), 'melt_pressure: expected a 1-D array of 2'),
])
def test_bin_record_refuses_bad_records(args, match):
    with pytest.raises(ValueError, match=match):
        bin_record(*args)


def test_window_mask_takes_the_ticks_inside_the_window():
    t = np.arange(0.0, 100.0)
    assert np.flatnonzero(window_mask(t, 10.0, 15.0, 1.0)).tolist() == [11, 12, 13, 14, 15]
    assert np.flatnonzero(window_mask(t, 10.5, 12.2, 1.0)).tolist() == [11, 12, 13]
    assert np.flatnonzero(window_mask(t, 10.5, 10.5, 1.0)).tolist() == [11]


# -- residuals -----------------------------------------------------------------------------
def test_residuals_are_zero_at_the_nominal_steady_state(spec):
    tracker = ResidualTracker(spec, 1.0, SoftSensorSettings(warmup_s=0.0))
    steps = [tracker.step(float(k), NOMINAL) for k in range(400)]
    assert all(s.valid and s.status == 'ok' for s in steps)
    np.testing.assert_allclose([[s.r_tm, s.r_pm, s.model_tm, s.model_pm] for s in steps],
                               np.tile([0.0, 0.0, 211.0, 350.0], (400, 1)), atol=1e-9)


def test_residuals_are_zero_when_inputs_move_but_the_material_does_not(spec):
    n, f = _steps(1500)
    y = _process_run(spec, n, f)
    tracker = ResidualTracker(spec, 1.0, SoftSensorSettings(warmup_s=0.0))
    steps = [tracker.step(float(k), [y[k, 0], y[k, 1], n[k], f[k]]) for k in range(n.size)]
    r = np.array([[s.r_tm, s.r_pm] for s in steps])
    model = np.array([[s.model_tm, s.model_pm] for s in steps])
    assert np.ptp(model[:, 0]) > 2.0 and np.ptp(model[:, 1]) > 50.0   # the inputs did move
    np.testing.assert_allclose(r, 0.0, atol=1e-9)
    # and the same on a record through the binning the identification uses
    series = compute_residuals(np.arange(n.size, dtype=float), y[:, 0], y[:, 1], n, f, spec,
                               settings=SoftSensorSettings(warmup_s=0.0))
    np.testing.assert_allclose(series.r_tm, 0.0, atol=1e-9)
    np.testing.assert_allclose(series.r_pm, 0.0, atol=1e-9)
    assert series.valid.all()


def test_a_known_material_effect_is_recovered_while_the_inputs_move(spec):
    """The synthetic material law: T_m += 8 ln(eta/eta_ref), P_m += 350 (eta/eta_ref - 1),
    eta/eta_ref = (MI/4.9)^-0.545; its coefficients give the true MI at every tick although
    N and F move the raw T_m by several degC."""
    n, f = _steps(1200)
    y = _process_run(spec, n, f)
    t = np.arange(n.size, dtype=float)
    ln_mi = math.log(3.0) + 0.4 * np.sin(2 * np.pi * t / 900.0)
    ratio = np.exp(-K_ETA * (ln_mi - C0))
    tm = y[:, 0] + 8.0 * np.log(ratio)
    pm = y[:, 1] + 350.0 * (ratio - 1.0)
    sensor = _sensor(spec)
    est = _run(sensor, lambda k: [tm[k], pm[k], n[k], f[k]], n.size)
    np.testing.assert_allclose([e.ln_melt_index for e in est], ln_mi, atol=1e-9)
    np.testing.assert_allclose([e.ln_viscosity for e in est], math.log(917.0) + np.log(ratio),
                               atol=1e-9)
    # a regression on raw T_m (no process model) would read the input moves as material
    raw = C0 + A_T * (tm - 211.0)
    assert np.max(np.abs(raw - ln_mi)) > 0.3


def test_sigma_is_the_regression_prediction_sigma(spec):
    sensor = _sensor(spec)
    est = sensor.step(0.0, [213.0, 380.0, 140.0, 6.0])
    x = np.array([1.0, 2.0, 30.0])
    cov = np.diag([1e-4, 1e-3, 1e-7])
    sigma = math.sqrt(x @ cov @ x + 0.03 ** 2)
    assert est.sigma_ln == pytest.approx(sigma, rel=1e-12)
    assert est.melt_index_std == pytest.approx(est.melt_index * sigma, rel=1e-12)
    assert est.melt_index == pytest.approx(math.exp(C0 + A_T * 2.0), rel=1e-12)


def test_residual_filter_is_first_order(spec):
    sensor = _sensor(spec, residual_filter_tau_s=9.0)          # alpha = 1 / (9 + 1)
    sensor.step(0.0, NOMINAL)
    est = [sensor.step(float(k), [212.0, 350.0, 140.0, 6.0]) for k in range(1, 6)]
    r = np.array([e.ln_melt_index - C0 for e in est]) / A_T
    np.testing.assert_allclose(r, 1.0 - 0.9 ** np.arange(1, 6), rtol=1e-12)
    t, hist, ok = sensor.history()                             # history is unfiltered
    np.testing.assert_allclose(hist[1:], C0 + A_T, rtol=1e-12)


# -- lab bias ------------------------------------------------------------------------------
def _at(value_ln):
    """T_m giving a bias-free ln MI estimate of ``value_ln`` at nominal N, F."""
    return [211.0 + (value_ln - C0) / A_T, 350.0, 140.0, 6.0]


def test_bias_uses_the_estimate_of_the_sample_window_not_of_the_arrival(spec):
    """MI is 2.0 while the container is filled at 1000-1050 s and 3.0 from 3000 s; the
    result (true MI 2.0, the sensor 10 % low then) arrives at 4200 s. Aligned to the sample
    window the error is +0.0953 ln; aligned to its arrival it would be ln(2.2/3.0) = -0.31."""
    sensor = _sensor(spec, bias_gain=1.0)
    for k in range(4200):
        sensor.step(float(k), _at(math.log(2.0 / 1.1) if k < 3000 else math.log(3.0 / 1.1)))
    lab_mi = 2.0
    at_arrival = math.log(lab_mi) - sensor.last.ln_melt_index     # the wrong alignment
    upd = sensor.apply_lab_result(LabResult(1000.0, 1050.0, lab_mi))
    assert upd.accepted and upd.ticks == 50
    assert sensor.bias == pytest.approx(math.log(1.1), abs=1e-9)
    assert at_arrival == pytest.approx(math.log(2.2 / 3.0), abs=1e-9)
    assert abs(at_arrival - sensor.bias) > 0.4
    est = sensor.step(4200.0, _at(math.log(3.0 / 1.1)))
    assert est.melt_index == pytest.approx(3.0, rel=1e-9)          # the true MI now


def test_results_in_flight_do_not_count_the_same_offset_twice(spec):
    """Two containers sampled before the first result arrives; both see the same +0.1 ln
    offset. With gain 1 the bias is 0.1 after both (the reported estimate, with the old
    bias, would make it 0.2)."""
    sensor = _sensor(spec, bias_gain=1.0)
    for k in range(3000):
        sensor.step(float(k), _at(math.log(2.0)))
    for a in (1000.0, 1600.0):
        assert sensor.apply_lab_result(LabResult(a, a + 50.0, 2.0 * math.exp(0.1))).accepted
    assert sensor.bias == pytest.approx(0.1, abs=1e-12)
    assert sensor.lab_applied == 2


def test_bias_gain_takes_a_share(spec):
    sensor = _sensor(spec)                                      # default gain 0.5
    for k in range(200):
        sensor.step(float(k), _at(1.0))
    upd = sensor.apply_lab_result(LabResult(100.0, 150.0, math.exp(1.2)))
    assert upd.error_ln == pytest.approx(0.2, abs=1e-12)
    assert (upd.bias_before, upd.bias_after) == (0.0, pytest.approx(0.1, abs=1e-12))
    est = sensor.step(200.0, _at(1.0))
    assert est.ln_melt_index == pytest.approx(1.1, abs=1e-12)
    assert est.ln_viscosity == pytest.approx(math.log(917.0) + 0.125 * (_at(1.0)[0] - 211.0)
                                             - K_ETA * 0.1, abs=1e-12)
    assert sensor.reset_bias() == pytest.approx(0.1)
    assert sensor.step(201.0, _at(1.0)).ln_melt_index == pytest.approx(1.0, abs=1e-12)


def test_rejections_are_counted_with_reasons(spec):
    sensor = _sensor(spec, history_s=600.0)
    for k in range(1000, 2000):
        sensor.step(float(k), _at(1.0))
    cases = [
        (LabResult(1100.0, 1150.0, math.nan), 'no_melt_index', 'no melt index (NaN)'),
        (LabResult(300.0, 350.0, math.e), 'too_old', 'older than the estimate history'),
        (LabResult(1980.0, 2030.0, math.e), 'future', 'ends after the newest estimate'),
        (LabResult(1600.0, 1650.0, math.exp(1.3)), 'outlier',
         'lab error +0.300 ln units exceeds the outlier limit 0.25'),
    ]
    for result, kind, text in cases:
        upd = sensor.apply_lab_result(result)
        assert not upd.accepted and upd.kind == kind and text in upd.reason, upd.reason
        assert sensor.bias == 0.0
        assert sensor.last_rejection == upd.reason
    upd = sensor.apply_lab_array([1.0, 2.0, 3.0])
    assert upd.kind == 'malformed' and '3 values, expected 4' in upd.reason
    upd = sensor.apply_lab_array([5.0, 1.0, 3.0, 1.0])
    assert upd.kind == 'malformed' and 'not a finite, ordered window' in upd.reason
    assert sensor.apply_lab_result(LabResult(1700.0, 1750.0, math.exp(1.1))).accepted
    upd = sensor.apply_lab_result(LabResult(1700.0, 1750.0, math.exp(1.1)))
    assert upd.kind == 'duplicate'
    c = sensor.counters()
    assert c['lab_applied'] == 1 and c['lab_rejected'] == 7
    assert {k: v for k, v in c.items() if k.startswith('lab_rejected_')} == {
        'lab_rejected_duplicate': 1, 'lab_rejected_future': 1, 'lab_rejected_malformed': 2,
        'lab_rejected_no_melt_index': 1, 'lab_rejected_outlier': 1, 'lab_rejected_too_old': 1}


def test_three_outliers_in_a_row_make_the_sensor_suspect(spec):
    sensor = _sensor(spec)
    for k in range(1000):
        sensor.step(float(k), _at(1.0))
    for a in (100.0, 300.0, 500.0):
        assert sensor.apply_lab_result(LabResult(a, a + 50.0, math.exp(1.5))).kind == 'outlier'
    est = sensor.step(1000.0, _at(1.0))
    assert est.status.startswith('suspect: 3 lab results in a row rejected as outliers')
    sensor.reset_bias()
    assert sensor.step(1001.0, _at(1.0)).status == 'ok'


def test_a_window_with_no_valid_estimate_is_rejected(spec):
    sensor = _sensor(spec)
    for k in range(300):
        tm = math.nan if 100 <= k < 200 else _at(1.0)[0]
        sensor.step(float(k), [tm, 350.0, 140.0, 6.0])
    upd = sensor.apply_lab_result(LabResult(120.0, 170.0, math.e))
    assert upd.kind == 'no_estimate' and '0 of 50 ticks with a valid estimate' in upd.reason
    upd = sensor.apply_lab_result(LabResult(180.0, 230.0, math.e))   # 31 of 50 valid
    assert upd.accepted and upd.ticks == 31


# -- holds and flags -----------------------------------------------------------------------
def test_nan_holds_the_estimate_with_growing_sigma_and_recovers(spec, request):
    n, f = _steps(900, seed=5)
    y = _process_run(spec, n, f)
    sensor = _sensor(spec, hold_sigma_growth_per_min=0.06)
    offset = 1.5                                              # a material offset on T_m
    out = []
    for k in range(n.size):
        tm = math.nan if 300 <= k < 420 else y[k, 0] + offset
        out.append(sensor.step(float(k), [tm, y[k, 1], n[k], f[k]]))
    before = out[299]
    for k in (300, 360, 419):
        e = out[k]
        assert e.status == 'hold: melt_temperature: NaN' and e.holding
        assert e.melt_index == before.melt_index
        hold_s = k - 299
        assert e.hold_s == hold_s
        assert e.sigma_ln == pytest.approx(math.hypot(before.sigma_ln, 0.06 * hold_s / 60.0))
    assert out[419].sigma_ln > out[360].sigma_ln > out[300].sigma_ln > before.sigma_ln
    # the model ran on through the hold (N and F were good): the residual is the offset again
    after = out[420]
    assert after.status == 'ok' and not after.holding
    assert after.residuals.r_tm == pytest.approx(offset, abs=1e-9)
    assert after.ln_melt_index == pytest.approx(C0 + A_T * offset, abs=1e-9)


def test_stale_speed_holds_and_recovers(spec):
    sensor = _sensor(spec, stale_timeout_s=3.0)
    for k in range(100):
        sensor.step(float(k), _at(1.0))
    for k in range(100, 110):                 # N's last message came at t = 99 s
        est = sensor.step(float(k), _at(1.0), [float(k), float(k), 99.0, float(k)])
        if k - 99 > 3.0:
            assert est.status == f'hold: screw_speed: stale ({k - 99:.3g} s old > 3 s)'
            assert est.holding and est.hold_s == k - 102
        else:
            assert est.status == 'ok' and not est.holding
    est = sensor.step(110.0, _at(1.0))
    assert est.status == 'ok' and est.ln_melt_index == pytest.approx(1.0, abs=1e-12)


def test_the_model_runs_on_the_last_good_inputs_during_a_hold(spec):
    """N reads 5000 rpm (implausible) for 20 s while the plant stays at 140 rpm: the model
    keeps 140 rpm, so the residuals are zero again at recovery (5000 rpm would have moved
    the model T_m by tens of degC)."""
    n, f = np.full(300, 140.0), np.full(300, 6.0)
    y = _process_run(spec, n, f)
    sensor = _sensor(spec)
    for k in range(300):
        speed = 5000.0 if 100 <= k < 120 else n[k]
        est = sensor.step(float(k), [y[k, 0], y[k, 1], speed, f[k]])
        if 100 <= k < 120:
            assert est.status.startswith('hold: screw_speed: implausible (5000 rpm outside')
    np.testing.assert_allclose(sensor.tracker.last_inputs, [140.0, 6.0])
    assert est.status == 'ok'
    assert est.residuals.r_tm == pytest.approx(0.0, abs=1e-9)
    assert est.residuals.model_tm == pytest.approx(211.0, abs=1e-9)


def test_missing_and_implausible_inputs_hold_with_their_reason(spec):
    sensor = _sensor(spec)
    est = sensor.step(0.0, [211.0, 350.0, None, 6.0])
    assert est.status == 'hold: screw_speed: missing'
    assert math.isnan(est.melt_index) and math.isnan(est.sigma_ln)
    assert not sensor.tracker.started
    est = sensor.step(1.0, NOMINAL)
    assert est.status == 'ok' and est.melt_index == pytest.approx(4.9)
    est = sensor.step(2.0, [400.0, float('inf'), 140.0, 6.0])
    assert est.status == ('hold: melt_temperature: implausible (400 degC outside [100, 350]); '
                          'melt_pressure: not finite')
    assert est.melt_index == pytest.approx(4.9)
    est = sensor.step(3.0, [211.0, 350.0, 140.0, 0.0])
    assert est.status == 'hold: feed_rate: implausible (0 kg/h outside [0.05, 100])'


def test_warmup_is_flagged_and_kept_out_of_the_bias(spec):
    sensor = _sensor(spec, warmup_s=120.0)
    est = [sensor.step(float(k), _at(1.0)) for k in range(200)]
    assert est[0].status == 'warmup: process model started 0 s ago (< 120 s)'
    assert est[119].status.startswith('warmup: process model started 119 s ago')
    assert est[120].status == 'ok'
    assert est[50].ln_melt_index == pytest.approx(1.0)            # published meanwhile
    assert sensor.apply_lab_result(LabResult(10.0, 60.0, math.e)).kind == 'no_estimate'
    assert sensor.apply_lab_result(LabResult(130.0, 180.0, math.e)).accepted


def test_a_clock_that_jumps_back_restarts(spec):
    sensor = _sensor(spec, warmup_s=10.0)
    for k in range(100, 200):
        sensor.step(float(k), _at(1.0))
    est = sensor.step(5.0, _at(1.0))
    assert est.status.startswith('warmup')
    t, _, _ = sensor.history()
    assert t.tolist() == [5.0]


def test_live_settings_apply(spec):
    sensor = _sensor(spec)
    for k in range(10):
        sensor.step(float(k), NOMINAL)
    sensor.update_settings(SoftSensorSettings(warmup_s=0.0, residual_filter_tau_s=0.0,
                                              plausible_max=(210.0, 5000.0, 1200.0, 100.0),
                                              history_s=60.0))
    est = sensor.step(10.0, NOMINAL)
    assert est.status.startswith('hold: melt_temperature: implausible (211 degC')
    for k in range(11, 200):
        sensor.step(float(k), NOMINAL)
    assert sensor.history()[0].size == 61
