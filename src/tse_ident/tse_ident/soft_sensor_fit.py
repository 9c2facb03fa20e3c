"""Identification of the melt-index soft sensor from a record and its lab results.

The soft sensor (:mod:`tse_mpc.soft_sensor`) estimates

.. math::

    \\ln MI = c_0 + a_T r_T + a_P r_P, \\qquad \\ln\\eta = d_0 + e_T r_T + e_P r_P

from the residuals :math:`r_T, r_P` of T_m and P_m against the process model driven by the
measured N and F. This module computes those residuals over a record with the sensor's own
code (:func:`tse_mpc.soft_sensor.compute_residuals`: the same binning, input screening,
model and warm-up), averages them over each lab sample window
(:func:`tse_mpc.soft_sensor.window_mask`, the ticks the online bias update uses) and fits
the coefficients by ordinary least squares:

.. math::

    \\hat\\beta = (X^T X)^{-1} X^T y, \\quad s^2 = \\frac{\\lVert y - X\\hat\\beta\\rVert^2}
    {n - 3}, \\quad \\Sigma_\\beta = s^2 (X^T X)^{-1}, \\quad
    R^2 = 1 - \\frac{\\lVert y - X\\hat\\beta\\rVert^2}{\\lVert y - \\bar y\\rVert^2},

with rows :math:`X_i = [1, \\bar r_{T,i}, \\bar r_{P,i}]` and :math:`y_i = \\ln MI_{lab,i}`
(and :math:`\\ln\\eta_{lab,i}` where the lab measured it). The viscosity's share of the MI
bias, :math:`\\kappa = d\\ln\\eta / d\\ln MI`, is the least-squares slope over the lab pairs.

Refused with a clear error: fewer than ``min_samples`` (4) usable lab samples
(:class:`~tse_ident.errors.RecordTooShortError`), a singular design (residuals that do not
vary, or vary together: :class:`~tse_ident.errors.IdentificationError`), lab melt indices
that do not vary.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import datetime as _dt
import math
from pathlib import Path
from typing import Any

import numpy as np
from tse_bringup.lab_result import LabResult
from tse_mpc.model_file import load_model_file, ModelSpec
from tse_mpc.soft_sensor import (compute_residuals, MIN_WINDOW_COVERAGE, Regression,
                                 ResidualSeries, ResidualTracker, save_soft_sensor_file,
                                 SoftSensorModel, SoftSensorSettings, window_mask)

from .errors import DataError, IdentificationError, RecordTooShortError

__all__ = ['FitSample', 'SoftSensorFit', 'fit_soft_sensor', 'fit_soft_sensor_report',
           'fit_regression', 'write_soft_sensor_file', 'MIN_SAMPLES']

#: Fewest usable lab samples a fit accepts (3 coefficients and one degree of freedom).
MIN_SAMPLES = 4
_COND_LIMIT = 1e10


@dataclass(frozen=True)
class FitSample:
    """One lab result and what the fit made of it.

    ``r_tm``/``r_pm`` are the window means of the residuals (degC, psi; NaN when skipped),
    ``ticks`` the valid ticks averaged, ``used`` whether it entered the melt-index fit and
    ``reason`` why not.
    """

    result: LabResult
    r_tm: float
    r_pm: float
    ticks: int
    used: bool
    reason: str = ''


@dataclass(frozen=True)
class SoftSensorFit:
    """The fitted model with the per-sample table and the residual series."""

    model: SoftSensorModel
    samples: tuple[FitSample, ...]
    residuals: ResidualSeries

    @property
    def used(self) -> tuple[FitSample, ...]:
        """Samples that entered the melt-index fit."""
        return tuple(s for s in self.samples if s.used)

    @property
    def skipped(self) -> tuple[FitSample, ...]:
        """Samples left out, with their reasons."""
        return tuple(s for s in self.samples if not s.used)

    def summary(self) -> str:
        """A few lines for the command line."""
        m = self.model
        lines = [f'soft sensor {m.name}: process model {m.process_model_name}, ts {m.ts:g} s, '
                 f'{len(self.used)} of {len(self.samples)} lab samples used']
        for label, reg in (('ln MI', m.melt_index), ('ln eta', m.viscosity)):
            if reg is None:
                lines.append(f'  {label}: not fitted (no viscosity in the lab results)')
                continue
            se = np.sqrt(np.diag(reg.covariance))
            terms = ', '.join(f'{n} {c:+.6g} (se {s:.3g})' for n, c, s in
                              zip(('c0', 'a_T', 'a_P'), reg.coefficients, se))
            lines.append(f'  {label}: {terms}; R^2 {reg.r_squared:.4f}, residual sigma '
                         f'{reg.residual_sigma:.4g}, {reg.samples} samples')
        if m.viscosity is not None:
            lines.append(f'  d ln eta / d ln MI {m.viscosity_per_ln_melt_index:+.4g}')
        for s in self.skipped:
            lines.append(f'  skipped [{s.result.sample_start_s:.1f}, '
                         f'{s.result.sample_end_s:.1f}] s: {s.reason}')
        return '\n'.join(lines)


def fit_regression(r_tm: Sequence[float], r_pm: Sequence[float], y: Sequence[float], *,
                   what: str = 'ln MI', min_samples: int = MIN_SAMPLES) -> Regression:
    """Least squares of ``y`` on ``[1, r_tm, r_pm]`` with covariance, sigma and R^2.

    Raises
    ------
    RecordTooShortError
        Fewer than ``min_samples`` rows.
    IdentificationError
        Singular design (condition number of the column-scaled design above 1e10) or a
        constant ``y``.
    """
    X = np.column_stack([np.ones(len(y)), np.asarray(r_tm, float), np.asarray(r_pm, float)])
    y = np.asarray(y, dtype=float)
    n = y.size
    if n < max(min_samples, 4):
        raise RecordTooShortError(f'{what}: {n} usable lab samples, at least '
                                  f'{max(min_samples, 4)} needed (3 coefficients and a '
                                  'residual)')
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(y))):
        raise DataError(f'{what}: non-finite regressors or targets')
    scale = np.linalg.norm(X, axis=0)
    if np.any(scale == 0.0):
        raise IdentificationError(f'{what}: singular design: a residual is zero in every '
                                  'sample')
    sv = np.linalg.svd(X / scale, compute_uv=False)
    cond = sv[0] / sv[-1] if sv[-1] > 0 else math.inf
    if cond > _COND_LIMIT:
        raise IdentificationError(
            f'{what}: singular design (condition number {cond:.3g}): r_T and r_P do not vary '
            'independently of each other and of the constant over the lab samples; record '
            'more material (blend) changes')
    tss = float(np.sum((y - y.mean()) ** 2))
    if tss == 0.0:
        raise IdentificationError(f'{what}: the lab values do not vary: nothing to fit')
    beta, *_ = np.linalg.lstsq(X, y, rcond=None)
    resid = y - X @ beta
    rss = float(resid @ resid)
    dof = n - 3
    s2 = rss / dof
    cov = s2 * np.linalg.inv(X.T @ X)
    cov = 0.5 * (cov + cov.T)
    return Regression(coefficients=tuple(float(b) for b in beta),
                      covariance=tuple(tuple(float(v) for v in row) for row in cov),
                      residual_sigma=math.sqrt(s2), r_squared=1.0 - rss / tss, samples=n)


def _lab_results(lab_results: Sequence[Any]) -> list[LabResult]:
    out = []
    for i, r in enumerate(lab_results):
        if isinstance(r, LabResult):
            out.append(r)
            continue
        try:
            out.append(LabResult.from_array(r))
        except (TypeError, ValueError) as exc:
            raise DataError(f'lab_results[{i}]: {exc}') from None
    return out


def fit_soft_sensor_report(t_s: Any, tm: Any, pm: Any, n: Any, f: Any,
                           lab_results: Sequence[Any], process_model: ModelSpec | str | Path,
                           ts_s: float = 1.0, *, settings: SoftSensorSettings | None = None,
                           name: str = 'soft_sensor', record: str = '',
                           description: str = '', min_samples: int = MIN_SAMPLES,
                           date: str | None = None) -> SoftSensorFit:
    """Fit the soft sensor; the model with the per-sample table (see :func:`fit_soft_sensor`).
    """
    if isinstance(process_model, ModelSpec):
        spec, source = process_model, process_model.name
    else:
        spec, source = load_model_file(process_model), str(process_model)
    labs = _lab_results(lab_results)
    ResidualTracker(spec, ts_s, settings)      # the model's signals and ts, before the record
    try:
        series = compute_residuals(t_s, tm, pm, n, f, spec, ts_s, settings)
    except ValueError as exc:
        raise DataError(f'record: {exc}') from None
    samples: list[FitSample] = []
    t_first, t_last = series.t[0] - ts_s, series.t[-1]
    for r in labs:
        a, b = r.sample_start_s, r.sample_end_s
        if math.isnan(r.melt_index_g_10min):
            samples.append(FitSample(r, math.nan, math.nan, 0, False, 'no melt index (NaN)'))
            continue
        if a < t_first - 1e-6 or b > t_last + 1e-6:
            samples.append(FitSample(r, math.nan, math.nan, 0, False,
                                     f'window outside the record [{t_first:.1f}, '
                                     f'{t_last:.1f}] s'))
            continue
        mask = window_mask(series.t, a, b, ts_s)
        good = mask & series.valid
        if not good.any() or good.sum() < MIN_WINDOW_COVERAGE * mask.sum():
            samples.append(FitSample(r, math.nan, math.nan, int(good.sum()), False,
                                     f'{int(good.sum())} of {int(mask.sum())} ticks with '
                                     'valid residuals (hold or warm-up)'))
            continue
        samples.append(FitSample(r, float(np.mean(series.r_tm[good])),
                                 float(np.mean(series.r_pm[good])), int(good.sum()), True))
    used = [s for s in samples if s.used]
    mi = fit_regression([s.r_tm for s in used], [s.r_pm for s in used],
                        [math.log(s.result.melt_index_g_10min) for s in used],
                        what='ln MI', min_samples=min_samples)
    pairs = [s for s in used if not math.isnan(s.result.viscosity_pa_s)]
    visc, kappa = None, 0.0
    if len(pairs) >= max(min_samples, 4):
        visc = fit_regression([s.r_tm for s in pairs], [s.r_pm for s in pairs],
                              [math.log(s.result.viscosity_pa_s) for s in pairs],
                              what='ln viscosity', min_samples=min_samples)
        x = np.array([math.log(s.result.melt_index_g_10min) for s in pairs])
        y = np.array([math.log(s.result.viscosity_pa_s) for s in pairs])
        var = float(np.sum((x - x.mean()) ** 2))
        kappa = float(np.sum((x - x.mean()) * (y - y.mean())) / var) if var > 0 else 0.0
    when = date or _dt.datetime.now(_dt.timezone.utc).strftime('%Y-%m-%dT%H:%M:%SZ')
    provenance = {'record': record or 'unnamed record', 'samples': mi.samples,
                  'r_squared': mi.r_squared, 'date': when,
                  'lab_results': len(labs), 'skipped': len(samples) - len(used),
                  'fitted_by': 'tse_ident.soft_sensor_fit', 'process_model': source}
    model = SoftSensorModel(
        name=name, ts=float(ts_s), process_model_name=spec.name, process_model_file=source,
        melt_index=mi, viscosity=visc, viscosity_per_ln_melt_index=kappa,
        provenance=provenance,
        description=description or f'fitted on {record or "an unnamed record"}')
    return SoftSensorFit(model, tuple(samples), series)


def fit_soft_sensor(t_s: Any, tm: Any, pm: Any, n: Any, f: Any,
                    lab_results: Sequence[Any], process_model: ModelSpec | str | Path,
                    ts_s: float = 1.0, **kwargs: Any) -> SoftSensorModel:
    """Fit the soft-sensor regressions on a record and its lab results.

    Parameters
    ----------
    t_s : array (M,)
        Sample times of the record, s (ROS time of the line, the lab windows' clock),
        strictly increasing; any rate (samples are binned onto ticks of ``ts_s``).
    tm, pm : array (M,)
        Die melt temperature (degC) and pressure (psi), raw; NaN allowed.
    n, f : array (M,)
        Measured screw speed (rpm) and feed rate (kg/h); NaN allowed.
    lab_results : sequence of LabResult or of 4-number arrays
        ``[sample_start_s, sample_end_s, melt_index_g_10min, viscosity_pa_s]``.
    process_model : ModelSpec, str or Path
        The ``tse-model/1`` process model (the MPC's, e.g. ``'thesis_ch6'``).
    ts_s : float
        Tick of the soft sensor, s (1.0).
    **kwargs
        ``settings`` (:class:`~tse_mpc.soft_sensor.SoftSensorSettings`: screening and
        warm-up as online), ``name``, ``record`` (provenance), ``description``,
        ``min_samples`` (4), ``date`` (ISO text; default now, UTC).

    Returns
    -------
    SoftSensorModel

    Raises
    ------
    DataError
        Bad record arrays or lab results.
    RecordTooShortError
        Fewer than ``min_samples`` usable lab samples.
    IdentificationError
        Singular design or constant lab values.
    """
    return fit_soft_sensor_report(t_s, tm, pm, n, f, lab_results, process_model, ts_s,
                                  **kwargs).model


def write_soft_sensor_file(model: SoftSensorModel, path: str | Path, header: str = ''
                           ) -> Path:
    """Write a ``tse-soft-sensor/1`` file (:func:`tse_mpc.soft_sensor.save_soft_sensor_file`).
    """
    return save_soft_sensor_file(model, path, header)
