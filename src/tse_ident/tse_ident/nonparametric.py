"""Non-parametric estimates: impulse response by correlation analysis, spectral analysis.

:func:`impulse_response` follows MATLAB ``cra`` (thesis sec. 4.6.3): the input is
prewhitened by an AR filter ``L(q)`` fitted to it, the same filter is applied to the
output, and ``g(k) = R_{y_f u_f}(k) / R_{u_f}(0)``. The 99 % band is
``z * sqrt(var(y_f) / (N var(u_f)))`` (no relation at that lag). The first lag outside it
is the delay hint; the order hint is the numerical rank of the Hankel matrix of the
significant coefficients, against the spectral-norm bound of a noise matrix.

:func:`spectral_analysis` follows ``spa`` (sec. 4.6.4): Blackman-Tukey estimates with a
Hann lag window of width ``M``, spectra ``Phi_u``, ``Phi_y``, cross spectrum ``Phi_yu``,
frequency response ``G = Phi_yu / Phi_u`` and noise spectrum
``Phi_v = Phi_y - |Phi_yu|^2 / Phi_u``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import signal, stats

from ._blas import single_threaded_blas
from .errors import RecordTooShortError

__all__ = [
    'ImpulseEstimate',
    'SpectralEstimate',
    'impulse_response',
    'spectral_analysis',
]


def _check_pair(y, u):
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    if y.ndim != 1 or y.shape != u.shape:
        raise ValueError(f'y and u must be 1-D of equal length, got {y.shape} and {u.shape}')
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(u))):
        raise ValueError('y and u must be finite')
    return y, u


def _xcov(x: np.ndarray, z: np.ndarray, max_lag: int) -> np.ndarray:
    """``R_xz(tau) = 1/N sum_t x(t + tau) z(t)`` for ``tau = -max_lag .. max_lag``."""
    n = x.size
    full = signal.correlate(x, z, mode='full', method='fft') / n
    mid = n - 1
    return full[mid - max_lag: mid + max_lag + 1]


@dataclass(frozen=True, eq=False)
class ImpulseEstimate:
    """Correlation-analysis impulse response.

    Attributes
    ----------
    lags : ndarray of int
        0 .. n_lags.
    g : ndarray
        Impulse-response coefficients (output units per input unit per sample).
    bound : float
        Half-width of the confidence band (same units as ``g``).
    confidence : float
    first_significant_lag : int or None
        Delay hint (samples): the first lag with ``|g| > bound``.
    order_hint : int
        Estimated order from the Hankel rank of the coefficients from the delay on.
    ts : float
    """

    lags: np.ndarray
    g: np.ndarray
    bound: float
    confidence: float
    first_significant_lag: int | None
    order_hint: int
    ts: float

    @property
    def significant(self) -> np.ndarray:
        return np.abs(self.g) > self.bound


def _ar_fit(u: np.ndarray, order: int) -> np.ndarray:
    n = u.size
    phi = np.column_stack([u[order - k:n - k] for k in range(1, order + 1)])
    a, *_ = np.linalg.lstsq(phi, u[order:], rcond=None)
    return np.concatenate([[1.0], -a])


def _hankel_order(g: np.ndarray, sigma: float, max_order: int) -> int:
    m = g.size
    rows = min(max_order + 1, (m + 1) // 2)
    if rows < 1:
        return 0
    cols = m - rows + 1
    h = np.array([g[i:i + cols] for i in range(rows)])
    s = np.linalg.svd(h, compute_uv=False)
    threshold = sigma * (math.sqrt(rows) + math.sqrt(cols))
    return int(np.sum(s > threshold))


@single_threaded_blas
def impulse_response(y, u, ts: float = 1.0, *, n_lags: int = 30, prewhiten_order: int = 10,
                     confidence: float = 0.99, max_order: int = 6) -> ImpulseEstimate:
    """Impulse response by correlation analysis with prewhitening (MATLAB ``cra``).

    Parameters
    ----------
    y, u : array_like, shape (N,)
        Detrended output and input on one time base.
    ts : float
        Sample time (s), kept for plots.
    n_lags : int
        Coefficients 0..n_lags are estimated.
    prewhiten_order : int
        Order of the AR prewhitening filter (0: none).
    confidence : float
        Confidence of the band (0.99 as in the thesis).
    max_order : int
        Largest order the hint may report.

    Raises
    ------
    RecordTooShortError
        ``N`` below ``max(4 n_lags, 10 prewhiten_order, 20)``.
    """
    y, u = _check_pair(y, u)
    if n_lags < 1 or prewhiten_order < 0:
        raise ValueError(f'n_lags must be >= 1 and prewhiten_order >= 0, got {n_lags}, '
                         f'{prewhiten_order}')
    if not 0.5 < confidence < 1.0:
        raise ValueError(f'confidence must be in (0.5, 1), got {confidence!r}')
    need = max(4 * n_lags, 10 * prewhiten_order, 20)
    if y.size < need:
        raise RecordTooShortError(f'impulse_response needs at least {need} samples, got {y.size}')
    y = y - y.mean()
    u = u - u.mean()
    if prewhiten_order:
        L = _ar_fit(u, prewhiten_order)
        uf = signal.lfilter(L, [1.0], u)[prewhiten_order:]
        yf = signal.lfilter(L, [1.0], y)[prewhiten_order:]
    else:
        uf, yf = u, y
    n = uf.size
    ru0 = float(uf @ uf) / n
    if ru0 == 0.0:
        raise ValueError('u is constant: no impulse response can be estimated')
    ryu = _xcov(yf, uf, n_lags)[n_lags:]
    g = ryu / ru0
    z = float(stats.norm.ppf(0.5 + confidence / 2.0))
    sigma = math.sqrt(float(yf @ yf) / n / ru0 / n)
    bound = z * sigma
    sig = np.flatnonzero(np.abs(g) > bound)
    first = int(sig[0]) if sig.size else None
    order = _hankel_order(g[first:], sigma, max_order) if first is not None else 0
    return ImpulseEstimate(np.arange(n_lags + 1), g, bound, confidence, first, order, ts)


@dataclass(frozen=True, eq=False)
class SpectralEstimate:
    """Blackman-Tukey spectral estimates (two-sided densities times ts, as MATLAB ``spa``).

    Attributes
    ----------
    omega : ndarray
        Frequencies (rad/s), ``(1..n)/n * pi/ts``.
    phi_u, phi_y : ndarray
        Auto spectra (units^2 * s / rad up to MATLAB's scaling: ``ts * sum R W e^{-iwt}``).
    phi_yu : ndarray, complex
        Cross spectrum.
    G : ndarray, complex
        Frequency-response estimate ``Phi_yu / Phi_u``.
    phi_v : ndarray
        Noise spectrum ``Phi_y - |Phi_yu|^2 / Phi_u`` (clipped at 0).
    coherence : ndarray
        ``|Phi_yu|^2 / (Phi_u Phi_y)``.
    window : int
        Lag-window width M.
    """

    omega: np.ndarray
    phi_u: np.ndarray
    phi_y: np.ndarray
    phi_yu: np.ndarray
    G: np.ndarray
    phi_v: np.ndarray
    coherence: np.ndarray
    window: int
    ts: float


def _bt(r: np.ndarray, w: np.ndarray, omega: np.ndarray, ts: float, m: int) -> np.ndarray:
    tau = np.arange(-m, m + 1)
    kern = np.exp(-1j * np.outer(omega * ts, tau))
    return ts * (kern @ (r * w))


@single_threaded_blas
def spectral_analysis(y, u, ts: float = 1.0, *, window: int | None = None,
                      n_freq: int = 128) -> SpectralEstimate:
    """Spectra and frequency response by Blackman-Tukey with a Hann lag window (``spa``).

    Parameters
    ----------
    y, u : array_like, shape (N,)
        Output and input (means are removed).
    ts : float
        Sample time (s).
    window : int, optional
        Lag-window width M (default ``min(N // 10, 30)``, MATLAB's default).
    n_freq : int
        Number of frequencies in ``(0, pi/ts]``.
    """
    y, u = _check_pair(y, u)
    n = y.size
    m = min(n // 10, 30) if window is None else int(window)
    if m < 2 or m >= n:
        raise RecordTooShortError(f'lag window {m} needs 2 <= M < N={n}')
    if not (math.isfinite(ts) and ts > 0.0):
        raise ValueError(f'ts must be positive, got {ts!r}')
    y = y - y.mean()
    u = u - u.mean()
    tau = np.arange(-m, m + 1)
    w = 0.5 * (1.0 + np.cos(np.pi * tau / m))
    omega = np.arange(1, n_freq + 1) / n_freq * np.pi / ts
    phi_u = np.real(_bt(_xcov(u, u, m), w, omega, ts, m))
    phi_y = np.real(_bt(_xcov(y, y, m), w, omega, ts, m))
    phi_yu = _bt(_xcov(y, u, m), w, omega, ts, m)
    with np.errstate(divide='ignore', invalid='ignore'):
        G = phi_yu / phi_u
        phi_v = np.clip(phi_y - np.abs(phi_yu) ** 2 / phi_u, 0.0, None)
        coh = np.abs(phi_yu) ** 2 / (phi_u * phi_y)
    return SpectralEstimate(omega, phi_u, phi_y, phi_yu, G, phi_v, coh, m, ts)
