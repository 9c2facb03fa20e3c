"""Preprocessing: transforms, EWMA (eq. 4.11), detrending, resampling with anti-aliasing."""

import numpy as np
import pytest

from tse_ident.errors import DataError
from tse_ident.preprocess import (Pipeline, Transform, detrend, downsample, ewma, ewma_alpha,
                                  parse_transform, power_law_transforms, resample)
from tse_ident.records import IdData


def test_ewma_alpha_thesis_value():
    # tau_f = 8 s at 10 Hz -> alpha ~ 0.012 (sec. 4.5.5)
    assert ewma_alpha(0.1, 8.0) == pytest.approx(0.1 / 8.1)
    assert round(ewma_alpha(0.1, 8.0), 3) == 0.012
    with pytest.raises(ValueError, match='tau_f'):
        ewma_alpha(0.1, -1.0)


def test_ewma_step_response_is_geometric():
    alpha = 0.03
    x = np.concatenate([np.zeros(5), np.ones(200)])
    y = ewma(x, alpha)
    k = np.arange(200)
    np.testing.assert_allclose(y[5:], 1 - (1 - alpha) ** (k + 1))
    np.testing.assert_allclose(ewma(np.full(10, 3.0), 0.2), 3.0)  # starts at x(0)
    with pytest.raises(ValueError, match='alpha'):
        ewma(x, 0.0)
    with pytest.raises(DataError, match='non-finite'):
        ewma([1.0, np.nan], 0.5)


def test_detrend_removes_line_and_reports_it():
    k = np.arange(50.0)
    r = np.random.default_rng(0).standard_normal(50)
    r -= np.polyval(np.polyfit(k, r, 1), k)          # orthogonal to the line
    d, (offset, slope) = detrend(3.0 + 0.25 * k + r)
    np.testing.assert_allclose(d, r, atol=1e-12)
    assert (offset, slope) == (pytest.approx(3.0), pytest.approx(0.25))
    d, (m, s) = detrend(5.0 + r, 'constant')
    assert m == pytest.approx(5.0 + r.mean()) and s == 0.0


def test_resample_anti_alias_passes_low_and_removes_high_frequencies():
    ts = 0.1
    t = np.arange(6000) * ts
    low = np.sin(2 * np.pi * 0.02 * t)               # 0.02 Hz, well below 0.5 Hz Nyquist at 1 s
    high = np.sin(2 * np.pi * 0.9 * t)               # 0.9 Hz aliases to 0.1 Hz at 1 s
    d = IdData(ts, {'x': low + high})
    r = downsample(d, 10)
    assert r.ts == 1.0 and r.n == 600
    mid = slice(50, 550)
    np.testing.assert_allclose(r['x'][mid], low[::10][mid], atol=0.02)
    plain = downsample(d, 10, anti_alias=False)
    assert np.max(np.abs(plain['x'][mid] - low[::10][mid])) > 0.5   # the alias is there
    r2 = resample(IdData(1.0, {'x': np.sin(2 * np.pi * 0.01 * np.arange(400))}), 2.5)
    assert r2.ts == 2.5 and r2.n == 160


def test_resample_rejects_irrational_ratio_and_picking_non_integer():
    d = IdData(0.1, {'x': np.zeros(100)})
    with pytest.raises(ValueError, match='anti_alias'):
        resample(d, 0.25, anti_alias=False)
    with pytest.raises(ValueError, match='rational'):
        resample(d, 0.1 * np.pi)


@pytest.mark.parametrize('text,exp', [('N**1.8', 1.8), ('N^-0.2', -0.2), ('**1.8', 1.8),
                                      ('power:2', 2.0), ('x ** (-0.2)', -0.2)])
def test_parse_transform(text, exp):
    t = parse_transform(text)
    assert t.kind == 'power' and t.exponent == pytest.approx(exp)


def test_power_law_transform_text_takes_n():
    assert parse_transform('N**(n+1)', 0.8) == Transform('power', 1.8)
    assert parse_transform('N^(n - 1)', 0.6).exponent == pytest.approx(-0.4)
    with pytest.raises(ValueError, match='power-law index'):
        parse_transform('N**(n+1)')


def test_transform_identity_errors_and_power_law():
    assert parse_transform('identity') == Transform()
    with pytest.raises(ValueError, match='cannot parse'):
        parse_transform('log(N)')
    with pytest.raises(DataError, match='needs x > 0'):
        Transform('power', 1.8).apply([140.0, 0.0])
    tr = power_law_transforms(0.8)
    assert tr['melt_temperature'] == Transform('power', 1.8)
    assert tr['melt_pressure'].exponent == pytest.approx(-0.2)
    t = Transform('power', 1.8)
    np.testing.assert_allclose(t.inverse(t.apply([120.0, 160.0])), [120.0, 160.0])
    assert Transform.from_schema(t.to_schema()) == t


def test_pipeline_order_transform_filter_resample_detrend():
    ts = 0.1
    n = 3000
    k = np.arange(n)
    speed = np.where((k // 300) % 2 == 0, 130.0, 150.0)
    y = 200.0 + 0.001 * k + np.where((k // 300) % 2 == 0, 0.0, 1.0)
    d = IdData(ts, {'N': speed, 'Tm': y})
    pipe = Pipeline('N', 'Tm', Transform('power', 1.8), ewma_alpha_output=0.5, ts=1.0,
                    detrend='linear')
    p = pipe.run(d)
    assert p.ts == 1.0 and p.u.size == 300
    assert abs(np.mean(p.u)) < 1e-6 and abs(np.polyfit(np.arange(300), p.y, 1)[0]) < 1e-12
    assert p.u_mean == pytest.approx(np.mean(speed ** 1.8), rel=1e-3)
    assert Pipeline.from_dict(pipe.to_dict()) == pipe
    with pytest.raises(ValueError, match='ewma_alpha_output'):
        Pipeline('N', 'Tm', ewma_alpha_output=1.5)
