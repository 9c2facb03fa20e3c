"""Soft-sensor identification on synthetic records: the process model itself plus a known
material effect on T_m and P_m, lab results with 3 % noise every 30 min."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tse_bringup.lab_result import LabResult
from tse_ident.errors import DataError, IdentificationError, RecordTooShortError
from tse_ident.soft_sensor_fit import (fit_regression, fit_soft_sensor,
                                       fit_soft_sensor_report, write_soft_sensor_file)
from tse_mpc.lti_model import discretise
from tse_mpc.model_file import load_model_file
from tse_mpc.soft_sensor import load_soft_sensor_file, SoftSensor, SoftSensorSettings

MI_REF, ETA_REF, K_ETA = 4.9, 917.0, 0.545
#: The law's coefficients: ln MI = ln 4.9 - r_T / (8 k); ln eta = ln 917 + r_T / 8.
TRUE_MI = np.array([math.log(MI_REF), -1.0 / (8.0 * K_ETA), 0.0])
TRUE_ETA = np.array([math.log(ETA_REF), 0.125, 0.0])


def synthetic_record(hours: float, seed: int, *, lab_every_s: float = 1800.0,
                     window_s: float = 50.0, material: bool = True):
    """A record at 1 s: N and F steps every 10-20 min after 400 s at rest, T_m and P_m of
    the thesis_ch6 model plus the material effect

    T_m += 8 ln(eta/eta_ref), P_m += 350 (eta/eta_ref - 1), eta/eta_ref = (MI/4.9)^-0.545,

    noise 0.1 degC and 2 psi; ln MI = ln 3 + 0.45 sin(2 pi t / 5 h) + 0.25 sin(2 pi t / 1.7 h
    + 1). A container's MI is the exp of its mean ln MI (log mixing), measured with 3 %
    noise, its viscosity with 2 %."""
    rng = np.random.default_rng(seed)
    spec = load_model_file('thesis_ch6')
    m = discretise(spec, 1.0, minimal='none')
    nt = int(hours * 3600) + 1
    t = np.arange(nt, dtype=float)
    n, f = np.full(nt, 140.0), np.full(nt, 6.0)
    k = 400
    while k < nt:
        n[k:], f[k:] = rng.uniform(125.0, 155.0), rng.uniform(5.0, 7.0)
        k += int(rng.integers(600, 1200))
    u = spec.inputs_to_model(np.column_stack([n, f]))
    y = m.simulate(u, m.steady_state(u[0])) + spec.output_nominal()
    ln_mi = (math.log(3.0) + 0.45 * np.sin(2 * np.pi * t / 18000.0)
             + 0.25 * np.sin(2 * np.pi * t / 6100.0 + 1.0))
    ratio = np.exp(-K_ETA * (ln_mi - math.log(MI_REF)))
    tm = y[:, 0] + (8.0 * np.log(ratio) if material else 0.0) + rng.normal(0, 0.1, nt)
    pm = y[:, 1] + (350.0 * (ratio - 1.0) if material else 0.0) + rng.normal(0, 2.0, nt)
    labs = []
    for a in np.arange(600.0, t[-1] - window_s, lab_every_s):
        lm = ln_mi[(t > a) & (t <= a + window_s)].mean()
        labs.append(LabResult(float(a), float(a + window_s),
                              math.exp(lm) * (1 + 0.03 * rng.standard_normal()),
                              ETA_REF * math.exp(-K_ETA * (lm - math.log(MI_REF)))
                              * (1 + 0.02 * rng.standard_normal())))
    return dict(t=t, tm=tm, pm=pm, n=n, f=f, labs=labs, ln_mi=ln_mi, spec=spec)


@pytest.fixture(scope='module')
def record():
    return synthetic_record(8.0, seed=1)


@pytest.fixture(scope='module')
def short():
    """3 h with a lab result every 10 min (17 of them): for the refusals."""
    return synthetic_record(3.0, seed=2, lab_every_s=600.0)


@pytest.fixture(scope='module')
def fit(record):
    r = record
    return fit_soft_sensor_report(r['t'], r['tm'], r['pm'], r['n'], r['f'], r['labs'],
                                  'thesis_ch6', name='synthetic', record='synthetic 8 h',
                                  date='2026-01-01T00:00:00Z')


def test_coefficients_are_recovered_within_their_standard_errors(fit):
    m = fit.model
    assert len(fit.used) == 16 and not fit.skipped
    for reg, truth in ((m.melt_index, TRUE_MI), (m.viscosity, TRUE_ETA)):
        se = np.sqrt(np.diag(reg.covariance))
        dev = (np.array(reg.coefficients) - truth) / se
        print(np.round(reg.coefficients, 5), 'se', np.round(se, 5), 'dev/se', np.round(dev, 2))
        assert np.all(np.abs(dev) < 2.5), dev
        assert reg.r_squared > 0.97
        assert reg.samples == 16
    assert 0.015 < m.melt_index.residual_sigma < 0.05           # the lab's 3 %
    assert m.viscosity_per_ln_melt_index == pytest.approx(-K_ETA, abs=0.05)
    assert m.provenance['samples'] == 16 and m.provenance['record'] == 'synthetic 8 h'
    assert m.provenance['r_squared'] == m.melt_index.r_squared
    assert m.process_model_name == 'thesis_ch6' and m.ts == 1.0
    print(fit.summary())


def test_the_fitted_file_drives_the_sensor_on_a_new_record(fit, tmp_path):
    path = write_soft_sensor_file(fit.model, tmp_path / 'ss.yaml', header='test fit')
    model = load_soft_sensor_file(path)
    assert model == fit.model
    r = synthetic_record(1.5, seed=9, lab_every_s=1e9)
    sensor = SoftSensor(model, r['spec'], SoftSensorSettings(residual_filter_tau_s=30.0))
    est = [sensor.step(float(t), [r['tm'][k], r['pm'][k], r['n'][k], r['f'][k]])
           for k, t in enumerate(r['t'])]
    ok = np.array([e.status == 'ok' for e in est])
    err = np.array([e.ln_melt_index for e in est])[ok] - r['ln_mi'][ok]
    sigma = np.array([e.sigma_ln for e in est])[ok]
    print(f'ln MI error on a new record: rms {np.sqrt(np.mean(err ** 2)):.4f}, max '
          f'{np.max(np.abs(err)):.4f}, sigma {np.median(sigma):.4f}')
    assert ok.sum() > 4000
    assert np.sqrt(np.mean(err ** 2)) < 0.05
    assert np.mean(np.abs(err) < 2.0 * sigma) > 0.9


def test_samples_outside_the_record_in_warmup_or_without_mi_are_skipped(short):
    r = short
    extra = [LabResult(-500.0, -450.0, 3.0), LabResult(100.0, 150.0, 3.0),
             LabResult(700.0, 750.0, math.nan, 1000.0)]
    fit = fit_soft_sensor_report(r['t'], r['tm'], r['pm'], r['n'], r['f'],
                                 extra + list(r['labs'][:6]), 'thesis_ch6')
    reasons = [s.reason for s in fit.skipped]
    assert len(fit.used) == 6 and len(reasons) == 3
    assert reasons[0].startswith('window outside the record')
    assert reasons[1] == '0 of 50 ticks with valid residuals (hold or warm-up)'
    assert reasons[2] == 'no melt index (NaN)'
    assert fit.model.provenance['skipped'] == 3


def test_fewer_than_four_usable_samples_are_refused(short):
    r = short
    with pytest.raises(RecordTooShortError, match='3 usable lab samples, at least 4 needed'):
        fit_soft_sensor(r['t'], r['tm'], r['pm'], r['n'], r['f'], r['labs'][:3], r['spec'])
    nan_mi = [LabResult(x.sample_start_s, x.sample_end_s, math.nan, x.viscosity_pa_s)
              for x in r['labs']]
    with pytest.raises(RecordTooShortError, match='0 usable lab samples'):
        fit_soft_sensor(r['t'], r['tm'], r['pm'], r['n'], r['f'], nan_mi, r['spec'])


def test_no_viscosity_in_the_lab_gives_no_viscosity_model(short):
    r = short
    labs = [LabResult(x.sample_start_s, x.sample_end_s, x.melt_index_g_10min)
            for x in r['labs']]
    model = fit_soft_sensor(r['t'], r['tm'], r['pm'], r['n'], r['f'], labs, r['spec'])
    assert model.viscosity is None and model.viscosity_per_ln_melt_index == 0.0


def test_a_singular_design_is_refused():
    """The process model's own T_m and P_m (no material, no noise): zero residuals; with
    constant offsets the residual columns are proportional to the constant."""
    r = synthetic_record(1.0, seed=2, lab_every_s=300.0, material=False)
    spec = r['spec']
    m = discretise(spec, 1.0, minimal='none')
    u = spec.inputs_to_model(np.column_stack([r['n'], r['f']]))
    y = m.simulate(u, m.steady_state(u[0])) + spec.output_nominal()
    with pytest.raises(IdentificationError, match='a residual is zero in every sample'):
        fit_soft_sensor(r['t'], y[:, 0], y[:, 1], r['n'], r['f'], r['labs'], spec)
    with pytest.raises(IdentificationError, match=r'singular design \(condition number'):
        fit_soft_sensor(r['t'], y[:, 0] + 1.0, y[:, 1] + 20.0, r['n'], r['f'], r['labs'],
                        spec)


def test_constant_lab_values_are_refused(short):
    r = short
    same = [LabResult(x.sample_start_s, x.sample_end_s, 3.0) for x in r['labs']]
    with pytest.raises(IdentificationError, match='lab values do not vary'):
        fit_soft_sensor(r['t'], r['tm'], r['pm'], r['n'], r['f'], same, r['spec'])


@pytest.mark.parametrize('edit, exc, match', [
    (lambda r: r.update(labs=[[1.0, 2.0, 3.0]]), DataError, r'lab_results\[0\]: lab result: '
     '3 values'),
    (lambda r: r.update(labs=[[5.0, 1.0, 3.0, 1.0]]), DataError, 'not a finite, ordered'),
    (lambda r: r.update(tm=r['tm'][:-1]), DataError, 'record: melt_temperature: expected a '
     '1-D array'),
    (lambda r: r.update(t=np.where(np.arange(r['t'].size) == 5, np.nan, r['t'])), DataError,
     'record: t_s: time stamps must be finite and strictly increasing'),
    (lambda r: r.update(spec='no_such_model'), FileNotFoundError, 'no_such_model'),
], ids=['short_lab_array', 'reversed_window', 'ragged_record', 'nan_time', 'no_model'])
def test_bad_inputs_are_refused(record, edit, exc, match):
    r = {k: record[k] for k in ('t', 'tm', 'pm', 'n', 'f', 'labs', 'spec')}
    r['t'], r['tm'] = r['t'][:2000], r['tm'][:2000]
    for k in ('pm', 'n', 'f'):
        r[k] = r[k][:2000]
    edit(r)
    with pytest.raises(exc, match=match):
        fit_soft_sensor(r['t'], r['tm'], r['pm'], r['n'], r['f'], r['labs'], r['spec'])


def test_fit_regression_is_exact_on_exact_data():
    rng = np.random.default_rng(4)
    rt, rp = rng.normal(0, 1, 10), rng.normal(0, 30, 10)
    y = 1.5 - 0.2 * rt + 0.001 * rp
    reg = fit_regression(rt, rp, y)
    np.testing.assert_allclose(reg.coefficients, [1.5, -0.2, 0.001], atol=1e-12)
    assert reg.r_squared == pytest.approx(1.0) and reg.residual_sigma < 1e-12
    with pytest.raises(DataError, match='non-finite'):
        fit_regression(np.append(rt[:-1], np.nan), rp, y)
