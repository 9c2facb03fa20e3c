"""Preprocessing: input transforms, EWMA filter, resampling with anti-aliasing, detrending.

The thesis pipeline (sec. 4.5.5, 4.6.2, 5.4): transform the screw speed (``N**(n+1)`` for
T_m, eq. 4.5; ``N**(n-1)`` for P_m, eq. 4.7; n = 0.8), EWMA-filter the noisy output at the
raw 10 Hz (eq. 4.11), downsample to the model's sample time, remove the linear trend.
:class:`Pipeline` does these steps in that order and records what it did, so validation
and model export can repeat it.
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import numpy as np
from scipy import signal

from .errors import DataError, RecordTooShortError
from .records import IdData

__all__ = [
    'Pipeline',
    'Prepared',
    'Transform',
    'detrend',
    'downsample',
    'ewma',
    'ewma_alpha',
    'parse_transform',
    'power_law_transforms',
    'resample',
]


@dataclass(frozen=True)
class Transform:
    """Static input transform of the tse-model/1 schema.

    Attributes
    ----------
    kind : {'identity', 'power'}
    exponent : float
        For 'power': ``u = x ** exponent`` (x must be positive, e.g. rpm).
    """

    kind: str = 'identity'
    exponent: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ('identity', 'power'):
            raise ValueError(f"kind must be 'identity' or 'power', got {self.kind!r}")
        if self.kind == 'power' and not (math.isfinite(self.exponent) and self.exponent != 0):
            raise ValueError(f'exponent must be finite and non-zero, got {self.exponent!r}')
        if self.kind == 'identity' and self.exponent != 1.0:
            raise ValueError('exponent must be 1 for the identity transform')

    def apply(self, x) -> np.ndarray:
        """Transformed values; a power transform needs strictly positive ``x``."""
        x = np.asarray(x, dtype=float)
        if self.kind == 'identity':
            return x.copy()
        bad = np.flatnonzero(~(x > 0.0))
        if bad.size:
            raise DataError(f'power transform x**{self.exponent:g} needs x > 0; got '
                            f'{x.flat[bad[0]]!r} at index {bad[0]}')
        return x ** self.exponent

    def inverse(self, u) -> np.ndarray:
        u = np.asarray(u, dtype=float)
        if self.kind == 'identity':
            return u.copy()
        return u ** (1.0 / self.exponent)

    def to_schema(self) -> dict[str, Any]:
        """Mapping of tse-model/1 (``{kind: power, exponent: 1.8}``)."""
        if self.kind == 'identity':
            return {'kind': 'identity'}
        return {'kind': 'power', 'exponent': float(self.exponent)}

    @classmethod
    def from_schema(cls, d: Mapping[str, Any] | None) -> 'Transform':
        if not d:
            return cls()
        if d.get('kind') == 'power':
            return cls('power', float(d['exponent']))
        return cls(str(d.get('kind', 'identity')))

    @property
    def label(self) -> str:
        return 'identity' if self.kind == 'identity' else f'x**{self.exponent:g}'


_POWER_RE = re.compile(
    r'^\s*(?:[A-Za-z_][\w/]*)?\s*(?:\*\*|\^)\s*\(?\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)'
    r'\s*\)?\s*$')


_POWER_LAW_RE = re.compile(
    r'^\s*(?:[A-Za-z_][\w/]*)?\s*(?:\*\*|\^)\s*\(\s*n\s*([+-])\s*1\s*\)\s*$')


def parse_transform(text: str | None, n: float | None = None) -> Transform:
    """Parse ``'N**1.8'``, ``'x^-0.2'``, ``'**1.8'``, ``'power:1.8'`` or ``'identity'``.

    ``'N**(n+1)'`` and ``'N**(n-1)'`` (eq. 4.5, 4.7) take the power-law index ``n``.
    """
    if text is None or text.strip().lower() in ('', 'identity', 'none', 'id'):
        return Transform()
    t = text.strip()
    m = _POWER_LAW_RE.match(t)
    if m:
        if n is None:
            raise ValueError(f'transform {text!r} needs the power-law index n')
        tr = power_law_transforms(n)
        return tr['melt_temperature'] if m.group(1) == '+' else tr['melt_pressure']
    if t.lower().startswith('power:'):
        try:
            return Transform('power', float(t.split(':', 1)[1]))
        except ValueError:
            raise ValueError(f'cannot parse transform {text!r}') from None
    m = _POWER_RE.match(t)
    if not m:
        raise ValueError(f"cannot parse transform {text!r}: use e.g. 'N**1.8' or 'identity'")
    return Transform('power', float(m.group(1)))


def power_law_transforms(n: float = 0.8) -> dict[str, Transform]:
    """Screw-speed transforms from the power law (eq. 4.1-4.7).

    ``melt_temperature``: ``N**(n+1)`` (viscous heating, eq. 4.5); ``melt_pressure``:
    ``N**(n-1)`` (viscosity, eq. 4.7). ``n`` is the power-law index (0.8 for HDPE1).
    """
    if not (math.isfinite(n) and 0.0 < n < 2.0 and n != 1.0):
        raise ValueError(f'power-law index n must be in (0, 2) and != 1, got {n!r}')
    return {'melt_temperature': Transform('power', n + 1.0),
            'melt_pressure': Transform('power', n - 1.0)}


def ewma_alpha(ts: float, tau_f: float) -> float:
    """EWMA weight ``alpha = ts / (tau_f + ts)`` (after eq. 4.11); both in seconds."""
    if not (math.isfinite(ts) and ts > 0.0):
        raise ValueError(f'ts must be positive, got {ts!r}')
    if not (math.isfinite(tau_f) and tau_f >= 0.0):
        raise ValueError(f'tau_f must be >= 0, got {tau_f!r}')
    return ts / (tau_f + ts)


def ewma(x, alpha: float) -> np.ndarray:
    """EWMA filter ``y_f(k) = alpha y_r(k) + (1 - alpha) y_f(k-1)`` (eq. 4.11).

    Starts at ``y_f(0) = y_r(0)`` so there is no start-up transient.
    """
    if not (math.isfinite(alpha) and 0.0 < alpha <= 1.0):
        raise ValueError(f'alpha must be in (0, 1], got {alpha!r}')
    x = np.asarray(x, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f'x must be a non-empty 1-D array, got shape {x.shape}')
    if not np.all(np.isfinite(x)):
        raise DataError('ewma input has non-finite samples')
    y, _ = signal.lfilter([alpha], [1.0, alpha - 1.0], x, zi=[(1.0 - alpha) * x[0]])
    return y


def detrend(x, kind: str = 'linear') -> tuple[np.ndarray, tuple[float, float]]:
    """Remove a least-squares line (or the mean) from ``x``.

    Returns
    -------
    detrended : ndarray
    trend : (offset, slope)
        ``x = detrended + offset + slope * k`` with ``k`` the sample index.
    """
    x = np.asarray(x, dtype=float)
    if kind not in ('linear', 'constant', 'none'):
        raise ValueError(f"kind must be 'linear', 'constant' or 'none', got {kind!r}")
    if kind == 'none':
        return x.copy(), (0.0, 0.0)
    if kind == 'constant':
        m = float(np.mean(x))
        return x - m, (m, 0.0)
    k = np.arange(x.size, dtype=float)
    slope, offset = np.polyfit(k, x, 1)
    return x - (offset + slope * k), (float(offset), float(slope))


def _rate_ratio(ts_old: float, ts_new: float) -> Fraction:
    if not (math.isfinite(ts_new) and ts_new > 0.0):
        raise ValueError(f'ts must be positive, got {ts_new!r}')
    r = Fraction(ts_new / ts_old).limit_denominator(1000)
    if abs(float(r) - ts_new / ts_old) > 1e-9 * ts_new / ts_old:
        raise ValueError(f'ts ratio {ts_new}/{ts_old} is not a small rational number')
    return r


def resample(data: IdData, ts: float, *, anti_alias: bool = True) -> IdData:
    """Change the sample time of every signal.

    With ``anti_alias`` a polyphase FIR low-pass (Kaiser window, zero phase, linear edge
    padding: ``scipy.signal.resample_poly``) removes content above the new Nyquist
    frequency; without it, integer downsampling keeps every q-th sample.

    Parameters
    ----------
    data : IdData
    ts : float
        New sample time (s); the ratio to ``data.ts`` must be a rational p/q with q <= 1000.
    """
    r = _rate_ratio(data.ts, ts)
    if r == 1:
        return data
    down, up = r.numerator, r.denominator
    if not anti_alias and up != 1:
        raise ValueError('resampling to a non-integer multiple of ts needs anti_alias=True')
    out = {}
    for k, v in data.signals.items():
        if anti_alias:
            out[k] = signal.resample_poly(v, up, down, padtype='line')
        else:
            out[k] = v[::down]
    n = min(x.size for x in out.values())
    if n < 2:
        raise RecordTooShortError(f'{data.n} samples at {data.ts} s give {n} at {ts} s')
    return IdData(float(ts), {k: v[:n] for k, v in out.items()}, data.t0, data.units,
                  data.source)


def downsample(data: IdData, factor: int, *, anti_alias: bool = True) -> IdData:
    """Keep one sample in ``factor`` (after an anti-alias low-pass by default)."""
    if int(factor) != factor or factor < 1:
        raise ValueError(f'factor must be an integer >= 1, got {factor!r}')
    return resample(data, data.ts * int(factor), anti_alias=anti_alias)


@dataclass(frozen=True)
class Prepared:
    """Estimation-ready input/output (deviations) and what was removed from them.

    Attributes
    ----------
    u, y : ndarray
        Transformed, filtered, resampled, detrended input and output.
    ts, t0 : float
        Sample time and first time stamp (s).
    u_trend, y_trend : (offset, slope)
        Removed trends, in transformed input units / output units per sample.
    u_mean, y_mean : float
        Means of the transformed input and of the output before detrending; the input's
        nominal value in physical units is ``transform.inverse(u_mean)``.
    """

    u: np.ndarray
    y: np.ndarray
    ts: float
    t0: float
    u_trend: tuple[float, float]
    y_trend: tuple[float, float]
    u_mean: float
    y_mean: float


@dataclass(frozen=True)
class Pipeline:
    """The preprocessing recipe for one input/output pair.

    Attributes
    ----------
    input, output : str
        Signal names in the record.
    transform : Transform
        Applied to the input first.
    ewma_alpha_output, ewma_alpha_input : float or None
        EWMA weights (eq. 4.11) at the record's own rate; None = no filter.
    ts : float or None
        Target sample time (s); None keeps the record's.
    anti_alias : bool
    detrend : {'linear', 'constant', 'none'}
    """

    input: str
    output: str
    transform: Transform = Transform()
    ewma_alpha_output: float | None = None
    ewma_alpha_input: float | None = None
    ts: float | None = None
    anti_alias: bool = True
    detrend: str = 'linear'

    def __post_init__(self) -> None:
        for name in ('ewma_alpha_output', 'ewma_alpha_input'):
            a = getattr(self, name)
            if a is not None and not (math.isfinite(a) and 0.0 < a <= 1.0):
                raise ValueError(f'{name} must be in (0, 1], got {a!r}')
        if self.ts is not None and not (math.isfinite(self.ts) and self.ts > 0.0):
            raise ValueError(f'ts must be positive, got {self.ts!r}')
        if self.detrend not in ('linear', 'constant', 'none'):
            raise ValueError(f"detrend must be 'linear', 'constant' or 'none', "
                             f'got {self.detrend!r}')

    def run(self, data: IdData) -> Prepared:
        """Apply transform, EWMA, resampling and detrending, in this order."""
        u = self.transform.apply(data[self.input])
        y = data[self.output]
        if self.ewma_alpha_input is not None:
            u = ewma(u, self.ewma_alpha_input)
        if self.ewma_alpha_output is not None:
            y = ewma(y, self.ewma_alpha_output)
        work = IdData(data.ts, {'u': u, 'y': y}, data.t0)
        if self.ts is not None:
            work = resample(work, self.ts, anti_alias=self.anti_alias)
        ud, ut = detrend(work['u'], self.detrend)
        yd, yt = detrend(work['y'], self.detrend)
        return Prepared(u=ud, y=yd, ts=work.ts, t0=work.t0, u_trend=ut, y_trend=yt,
                        u_mean=float(np.mean(work['u'])),
                        y_mean=float(np.mean(work['y'])))

    def to_dict(self) -> dict[str, Any]:
        return {'input': self.input, 'output': self.output,
                'transform': self.transform.to_schema(),
                'ewma_alpha_output': self.ewma_alpha_output,
                'ewma_alpha_input': self.ewma_alpha_input, 'ts': self.ts,
                'anti_alias': self.anti_alias, 'detrend': self.detrend}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> 'Pipeline':
        return cls(input=str(d['input']), output=str(d['output']),
                   transform=Transform.from_schema(d.get('transform')),
                   ewma_alpha_output=d.get('ewma_alpha_output'),
                   ewma_alpha_input=d.get('ewma_alpha_input'), ts=d.get('ts'),
                   anti_alias=bool(d.get('anti_alias', True)),
                   detrend=str(d.get('detrend', 'linear')))
