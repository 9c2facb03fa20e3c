"""Model validation: fit (eq. 4.8), simulation vs one-step prediction, residual tests.

* :func:`fit_percent` is eq. 4.8, ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``.
* :func:`compare` simulates the model over the whole record from rest (MATLAB ``compare``
  with infinite horizon) and, separately, gives the one-step-ahead prediction; scores are
  computed on a chosen segment, but the filters always run from the start of the record, so
  scoring the second half has no initialisation error.
* :func:`residual_tests`: normalised autocorrelation of the residuals (lags 1..M) and their
  cross-correlation with the input (lags -M..M) with ``z/sqrt(N)`` bounds (99 % by
  default), and the Ljung-Box whiteness statistic
  ``Q = N (N + 2) sum_k r_k^2 / (N - k)``, chi-square with ``M - n_noise`` degrees of freedom.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal, stats

from .errors import RecordTooShortError
from .pem import PolyModel, one_step_prediction, prediction_errors, simulate

__all__ = [
    'CompareResult',
    'ResidualTests',
    'autocorrelation',
    'compare',
    'cross_correlation',
    'fit_percent',
    'ljung_box',
    'residual_tests',
    'validate',
]


def fit_percent(y, yhat) -> float:
    """Fit of eq. 4.8 in percent (100 = perfect, 0 = as good as the mean, may be < 0).

    Raises
    ------
    ValueError
        Shapes differ, values are not finite, or ``y`` is constant.
    """
    y = np.asarray(y, dtype=float)
    yhat = np.asarray(yhat, dtype=float)
    if y.shape != yhat.shape or y.ndim != 1 or y.size < 2:
        raise ValueError(f'y and yhat must be 1-D of equal length >= 2, got {y.shape}, '
                         f'{yhat.shape}')
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(yhat))):
        raise ValueError('y and yhat must be finite')
    den = np.linalg.norm(y - y.mean())
    if den == 0.0:
        raise ValueError('y is constant: the fit of eq. 4.8 is undefined')
    return float(100.0 * (1.0 - np.linalg.norm(y - yhat) / den))


@dataclass(frozen=True, eq=False)
class CompareResult:
    """Measured, simulated and one-step-predicted outputs on the scored segment."""

    y: np.ndarray
    y_sim: np.ndarray
    y_one_step: np.ndarray
    fit_percent: float
    fit_one_step_percent: float
    start: int
    stop: int


def compare(model: PolyModel, y, u, *, start: int = 0, stop: int | None = None
            ) -> CompareResult:
    """Infinite-horizon and one-step fits of ``model`` on samples ``start:stop``.

    The model runs over ``y[:stop]``, ``u[:stop]`` from rest; only the segment is scored.
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    stop = y.size if stop is None else stop
    if y.shape != u.shape or y.ndim != 1:
        raise ValueError(f'y and u must be 1-D of equal length, got {y.shape}, {u.shape}')
    if not 0 <= start < stop <= y.size or stop - start < 2:
        raise ValueError(f'segment [{start}, {stop}) invalid for {y.size} samples')
    ys = simulate(model, u[:stop])
    y1 = one_step_prediction(model, y[:stop], u[:stop])
    seg = slice(start, stop)
    return CompareResult(y[seg], ys[seg], y1[seg], fit_percent(y[seg], ys[seg]),
                         fit_percent(y[seg], y1[seg]), start, stop)


def validate(model: PolyModel, y, u, *, start: int = 0, stop: int | None = None
             ) -> PolyModel:
    """The model with ``fit_percent`` and ``fit_one_step_percent`` on ``y[start:stop]``."""
    c = compare(model, y, u, start=start, stop=stop)
    meta = dict(model.metadata)
    meta['validation'] = {'start': c.start, 'stop': c.stop, 'n': c.stop - c.start}
    return model.replace(fit_percent=c.fit_percent, fit_one_step_percent=c.fit_one_step_percent,
                         metadata=meta)


def autocorrelation(x, max_lag: int) -> np.ndarray:
    """Normalised autocorrelation ``r(k) = R(k)/R(0)`` for ``k = 0..max_lag`` (biased R)."""
    x = np.asarray(x, dtype=float)
    x = x - x.mean()
    n = x.size
    if max_lag >= n:
        raise RecordTooShortError(f'max_lag {max_lag} needs more than {n} samples')
    full = signal.correlate(x, x, mode='full', method='fft')[n - 1:n + max_lag]
    if full[0] == 0.0:
        raise ValueError('constant signal has no autocorrelation')
    return full / full[0]


def cross_correlation(x, z, max_lag: int) -> np.ndarray:
    """Normalised ``r_xz(k) = R_xz(k) / sqrt(R_x(0) R_z(0))`` for ``k = -max_lag..max_lag``.

    ``R_xz(k) = 1/N sum x(t + k) z(t)``: positive ``k`` means ``x`` after ``z``.
    """
    x = np.asarray(x, dtype=float) - np.mean(x)
    z = np.asarray(z, dtype=float) - np.mean(z)
    n = x.size
    if z.size != n:
        raise ValueError('x and z must have equal length')
    if max_lag >= n:
        raise RecordTooShortError(f'max_lag {max_lag} needs more than {n} samples')
    full = signal.correlate(x, z, mode='full', method='fft')[n - 1 - max_lag:n + max_lag]
    scale = math.sqrt(float(x @ x) * float(z @ z))
    if scale == 0.0:
        raise ValueError('constant signal has no cross-correlation')
    return full / scale


def ljung_box(e, max_lag: int = 25, n_params: int = 0) -> tuple[float, int, float]:
    """Ljung-Box statistic of ``e``: ``(Q, degrees of freedom, p-value)``.

    Parameters
    ----------
    e : array_like
        Residuals.
    max_lag : int
        Lags 1..max_lag enter the statistic.
    n_params : int
        Fitted noise-model parameters subtracted from the degrees of freedom.
    """
    e = np.asarray(e, dtype=float)
    n = e.size
    dof = max_lag - n_params
    if dof < 1:
        raise ValueError(f'max_lag={max_lag} leaves no degrees of freedom after {n_params}')
    r = autocorrelation(e, max_lag)[1:]
    k = np.arange(1, max_lag + 1)
    q = float(n * (n + 2) * np.sum(r ** 2 / (n - k)))
    return q, dof, float(stats.chi2.sf(q, dof))


@dataclass(frozen=True, eq=False)
class ResidualTests:
    """Residual analysis as in thesis Fig. 4.11/4.12.

    Attributes
    ----------
    acf_lags, acf : ndarray
        Lags 0..M and the residual autocorrelation (acf[0] = 1).
    ccf_lags, ccf : ndarray
        Lags -M..M and the residual-input cross-correlation (residual after input).
    bound : float
        ``z / sqrt(N)`` at the chosen confidence.
    q, dof, p_value : float, int, float
        Ljung-Box whiteness test.
    alpha : float
        Significance level (1 - confidence).
    """

    acf_lags: np.ndarray
    acf: np.ndarray
    ccf_lags: np.ndarray
    ccf: np.ndarray
    bound: float
    q: float
    dof: int
    p_value: float
    alpha: float

    @property
    def white(self) -> bool:
        """Whiteness not rejected at level ``alpha``."""
        return self.p_value >= self.alpha

    @property
    def acf_outside(self) -> int:
        """Number of lags 1..M outside the bound."""
        return int(np.sum(np.abs(self.acf[1:]) > self.bound))

    @property
    def ccf_outside(self) -> int:
        """Number of lags -M..M of the cross-correlation outside the bound."""
        return int(np.sum(np.abs(self.ccf) > self.bound))

    @property
    def independent(self) -> bool:
        """No cross-correlation lag outside the bound."""
        return self.ccf_outside == 0


def residual_tests(model: PolyModel, y, u, *, max_lag: int = 25, confidence: float = 0.99,
                   start: int = 0, stop: int | None = None) -> ResidualTests:
    """Autocorrelation, input cross-correlation and Ljung-Box test of the residuals.

    The residuals are the one-step prediction errors over the record (filters from rest),
    scored on ``start:stop`` after dropping the model's longest lag at the record start.
    """
    if not 0.5 < confidence < 1.0:
        raise ValueError(f'confidence must be in (0.5, 1), got {confidence!r}')
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    stop = y.size if stop is None else stop
    e = prediction_errors(model, y[:stop], u[:stop])
    first = max(start, model.orders.max_lag)
    e, us = e[first:stop], u[first:stop]
    if e.size <= 2 * max_lag:
        raise RecordTooShortError(f'{e.size} residuals for max_lag={max_lag}')
    n = e.size
    acf = autocorrelation(e, max_lag)
    ccf = cross_correlation(e, us, max_lag)
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    q, dof, p = ljung_box(e, max_lag, n_params=model.nc + model.nd)
    return ResidualTests(np.arange(max_lag + 1), acf, np.arange(-max_lag, max_lag + 1), ccf,
                         z / math.sqrt(n), q, dof, p, 1.0 - confidence)
