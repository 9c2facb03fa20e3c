"""Prediction-error estimation of SISO polynomial models (ARX, ARMAX, OE, Box-Jenkins).

The general model (Ljung's family, MATLAB ``idpoly``) is

.. math::

    A(q) y(t) = \\frac{B(q)}{F(q)} u(t) + \\frac{C(q)}{D(q)} e(t)

with ``B`` carrying ``nk`` leading zeros. The one-step prediction error is
``e = D/C (A y - B/F u)``; the estimate minimises ``sum e(t)^2`` over ``t >= n0`` (``n0`` the
longest lag, so every regressor exists; filters start from rest). ARX is linear least
squares. ARMAX, OE and BJ use Levenberg-Marquardt on the prediction errors with the
Jacobian obtained by filtering the data (one ``scipy.signal.lfilter`` call per polynomial),
stable initial values (high-order ARX + pseudo-linear regression for ARMAX, instrumental
variables for OE, OE + Hannan-Rissanen for BJ) and, after every step, roots of ``C`` and ``F``
mirrored into the unit circle so the predictor stays stable. The LM loop is written here,
not taken from ``scipy.optimize.least_squares``, because that projection has to happen
inside the iteration. Standard errors come from ``sigma^2 (Psi^T Psi)^-1`` with ``Psi`` the
Jacobian of the one-step predictor at the optimum.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.signal import lfilter

from ._blas import single_threaded_blas
from .errors import IdentificationError, RecordTooShortError
from .polynomials import reflect_into_unit_circle

__all__ = [
    'STRUCTURES',
    'ModelOrders',
    'PemSettings',
    'PolyModel',
    'arx',
    'armax',
    'bj',
    'estimate',
    'oe',
    'one_step_prediction',
    'prediction_errors',
    'simulate',
]

STRUCTURES = ('arx', 'armax', 'oe', 'bj')
_POLY_NAMES = ('A', 'B', 'C', 'D', 'F')
# which orders each structure may use (the others must be 0)
_ALLOWED = {
    'arx': {'na'},
    'armax': {'na', 'nc'},
    'oe': {'nf'},
    'bj': {'nc', 'nd', 'nf'},
}


@dataclass(frozen=True)
class ModelOrders:
    """Structure and orders in MATLAB's sense.

    Attributes
    ----------
    structure : {'arx', 'armax', 'oe', 'bj'}
    na, nc, nd, nf : int
        Number of free coefficients of A, C, D, F (monic, so the degree).
    nb : int
        Number of B coefficients (>= 1).
    nk : int
        Input delay in samples (B's leading zeros), >= 0.
    """

    structure: str
    na: int = 0
    nb: int = 1
    nc: int = 0
    nd: int = 0
    nf: int = 0
    nk: int = 1

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise ValueError(f'structure must be one of {STRUCTURES}, got {self.structure!r}')
        for name in ('na', 'nb', 'nc', 'nd', 'nf', 'nk'):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 0:
                raise ValueError(f'{name} must be a non-negative integer, got {value!r}')
        if self.nb < 1:
            raise ValueError(f'nb must be >= 1, got {self.nb}')
        allowed = _ALLOWED[self.structure]
        for name in ('na', 'nc', 'nd', 'nf'):
            if name not in allowed and getattr(self, name) != 0:
                raise ValueError(f'{name} must be 0 for structure {self.structure!r}')

    @property
    def n_params(self) -> int:
        """Number of estimated coefficients."""
        return self.na + self.nb + self.nc + self.nd + self.nf

    @property
    def max_lag(self) -> int:
        """Longest lag of any regressor (first sample of the cost)."""
        return max(self.na, self.nk + self.nb - 1, self.nc, self.nd, self.nf)

    @property
    def label(self) -> str:
        """MATLAB-style label, e.g. ``armax(2,2,2,1)``."""
        s = self.structure
        if s == 'arx':
            nums = (self.na, self.nb, self.nk)
        elif s == 'armax':
            nums = (self.na, self.nb, self.nc, self.nk)
        elif s == 'oe':
            nums = (self.nb, self.nf, self.nk)
        else:
            nums = (self.nb, self.nc, self.nd, self.nf, self.nk)
        return f'{s}({",".join(str(n) for n in nums)})'


@dataclass(frozen=True)
class PemSettings:
    """Settings of the prediction-error search.

    Attributes
    ----------
    max_iterations : int
        Levenberg-Marquardt iterations at most.
    tolerance : float
        Stop when an accepted step lowers the loss by less than this fraction.
    init_arx_order : int
        Order of the long ARX model giving innovation estimates for the initial values.
    stability_radius : float
        Roots of C and F are kept inside this radius (< 1).
    min_samples_per_parameter : int
        Records with fewer cost samples than this times the parameter count are refused.
    """

    max_iterations: int = 100
    tolerance: float = 1e-9
    init_arx_order: int = 20
    stability_radius: float = 0.999
    min_samples_per_parameter: int = 10

    def __post_init__(self) -> None:
        if self.max_iterations < 1:
            raise ValueError(f'max_iterations must be >= 1, got {self.max_iterations}')
        if not 0.0 < self.tolerance < 1.0:
            raise ValueError(f'tolerance must be in (0, 1), got {self.tolerance}')
        if self.init_arx_order < 1:
            raise ValueError(f'init_arx_order must be >= 1, got {self.init_arx_order}')
        if not 0.5 < self.stability_radius < 1.0:
            raise ValueError(f'stability_radius must be in (0.5, 1), got {self.stability_radius}')
        if self.min_samples_per_parameter < 2:
            raise ValueError('min_samples_per_parameter must be >= 2, got '
                             f'{self.min_samples_per_parameter}')


def _jsonable(x: Any) -> Any:
    """Convert numpy scalars/arrays to plain JSON values (NaN/inf -> None)."""
    if isinstance(x, np.ndarray):
        return [_jsonable(v) for v in x.tolist()]
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    return x


def _ro(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class PolyModel:
    """An estimated (or given) polynomial model with its statistics.

    Polynomials are coefficient arrays in powers of q^-1 from q^0 (MATLAB convention:
    ``B`` has ``nk`` leading zeros; ``A``, ``C``, ``D``, ``F`` are monic). ``*_std`` hold
    the standard errors (0 for fixed coefficients). Signals are in the units of the data the
    model was fitted to (deviations, possibly transformed inputs); ``ts`` in seconds.

    Attributes
    ----------
    loss : float
        Mean squared one-step prediction error on the estimation data.
    noise_variance : float
        ``sum e^2 / (N - p)``: the innovation variance estimate.
    aic : float
        ``N ln(loss) + 2 p + N (ln(2 pi) + 1)`` (MATLAB's raw AIC).
    fpe : float
        ``loss (1 + p/N) / (1 - p/N)`` (Akaike's final prediction error).
    fit_percent, fit_one_step_percent : float or None
        Eq. 4.8 fits of the simulated (infinite horizon) and one-step-ahead outputs on the
        validation data, set by :func:`tse_ident.validation.validate`.
    """

    structure: str
    ts: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    F: np.ndarray
    A_std: np.ndarray
    B_std: np.ndarray
    C_std: np.ndarray
    D_std: np.ndarray
    F_std: np.ndarray
    nk: int
    noise_variance: float = float('nan')
    loss: float = float('nan')
    n_samples: int = 0
    aic: float = float('nan')
    fpe: float = float('nan')
    fit_percent: float | None = None
    fit_one_step_percent: float | None = None
    covariance: np.ndarray | None = None
    iterations: int = 0
    converged: bool = True
    input_name: str = 'u'
    output_name: str = 'y'
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.structure not in STRUCTURES:
            raise ValueError(f'structure must be one of {STRUCTURES}, got {self.structure!r}')
        if not (math.isfinite(self.ts) and self.ts > 0.0):
            raise ValueError(f'ts must be a positive finite number of seconds, got {self.ts!r}')
        for name in _POLY_NAMES:
            p = _ro(getattr(self, name))
            s = _ro(getattr(self, name + '_std'))
            if p.ndim != 1 or p.size == 0 or not np.all(np.isfinite(p)):
                raise ValueError(f'{name} must be a finite non-empty coefficient list')
            if s.shape != p.shape:
                raise ValueError(f'{name}_std must have the shape of {name}: {s.shape} != '
                                 f'{p.shape}')
            if name != 'B' and p[0] != 1.0:
                raise ValueError(f'{name} must be monic (start with 1), got {p[0]!r}')
            object.__setattr__(self, name, p)
            object.__setattr__(self, name + '_std', s)
        if self.nk < 0 or self.nk >= self.B.size or np.any(self.B[:self.nk] != 0.0):
            raise ValueError(f'nk={self.nk} inconsistent with B={self.B.tolist()}')
        if self.covariance is not None:
            cov = _ro(self.covariance)
            if cov.shape != (self.n_params, self.n_params):
                raise ValueError(f'covariance must be ({self.n_params}, {self.n_params}), '
                                 f'got {cov.shape}')
            object.__setattr__(self, 'covariance', cov)
        object.__setattr__(self, 'metadata', dict(self.metadata))

    # orders ---------------------------------------------------------------------------------
    @property
    def na(self) -> int:
        return self.A.size - 1

    @property
    def nb(self) -> int:
        return self.B.size - self.nk

    @property
    def nc(self) -> int:
        return self.C.size - 1

    @property
    def nd(self) -> int:
        return self.D.size - 1

    @property
    def nf(self) -> int:
        return self.F.size - 1

    @property
    def orders(self) -> ModelOrders:
        return ModelOrders(self.structure, self.na, self.nb, self.nc, self.nd, self.nf, self.nk)

    @property
    def n_params(self) -> int:
        return self.na + self.nb + self.nc + self.nd + self.nf

    @property
    def parameters(self) -> np.ndarray:
        """Free coefficients in the order a, b, c, d, f."""
        return _pack(self.A, self.B, self.C, self.D, self.F, self.nk)

    @property
    def parameter_names(self) -> tuple[str, ...]:
        names = [f'a{i}' for i in range(1, self.na + 1)]
        names += [f'b{i}' for i in range(self.nk, self.nk + self.nb)]
        names += [f'c{i}' for i in range(1, self.nc + 1)]
        names += [f'd{i}' for i in range(1, self.nd + 1)]
        names += [f'f{i}' for i in range(1, self.nf + 1)]
        return tuple(names)

    @property
    def plant(self) -> tuple[np.ndarray, np.ndarray]:
        """Deterministic part ``B / (A F)`` as (numerator, denominator) in q^-1."""
        return self.B.copy(), np.convolve(self.A, self.F)

    @property
    def noise(self) -> tuple[np.ndarray, np.ndarray]:
        """Noise part ``C / (A D)`` as (numerator, denominator) in q^-1."""
        return self.C.copy(), np.convolve(self.A, self.D)

    @property
    def label(self) -> str:
        return self.orders.label

    def replace(self, **changes) -> 'PolyModel':
        """Copy with some fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)

    # serialisation --------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain mapping with the keys of ``tse-ident fit --json``."""
        d: dict[str, Any] = {
            'structure': self.structure,
            'na': self.na, 'nb': self.nb, 'nc': self.nc, 'nd': self.nd, 'nf': self.nf,
            'nk': self.nk, 'ts': self.ts,
        }
        for name in _POLY_NAMES:
            d[name] = getattr(self, name)
        for name in _POLY_NAMES:
            d[name + '_std'] = getattr(self, name + '_std')
        d.update({
            'fit_percent': self.fit_percent,
            'fit_one_step_percent': self.fit_one_step_percent,
            'aic': self.aic,
            'fpe': self.fpe,
            'loss': self.loss,
            'noise_variance': self.noise_variance,
            'n_samples': self.n_samples,
            'iterations': self.iterations,
            'converged': self.converged,
            'input': self.input_name,
            'output': self.output_name,
            'parameter_names': list(self.parameter_names),
            'covariance': self.covariance,
            'metadata': self.metadata,
        })
        return _jsonable(d)

    def to_json(self, indent: int | None = None) -> str:
        """JSON text of :meth:`to_dict` (strict JSON: undefined numbers are ``null``)."""
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> 'PolyModel':
        """Inverse of :meth:`to_dict`; missing standard errors default to zeros."""
        try:
            polys = {n: np.asarray(d[n], dtype=float) for n in _POLY_NAMES}
        except KeyError as exc:
            raise ValueError(f'model mapping lacks polynomial {exc.args[0]!r}') from None
        stds = {}
        for n in _POLY_NAMES:
            raw = d.get(n + '_std')
            if raw is None:
                stds[n + '_std'] = np.zeros_like(polys[n])
            else:
                stds[n + '_std'] = np.array([np.nan if v is None else v for v in raw], float)

        def num(key, default=float('nan')):
            v = d.get(key)
            return default if v is None else float(v)

        cov = d.get('covariance')
        if cov is not None:
            cov = np.array([[np.nan if v is None else v for v in row] for row in cov], float)
        return cls(
            structure=str(d['structure']), ts=float(d['ts']), nk=int(d['nk']),
            **polys, **stds,
            noise_variance=num('noise_variance'), loss=num('loss'),
            n_samples=int(d.get('n_samples') or 0), aic=num('aic'), fpe=num('fpe'),
            fit_percent=None if d.get('fit_percent') is None else float(d['fit_percent']),
            fit_one_step_percent=(None if d.get('fit_one_step_percent') is None
                                  else float(d['fit_one_step_percent'])),
            covariance=cov, iterations=int(d.get('iterations') or 0),
            converged=bool(d.get('converged', True)),
            input_name=str(d.get('input', 'u')), output_name=str(d.get('output', 'y')),
            metadata=dict(d.get('metadata') or {}),
        )

    @classmethod
    def from_json(cls, text: str) -> 'PolyModel':
        return cls.from_dict(json.loads(text))

    @classmethod
    def from_polynomials(cls, structure: str, ts: float, *, A=(1.0,), B, C=(1.0,), D=(1.0,),
                         F=(1.0,), noise_variance: float = float('nan'),
                         **kwargs) -> 'PolyModel':
        """A model with given coefficients (zero standard errors), e.g. a thesis model."""
        polys = {'A': A, 'B': B, 'C': C, 'D': D, 'F': F}
        arrays = {k: np.asarray(v, dtype=float) for k, v in polys.items()}
        nz = np.flatnonzero(arrays['B'] != 0.0)
        nk = int(nz[0]) if nz.size else 0
        stds = {k + '_std': np.zeros_like(v) for k, v in arrays.items()}
        return cls(structure=structure, ts=ts, nk=nk, noise_variance=noise_variance,
                   **arrays, **stds, **kwargs)


# ---------------------------------------------------------------------------------------------
# parameter vector <-> polynomials

def _pack(A, B, C, D, F, nk) -> np.ndarray:
    return np.concatenate([A[1:], B[nk:], C[1:], D[1:], F[1:]])


def _unpack(theta: np.ndarray, o: ModelOrders):
    i = 0

    def take(n):
        nonlocal i
        part = theta[i:i + n]
        i += n
        return part

    A = np.concatenate([[1.0], take(o.na)])
    B = np.concatenate([np.zeros(o.nk), take(o.nb)])
    C = np.concatenate([[1.0], take(o.nc)])
    D = np.concatenate([[1.0], take(o.nd)])
    F = np.concatenate([[1.0], take(o.nf)])
    return A, B, C, D, F


def _lagged(x: np.ndarray, lags, n0: int) -> np.ndarray:
    """Matrix whose columns are ``x(t - k)`` for ``t = n0 .. N-1`` and each ``k`` in lags."""
    n = x.size
    lags = list(lags)
    out = np.empty((n - n0, len(lags)))
    for j, k in enumerate(lags):
        out[:, j] = x[n0 - k:n - k]
    return out


def _filt(b, a, x):
    if len(b) == 1 and len(a) == 1:
        return x * (b[0] / a[0])
    return lfilter(b, a, x)


def _errors(y, u, A, B, C, D, F, n0: int):
    """Prediction errors, the masked equation error and the plant output.

    ``w = B/F u`` (from rest), ``v = A y - w`` set to zero before ``n0`` (where its
    regressors would reach before the record), ``e = D/C v``: the predictor starts clean at
    ``n0`` instead of carrying a start-up transient through ``1/C``.
    """
    w = _filt(B, F, u)
    v = (_filt(A, [1.0], y) if A.size > 1 else y) - w
    v[:n0] = 0.0
    e = _filt(D, C, v)
    return e, v, w


def _filt_cols(b, a, x: np.ndarray) -> np.ndarray:
    if len(b) == 1 and len(a) == 1:
        return x * (b[0] / a[0])
    return lfilter(b, a, x, axis=0)


def _jacobian(y, u, e, v, w, A, B, C, D, F, o: ModelOrders, n0: int) -> np.ndarray:
    """Psi = d yhat / d theta (= -d e / d theta) by filtering, rows t >= n0.

    The a, b and f columns are the lagged regressors from ``n0`` on, filtered by ``D/C``
    from rest (one ``lfilter`` call on the whole block); the c and d columns are lagged
    ``e/C`` and ``v/C``. This is the exact derivative of :func:`_errors`.
    """
    blocks = []
    if o.na:
        blocks.append(-_filt_cols(D, C, _lagged(y, range(1, o.na + 1), n0)))
    uf = _filt([1.0], F, u)
    blocks.append(_filt_cols(D, C, _lagged(uf, range(o.nk, o.nk + o.nb), n0)))
    if o.nc:
        ef = _filt([1.0], C, e)
        blocks.append(_lagged(ef, range(1, o.nc + 1), n0))
    if o.nd:
        vf = _filt([1.0], C, v)
        blocks.append(-_lagged(vf, range(1, o.nd + 1), n0))
    if o.nf:
        wf = _filt([1.0], F, w)
        blocks.append(-_filt_cols(D, C, _lagged(wf, range(1, o.nf + 1), n0)))
    return np.hstack(blocks)


def _scaled_solve(H: np.ndarray, g: np.ndarray, lam: float) -> np.ndarray:
    d = np.sqrt(np.diag(H))
    d[d == 0.0] = 1.0
    Hs = H / np.outer(d, d)
    Hs[np.diag_indices_from(Hs)] += lam
    return np.linalg.solve(Hs, g / d) / d


def _covariance(psi: np.ndarray, sigma2: float) -> np.ndarray:
    H = psi.T @ psi
    d = np.sqrt(np.diag(H))
    if np.any(d == 0.0):
        raise IdentificationError('a parameter has no influence on the prediction errors: '
                                  'the input is not persistently exciting for these orders')
    Hs = H / np.outer(d, d)
    w = np.linalg.eigvalsh(Hs)
    if w[0] <= 1e-13 * w[-1]:
        raise IdentificationError('the information matrix is singular: input not persistently '
                                  'exciting or orders too high (pole-zero cancellation)')
    return sigma2 * np.linalg.inv(Hs) / np.outer(d, d)


def _ls(phi: np.ndarray, target: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(phi, axis=0)
    d[d == 0.0] = 1.0
    theta, *_ = np.linalg.lstsq(phi / d, target, rcond=None)
    return theta / d


# ---------------------------------------------------------------------------------------------
# initial values

def _arx_ls(y, u, na, nb, nk, n0):
    blocks = []
    if na:
        blocks.append(-_lagged(y, range(1, na + 1), n0))
    blocks.append(_lagged(u, range(nk, nk + nb), n0))
    phi = np.hstack(blocks)
    return _ls(phi, y[n0:]), phi


def _innovations(y, u, nk, order, n0):
    """Residuals of a long ARX model (zero before its first sample)."""
    n0h = max(n0, order + nk - 1, order)
    theta, phi = _arx_ls(y, u, order, order, nk, n0h)
    e = np.zeros_like(y)
    e[n0h:] = y[n0h:] - phi @ theta
    return e, n0h


def _ar_innovations(v, order):
    phi = -_lagged(v, range(1, order + 1), order)
    theta = _ls(phi, v[order:])
    e = np.zeros_like(v)
    e[order:] = v[order:] - phi @ theta
    return e


def _init_armax(y, u, o, n0, s: PemSettings):
    order = _init_order(y.size, o, s)
    ehat, n0h = _innovations(y, u, o.nk, order, n0)
    n1 = max(n0, n0h + o.nc)
    blocks = []
    if o.na:
        blocks.append(-_lagged(y, range(1, o.na + 1), n1))
    blocks.append(_lagged(u, range(o.nk, o.nk + o.nb), n1))
    blocks.append(_lagged(ehat, range(1, o.nc + 1), n1))
    theta = _ls(np.hstack(blocks), y[n1:])
    return theta


def _init_order(n, o, s):
    cap = max(o.n_params, (n - o.max_lag) // (4 * s.min_samples_per_parameter))
    return int(max(1, min(s.init_arx_order, cap)))


def _init_oe(y, u, o, n0, s: PemSettings):
    theta, _ = _arx_ls(y, u, o.nf, o.nb, o.nk, n0)
    F = reflect_into_unit_circle(np.concatenate([[1.0], theta[:o.nf]]), s.stability_radius)
    B = np.concatenate([np.zeros(o.nk), theta[o.nf:]])
    for _ in range(2):  # instrumental variables with noise-free simulated instruments
        x = lfilter(B, F, u)
        phi = np.hstack([-_lagged(y, range(1, o.nf + 1), n0),
                         _lagged(u, range(o.nk, o.nk + o.nb), n0)])
        z = np.hstack([-_lagged(x, range(1, o.nf + 1), n0),
                       _lagged(u, range(o.nk, o.nk + o.nb), n0)])
        try:
            theta = np.linalg.solve(z.T @ phi, z.T @ y[n0:])
        except np.linalg.LinAlgError:
            break
        F = reflect_into_unit_circle(np.concatenate([[1.0], theta[:o.nf]]), s.stability_radius)
        B = np.concatenate([np.zeros(o.nk), theta[o.nf:]])
    return np.concatenate([B[o.nk:], F[1:]])


def _init_arma(v, nc, nd, s: PemSettings):
    order = int(max(1, min(s.init_arx_order,
                           max(nc + nd, v.size // (4 * s.min_samples_per_parameter)))))
    ehat = _ar_innovations(v, order)
    n1 = order + max(nc, nd)
    blocks = []
    if nd:
        blocks.append(-_lagged(v, range(1, nd + 1), n1))
    if nc:
        blocks.append(_lagged(ehat, range(1, nc + 1), n1))
    theta = _ls(np.hstack(blocks), v[n1:])
    D = np.concatenate([[1.0], theta[:nd]])
    C = reflect_into_unit_circle(np.concatenate([[1.0], theta[nd:]]), s.stability_radius)
    return C, D


# ---------------------------------------------------------------------------------------------
# estimation

def _check_data(y, u, o: ModelOrders, ts: float, s: PemSettings):
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    if y.ndim != 1 or u.ndim != 1:
        raise ValueError(f'y and u must be 1-D arrays, got shapes {y.shape} and {u.shape}')
    if y.size != u.size:
        raise ValueError(f'y and u must have the same length, got {y.size} and {u.size}')
    for name, x in (('y', y), ('u', u)):
        bad = np.flatnonzero(~np.isfinite(x))
        if bad.size:
            raise ValueError(f'{name} has {bad.size} non-finite values (first at index '
                             f'{bad[0]}); clean the record before estimating')
    if not (math.isfinite(ts) and ts > 0.0):
        raise ValueError(f'ts must be a positive number of seconds, got {ts!r}')
    n_cost = y.size - o.max_lag
    need = s.min_samples_per_parameter * o.n_params
    if n_cost < need:
        raise RecordTooShortError(
            f'{o.label} needs at least {need} samples after the first {o.max_lag} '
            f'(min_samples_per_parameter={s.min_samples_per_parameter}), got {max(n_cost, 0)}')
    if np.ptp(u) == 0.0:
        raise IdentificationError('the input is constant: nothing to identify')
    return y, u


def _finish(o, ts, theta, psi, e_cost, iterations, converged, names, meta):
    A, B, C, D, F = _unpack(theta, o)
    n = e_cost.size
    p = o.n_params
    sse = float(e_cost @ e_cost)
    loss = sse / n
    sigma2 = sse / (n - p)
    cov = _covariance(psi, sigma2)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    SA, SB, SC, SD, SF = _unpack(std, o)
    SA[0] = SC[0] = SD[0] = SF[0] = 0.0
    aic = n * math.log(loss) + 2 * p + n * (math.log(2 * math.pi) + 1) if loss > 0 else -math.inf
    fpe = loss * (1 + p / n) / (1 - p / n)
    return PolyModel(
        structure=o.structure, ts=ts, A=A, B=B, C=C, D=D, F=F, A_std=SA, B_std=SB, C_std=SC,
        D_std=SD, F_std=SF, nk=o.nk, noise_variance=sigma2, loss=loss, n_samples=n,
        aic=aic, fpe=fpe, covariance=cov, iterations=iterations, converged=converged,
        input_name=names[0], output_name=names[1], metadata=meta)


def _project(theta, o: ModelOrders, radius: float) -> np.ndarray:
    A, B, C, D, F = _unpack(theta, o)
    if o.nc:
        C = reflect_into_unit_circle(C, radius)
    if o.nf:
        F = reflect_into_unit_circle(F, radius)
    return _pack(A, B, C, D, F, o.nk)


def _lm(y, u, o: ModelOrders, theta, n0, s: PemSettings):
    """Levenberg-Marquardt on the one-step prediction errors; returns theta, iters, converged."""
    theta = _project(theta, o, s.stability_radius)
    polys = _unpack(theta, o)
    e, v, w = _errors(y, u, *polys, n0)
    cost = float(e[n0:] @ e[n0:])
    lam = 1e-3
    converged = False
    it = 0
    for it in range(1, s.max_iterations + 1):
        psi = _jacobian(y, u, e, v, w, *polys, o, n0)
        g = psi.T @ e[n0:]
        H = psi.T @ psi
        accepted = False
        while lam < 1e12:
            try:
                step = _scaled_solve(H, g, lam)
            except np.linalg.LinAlgError:
                lam *= 10.0
                continue
            cand = _project(theta + step, o, s.stability_radius)
            cpolys = _unpack(cand, o)
            ce, cv, cw = _errors(y, u, *cpolys, n0)
            ccost = float(ce[n0:] @ ce[n0:])
            if math.isfinite(ccost) and ccost <= cost:
                accepted = True
                break
            lam *= 10.0
        if not accepted:
            converged = True  # no descent direction left: at a (local) minimum
            break
        decrease = (cost - ccost) / cost if cost > 0 else 0.0
        theta, polys, e, v, w, cost = cand, cpolys, ce, cv, cw, ccost
        lam = max(lam / 10.0, 1e-9)
        if decrease < s.tolerance:
            converged = True
            break
    return theta, it, converged


@single_threaded_blas
def estimate(y, u, orders: ModelOrders, ts: float = 1.0, *,
             settings: PemSettings = PemSettings(), input_name: str = 'u',
             output_name: str = 'y', metadata: Mapping[str, Any] | None = None) -> PolyModel:
    """Estimate a polynomial model by the prediction-error method.

    Parameters
    ----------
    y, u : array_like, shape (N,)
        Output and input samples on a uniform time base (deviations, e.g. detrended).
    orders : ModelOrders
        Structure and orders.
    ts : float
        Sample time (s).
    settings : PemSettings
    input_name, output_name : str
        Kept in the model for reports and model files.
    metadata : mapping, optional
        Free provenance (preprocessing, transform) stored with the model.

    Returns
    -------
    PolyModel
        Estimate with standard errors, loss, AIC and FPE on these data.

    Raises
    ------
    ValueError
        Bad arrays (shape, NaN/inf, ts).
    RecordTooShortError
        Fewer than ``min_samples_per_parameter * p`` cost samples.
    IdentificationError
        Input constant or not persistently exciting for these orders.
    """
    y, u = _check_data(y, u, orders, ts, settings)
    o = orders
    n0 = o.max_lag
    meta = dict(metadata or {})
    names = (input_name, output_name)
    if o.structure == 'arx':
        theta, phi = _arx_ls(y, u, o.na, o.nb, o.nk, n0)
        e = y[n0:] - phi @ theta
        return _finish(o, ts, theta, phi, e, 1, True, names, meta)
    if o.structure == 'armax':
        theta0 = _init_armax(y, u, o, n0, settings)
    elif o.structure == 'oe':
        theta0 = _init_oe(y, u, o, n0, settings)
    else:  # bj: OE first, then an ARMA model of its residuals
        oe_orders = ModelOrders('oe', nb=o.nb, nf=o.nf, nk=o.nk)
        th_oe = _init_oe(y, u, oe_orders, n0, settings)
        th_oe, _, _ = _lm(y, u, oe_orders, th_oe, n0, settings)
        _, B, _, _, F = _unpack(th_oe, oe_orders)
        vres = y - lfilter(B, F, u)
        C, D = _init_arma(vres[n0:], o.nc, o.nd, settings)
        theta0 = np.concatenate([B[o.nk:], C[1:], D[1:], F[1:]])
    theta, iters, conv = _lm(y, u, o, theta0, n0, settings)
    polys = _unpack(theta, o)
    e, v, w = _errors(y, u, *polys, n0)
    psi = _jacobian(y, u, e, v, w, *polys, o, n0)
    return _finish(o, ts, theta, psi, e[n0:], iters, conv, names, meta)


def arx(y, u, na: int, nb: int, nk: int = 1, ts: float = 1.0, **kwargs) -> PolyModel:
    """ARX ``A y = B u + e`` by linear least squares (see :func:`estimate`)."""
    return estimate(y, u, ModelOrders('arx', na=na, nb=nb, nk=nk), ts, **kwargs)


def armax(y, u, na: int, nb: int, nc: int, nk: int = 1, ts: float = 1.0,
          **kwargs) -> PolyModel:
    """ARMAX ``A y = B u + C e`` (see :func:`estimate`)."""
    return estimate(y, u, ModelOrders('armax', na=na, nb=nb, nc=nc, nk=nk), ts, **kwargs)


def oe(y, u, nb: int, nf: int, nk: int = 1, ts: float = 1.0, **kwargs) -> PolyModel:
    """Output error ``y = B/F u + e`` (see :func:`estimate`)."""
    return estimate(y, u, ModelOrders('oe', nb=nb, nf=nf, nk=nk), ts, **kwargs)


def bj(y, u, nb: int, nc: int, nd: int, nf: int, nk: int = 1, ts: float = 1.0,
       **kwargs) -> PolyModel:
    """Box-Jenkins ``y = B/F u + C/D e`` (see :func:`estimate`)."""
    return estimate(y, u, ModelOrders('bj', nb=nb, nc=nc, nd=nd, nf=nf, nk=nk), ts, **kwargs)


# ---------------------------------------------------------------------------------------------
# using a model

def simulate(model: PolyModel, u, e=None) -> np.ndarray:
    """Output of ``model`` for input ``u`` (and innovations ``e``), filters from rest.

    ``y = B/(A F) u + C/(A D) e``: with ``e=None`` this is the infinite-horizon simulation
    used by eq. 4.8 (MATLAB ``compare`` with horizon inf and zero initial state).
    """
    u = np.asarray(u, dtype=float)
    num, den = model.plant
    y = lfilter(num, den, u)
    if e is not None:
        cn, cd = model.noise
        y = y + lfilter(cn, cd, np.asarray(e, dtype=float))
    return y


def prediction_errors(model: PolyModel, y, u) -> np.ndarray:
    """One-step prediction errors ``e = D/C (A y - B/F u)``.

    As in the estimation, ``A y - B/F u`` is set to zero before the model's longest lag, so
    ``e`` is 0 there and carries no start-up transient.
    """
    e, _, _ = _errors(np.asarray(y, float), np.asarray(u, float), model.A, model.B, model.C,
                      model.D, model.F, model.orders.max_lag)
    return e


def one_step_prediction(model: PolyModel, y, u) -> np.ndarray:
    """One-step-ahead predicted output ``yhat(t | t-1) = y(t) - e(t)``."""
    y = np.asarray(y, float)
    return y - prediction_errors(model, y, u)
