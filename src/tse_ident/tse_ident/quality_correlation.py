"""Steady-state correlation of product quality with the process outputs (thesis sec. 4.4-4.6).

The thesis took 20 containers of 50 s of extrudate from blend runs (30, 50, 70 % HDPE1 in
HDPE2; barrel 200 degC, 150 rpm, 5 kg/h), measured their melt index (MI) and, for some, the
viscosity at 48 s^-1, and plotted MI and viscosity against six process outputs on log-log
axes (Fig. 4.3, 4.4). Outputs that correlate (die melt pressure, both melt temperatures)
became the candidate controlled variables; location A/B pressures and torque were too noisy.

This module makes that selection a computation:

1. :func:`window_samples` - for each lab result the mean and standard deviation of every
   output over its sample window ``[start, end]`` (and the mean blend, to group samples);
   windows with too few samples or with NaN are dropped and reported;
2. :func:`loglog_fit` - the ordinary least-squares line ``ln y = a + b ln x`` with the
   slope's standard error, its confidence interval (Student t), R^2 and p-value;
3. :func:`correlate` - per output the fit against MI and against viscosity, the
   within-window variability per blend group and the ranked recommendation: an output is a
   controlled-variable candidate when its MI slope's confidence interval excludes 0,
   ``R^2 >= r2_min`` and the change of the fitted output over the sampled MI range is at
   least ``snr_min`` times the output's noise inside a window (the thesis's "too noisy": a
   quality change a controller cannot see in the signal is no use to it, however well the
   window means line up); candidates are ranked by R^2, ties by |t|.

Pure numerics: numpy and scipy only, no ROS, no plotting.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy import stats
from tse_bringup.lab_result import LabResult

from .errors import DataError, RecordTooShortError

__all__ = [
    'BLEND_CHANNEL',
    'DEFAULT_BLEND_STEP',
    'DEFAULT_CHANNELS',
    'DEFAULT_CONFIDENCE',
    'DEFAULT_MIN_SAMPLES',
    'DEFAULT_R2_MIN',
    'DEFAULT_SNR_MIN',
    'CorrelationResult',
    'DroppedWindow',
    'GroupVariability',
    'LabSample',
    'LogLogFit',
    'OutputCorrelation',
    'SampleTable',
    'Trace',
    'WindowStat',
    'blend_group',
    'correlate',
    'loglog_fit',
    'rank_outputs',
    'window_samples',
]

#: The six outputs of Fig. 4.3/4.4, in the thesis's order.
DEFAULT_CHANNELS = ('die/melt_pressure', 'die/melt_temperature', 'zone_a/melt_temperature',
                    'zone_a/melt_pressure', 'zone_b/melt_pressure', 'drive/torque')
#: Measured blend (mass fraction HDPE1) used to group the samples.
BLEND_CHANNEL = 'feeder/blend'
#: Smallest R^2 of a candidate. Assumption: the thesis names no number; 0.5 means the MI
#: explains at least half of the variance of the log output between samples.
DEFAULT_R2_MIN = 0.5
#: Smallest change-to-noise ratio of a candidate: the fitted output's change between the
#: smallest and the largest sampled MI over the root-mean-square within-window standard
#: deviation. Assumption: the thesis names no number; 1 means the grade change moves the
#: output by at least one standard deviation of what the sensor shows inside a container's
#: window. Window means of 500 samples can line up with the MI (or with a slow disturbance
#: that happens to follow the run order) far below that: R^2 alone does not see the noise.
DEFAULT_SNR_MIN = 1.0
#: Confidence level of the slope intervals.
DEFAULT_CONFIDENCE = 0.95
#: Fewest samples of an output inside a sample window. Assumption: the thesis's 50 s windows
#: at 10 Hz hold 500; 10 still gives a usable mean and standard deviation.
DEFAULT_MIN_SAMPLES = 10
#: Blend groups are the mean blend rounded to this step (mass fraction). Assumption: 0.05
#: separates the thesis's 30/50/70 % and absorbs the feeder's blend noise.
DEFAULT_BLEND_STEP = 0.05

_RTOL_CONSTANT = 1e-12


def _ro(x) -> np.ndarray:
    a = np.array(x, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Trace:
    """One recorded output: time stamps (s, non-decreasing; equal stamps allowed) and values.

    Any object with ``t`` and ``values`` arrays (e.g. :class:`tse_ident.records.Series`)
    can stand in for it.
    """

    name: str
    t: np.ndarray
    values: np.ndarray

    def __post_init__(self) -> None:
        t, v = _ro(self.t), _ro(self.values)
        if t.ndim != 1 or v.shape != t.shape:
            raise DataError(f'{self.name}: time and values must be 1-D of equal length, got '
                            f'{t.shape} and {v.shape}')
        if not np.all(np.isfinite(t)):
            raise DataError(f'{self.name}: time stamps must be finite')
        if np.any(np.diff(t) < 0.0):
            i = int(np.flatnonzero(np.diff(t) < 0.0)[0])
            raise DataError(f'{self.name}: time goes back at sample {i + 1} '
                            f'({t[i]:.9g} s -> {t[i + 1]:.9g} s)')
        object.__setattr__(self, 't', t)
        object.__setattr__(self, 'values', v)


# ---------------------------------------------------------------------------------------------
# window statistics

@dataclass(frozen=True)
class WindowStat:
    """An output over one sample window.

    Attributes
    ----------
    mean : float
        :math:`\\bar y = \\frac1m \\sum_{t_i \\in [t_s, t_e]} y_i` (unit of the output).
    std : float
        Sample standard deviation :math:`\\sqrt{\\sum (y_i - \\bar y)^2 / (m - 1)}`: the
        within-window variability (noise, flight passing).
    n : int
        Samples :math:`m` in the window (stamps ``start <= t <= end``).
    """

    mean: float
    std: float
    n: int

    def __post_init__(self) -> None:
        if not (math.isfinite(self.mean) and math.isfinite(self.std) and self.std >= 0.0
                and self.n >= 1):
            raise ValueError(f'window statistics mean={self.mean!r}, std={self.std!r}, '
                             f'n={self.n!r}: need finite values, std >= 0, n >= 1')


@dataclass(frozen=True)
class DroppedWindow:
    """An (lab result, output) pair left out of the analysis, and why.

    ``sample`` is the index into the lab results given to :func:`window_samples`.
    """

    sample: int
    channel: str
    reason: str

    def to_dict(self) -> dict[str, object]:
        return {'sample': self.sample, 'channel': self.channel, 'reason': self.reason}


def blend_group(blend: float, step: float = DEFAULT_BLEND_STEP) -> str | None:
    """Label of the blend group of a mean blend (mass fraction HDPE1), e.g. ``'30 %'``.

    The blend is rounded to ``step``; None when it is not finite (no blend recorded).
    """
    if not (math.isfinite(step) and step > 0.0):
        raise ValueError(f'blend step must be a positive fraction, got {step!r}')
    if not math.isfinite(blend):
        return None
    pct = round(round(blend / step) * step * 100.0, 6)
    return f'{pct:g} %'


@dataclass(frozen=True)
class LabSample:
    """One lab result with the outputs over its window.

    Attributes
    ----------
    index : int
        Position in the lab results given to :func:`window_samples`.
    result : LabResult
    source : int
        Index of the record (bag) the window was read from (-1: none covered it).
    blend : float
        Mean measured blend over the window (mass fraction HDPE1; NaN: not recorded).
    group : str or None
        :func:`blend_group` of ``blend``.
    stats : mapping of str to WindowStat
        The outputs whose window was kept.
    """

    index: int
    result: LabResult
    source: int
    blend: float
    group: str | None
    stats: Mapping[str, WindowStat]

    def to_dict(self) -> dict[str, object]:
        r = self.result
        return {'index': self.index, 'sample_start_s': r.sample_start_s,
                'sample_end_s': r.sample_end_s,
                'melt_index_g_10min': _json_float(r.melt_index_g_10min),
                'viscosity_pa_s': _json_float(r.viscosity_pa_s), 'source': self.source,
                'blend': _json_float(self.blend), 'group': self.group,
                'outputs': {k: {'mean': s.mean, 'std': s.std, 'n': s.n}
                            for k, s in self.stats.items()}}


@dataclass(frozen=True)
class SampleTable:
    """Every lab result with its window statistics (what :func:`correlate` analyses).

    Attributes
    ----------
    channels : tuple of str
        The outputs asked for, in order.
    samples : tuple of LabSample
    dropped : tuple of DroppedWindow
        Windows left out, with the reason.
    min_samples : int
        Fewest samples a kept window has.
    blend_step : float
        Rounding of the blend groups.
    """

    channels: tuple[str, ...]
    samples: tuple[LabSample, ...]
    dropped: tuple[DroppedWindow, ...] = ()
    min_samples: int = DEFAULT_MIN_SAMPLES
    blend_step: float = DEFAULT_BLEND_STEP

    def __post_init__(self) -> None:
        if not self.channels or len(set(self.channels)) != len(self.channels):
            raise ValueError(f'channels must be distinct and not empty, got '
                             f'{list(self.channels)}')
        for s in self.samples:
            extra = set(s.stats) - set(self.channels)
            if extra:
                raise ValueError(f'lab result {s.index}: statistics of {sorted(extra)}, '
                                 f'which are not among the channels {list(self.channels)}')

    @property
    def groups(self) -> tuple[str | None, ...]:
        """Blend groups present, by increasing blend (None, no blend, last)."""
        keyed = {s.group: s.blend for s in self.samples}
        known = sorted((g for g in keyed if g is not None),
                       key=lambda g: float(g.split()[0]))
        return tuple(known) + ((None,) if None in keyed else ())


def _covering(source: Mapping[str, object], channel: str, a: float, b: float) -> bool:
    tr = source.get(channel)
    if tr is None:
        return False
    t = np.asarray(tr.t)
    return t.size > 0 and t[0] <= a and t[-1] >= b


def _pick(sources: Sequence[Mapping[str, object]], home: int, channel: str,
          a: float, b: float) -> tuple[int, str | None]:
    """Record index whose ``channel`` spans [a, b]: the home one, else the only other."""
    if 0 <= home < len(sources) and _covering(sources[home], channel, a, b):
        return home, None
    others = [i for i, s in enumerate(sources) if i != home and _covering(s, channel, a, b)]
    if len(others) == 1:
        return others[0], None
    if not others:
        return -1, f'no record spans the window [{a:.6g}, {b:.6g}] s'
    return -1, (f'window [{a:.6g}, {b:.6g}] s is spanned by records {others}, none of them '
                "the lab result's own")


def _window(tr, a: float, b: float) -> np.ndarray:
    t = np.asarray(tr.t)
    lo = int(np.searchsorted(t, a, side='left'))
    hi = int(np.searchsorted(t, b, side='right'))
    return np.asarray(tr.values, dtype=float)[lo:hi]


def window_samples(lab: Sequence[LabResult], sources: Mapping[str, object] | Sequence[
        Mapping[str, object]], *, channels: Sequence[str] = DEFAULT_CHANNELS,
        home: Sequence[int] | None = None, blend_channel: str | None = BLEND_CHANNEL,
        min_samples: int = DEFAULT_MIN_SAMPLES,
        blend_step: float = DEFAULT_BLEND_STEP) -> SampleTable:
    """Mean and standard deviation of each output over each lab result's sample window.

    Parameters
    ----------
    lab : sequence of LabResult
        The lab results; their windows are in the records' time (s).
    sources : mapping of str to Trace, or a sequence of them
        The recorded outputs, one mapping per record (bag), keyed by channel name.
    channels : sequence of str
        Outputs to take (keys of ``sources``).
    home : sequence of int, optional
        Per lab result, the record it was read from (default 0 for all). A window is taken
        from its home record when that record spans it (first stamp <= start, last stamp
        >= end), else from the one other record that does: a recording split into two bags
        works, two runs that both start at t = 0 do not mix.
    blend_channel : str or None
        Channel of the measured blend; its window mean groups the samples (``None`` or a
        channel that is absent: no groups).
    min_samples : int
        Fewest samples (``start <= t <= end``) a kept window holds, >= 2.
    blend_step : float
        Rounding of the blend groups (:func:`blend_group`).

    Returns
    -------
    SampleTable
        A window of an output is dropped (and listed with the reason) when no record spans
        it, when it holds fewer than ``min_samples`` samples, or when a sample in it is NaN
        or infinite. The lab result itself stays for its other outputs.

    Raises
    ------
    ValueError
        ``min_samples`` < 2, ``blend_step`` not positive, a ``home`` of the wrong length,
        no channels.

    Notes
    -----
    Over the :math:`m` samples :math:`y_i` with :math:`t_s \\le t_i \\le t_e`:

    .. math:: \\bar y = \\frac1m \\sum_i y_i, \\qquad
              s = \\sqrt{\\frac{1}{m-1} \\sum_i (y_i - \\bar y)^2}
    """
    if isinstance(min_samples, bool) or not isinstance(min_samples, (int, np.integer)) \
            or min_samples < 2:
        raise ValueError(f'min_samples must be an integer >= 2, got {min_samples!r}')
    blend_group(0.5, blend_step)      # validates the step
    channels = tuple(channels)
    if not channels:
        raise ValueError('no output channels to analyse')
    if len(set(channels)) != len(channels):
        raise ValueError(f'channels repeat: {list(channels)}')
    srcs = [sources] if isinstance(sources, Mapping) else list(sources)
    if home is None:
        home = [0] * len(lab)
    home = list(home)
    if len(home) != len(lab):
        raise ValueError(f'home has {len(home)} entries for {len(lab)} lab results')
    samples: list[LabSample] = []
    dropped: list[DroppedWindow] = []
    for k, res in enumerate(lab):
        a, b = res.sample_start_s, res.sample_end_s
        kept: dict[str, WindowStat] = {}
        src_used = -1
        for ch in channels:
            src, why = _pick(srcs, home[k], ch, a, b)
            if why is not None:
                dropped.append(DroppedWindow(k, ch, why))
                continue
            y = _window(srcs[src][ch], a, b)
            bad = int(np.count_nonzero(~np.isfinite(y)))
            if y.size < min_samples:
                dropped.append(DroppedWindow(
                    k, ch, f'{y.size} samples in [{a:.6g}, {b:.6g}] s, need >= {min_samples}'))
                continue
            if bad:
                dropped.append(DroppedWindow(
                    k, ch, f'{bad} of {y.size} samples in [{a:.6g}, {b:.6g}] s are NaN/inf'))
                continue
            kept[ch] = WindowStat(float(np.mean(y)), float(np.std(y, ddof=1)), int(y.size))
            src_used = src if src_used < 0 else src_used
        blend = math.nan
        if blend_channel is not None:
            src, why = _pick(srcs, home[k], blend_channel, a, b)
            if why is None:
                yb = _window(srcs[src][blend_channel], a, b)
                yb = yb[np.isfinite(yb)]
                if yb.size:
                    blend = float(np.mean(yb))
        samples.append(LabSample(k, res, src_used, blend, blend_group(blend, blend_step),
                                 kept))
    return SampleTable(channels, tuple(samples), tuple(dropped), int(min_samples),
                       float(blend_step))


# ---------------------------------------------------------------------------------------------
# log-log regression

def _json_float(x: float) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(frozen=True)
class LogLogFit:
    """Ordinary least squares of :math:`\\ln y = a + b \\ln x`.

    Attributes
    ----------
    n : int
        Samples.
    intercept, intercept_se : float
        :math:`a` and its standard error.
    slope, slope_se : float
        :math:`b` (the exponent of :math:`y \\propto x^b`) and its standard error.
    slope_ci : (float, float)
        Confidence interval of :math:`b` at ``confidence``.
    t_value : float
        :math:`b / \\mathrm{se}(b)` (inf for a perfect fit, 0 for a constant ``y``).
    p_value : float
        Two-sided p-value of :math:`b = 0` (Student t, :math:`n - 2` degrees of freedom).
    r2 : float
        Coefficient of determination of the log-log line, 0..1.
    confidence : float
        Level of ``slope_ci``.
    x_range : (float, float)
        Smallest and largest ``x`` (for drawing the line).
    """

    n: int
    intercept: float
    intercept_se: float
    slope: float
    slope_se: float
    slope_ci: tuple[float, float]
    t_value: float
    p_value: float
    r2: float
    confidence: float = DEFAULT_CONFIDENCE
    x_range: tuple[float, float] = (math.nan, math.nan)

    def __post_init__(self) -> None:
        if self.n < 3:
            raise ValueError(f'a log-log fit needs n >= 3, got {self.n}')
        if not 0.0 < self.confidence < 1.0:
            raise ValueError(f'confidence must be in (0, 1), got {self.confidence!r}')
        lo, hi = self.slope_ci
        if not lo <= hi:
            raise ValueError(f'slope_ci {self.slope_ci} is not ordered')

    @property
    def dof(self) -> int:
        """Residual degrees of freedom, :math:`n - 2`."""
        return self.n - 2

    @property
    def excludes_zero(self) -> bool:
        """True when the slope's confidence interval lies entirely on one side of 0."""
        lo, hi = self.slope_ci
        return lo > 0.0 or hi < 0.0

    def predict(self, x) -> np.ndarray:
        """:math:`y = e^a x^b`."""
        return np.exp(self.intercept) * np.asarray(x, dtype=float) ** self.slope

    def to_dict(self) -> dict[str, object]:
        """JSON-ready mapping (attribute names; inf/NaN as None)."""
        return {'n': self.n, 'intercept': self.intercept, 'intercept_se': self.intercept_se,
                'slope': self.slope, 'slope_se': self.slope_se,
                'slope_ci': [self.slope_ci[0], self.slope_ci[1]],
                't_value': _json_float(self.t_value), 'p_value': self.p_value,
                'r2': self.r2, 'dof': self.dof, 'confidence': self.confidence,
                'excludes_zero': self.excludes_zero,
                'x_range': [self.x_range[0], self.x_range[1]]}


def _check_level(name: str, value, lo: float, hi: float, *, closed: bool) -> None:
    ok = (isinstance(value, (int, float, np.integer, np.floating))
          and not isinstance(value, (bool, np.bool_)) and math.isfinite(value)
          and ((lo <= value <= hi) if closed else (lo < value < hi)))
    if not ok:
        span = f'[{lo:g}, {hi:g}]' if closed else f'({lo:g}, {hi:g})'
        raise ValueError(f'{name} must be a number in {span}, got {value!r}')


def _positive(name: str, v: np.ndarray) -> None:
    bad = np.flatnonzero(~(np.isfinite(v) & (v > 0.0)))
    if bad.size:
        raise DataError(f'{name}: {bad.size} value(s) not finite and > 0 (first: index '
                        f'{int(bad[0])}, {float(v[bad[0]])!r}); a log-log fit needs '
                        'positive values')


def loglog_fit(x, y, *, confidence: float = DEFAULT_CONFIDENCE, x_name: str = 'x',
               y_name: str = 'y') -> LogLogFit:
    """Fit :math:`\\ln y = a + b \\ln x` by ordinary least squares.

    Parameters
    ----------
    x, y : array_like, shape (n,)
        Positive, finite values (e.g. melt index in g/10 min and a window mean).
    confidence : float
        Level of the slope's confidence interval, in (0, 1).
    x_name, y_name : str
        Names used in error messages.

    Returns
    -------
    LogLogFit

    Raises
    ------
    DataError
        Shapes differ, fewer than 3 samples, a value that is not finite and positive (no
        logarithm), or a constant ``x`` (no slope).
    ValueError
        ``confidence`` outside (0, 1).

    Notes
    -----
    With :math:`u_i = \\ln x_i`, :math:`v_i = \\ln y_i`,
    :math:`S_{uu} = \\sum (u_i - \\bar u)^2`, :math:`S_{uv} = \\sum (u_i - \\bar u)
    (v_i - \\bar v)`:

    .. math::
        b = S_{uv} / S_{uu}, \\qquad a = \\bar v - b \\bar u, \\qquad
        s^2 = \\frac{1}{n - 2} \\sum (v_i - a - b u_i)^2,

        \\mathrm{se}(b) = \\sqrt{s^2 / S_{uu}}, \\qquad
        \\mathrm{se}(a) = \\sqrt{s^2 (1/n + \\bar u^2 / S_{uu})},

        b \\pm t_{(1 + c)/2,\\, n-2}\\, \\mathrm{se}(b), \\qquad
        p = 2\\, P(T_{n-2} > |b| / \\mathrm{se}(b)), \\qquad
        R^2 = 1 - \\frac{\\sum (v_i - a - b u_i)^2}{\\sum (v_i - \\bar v)^2}.

    A constant ``y`` gives :math:`b = 0`, :math:`R^2 = 0`, :math:`p = 1`.
    """
    _check_level('confidence', confidence, 0.0, 1.0, closed=False)
    xv = np.asarray(x, dtype=float)
    yv = np.asarray(y, dtype=float)
    if xv.ndim != 1 or xv.shape != yv.shape:
        raise DataError(f'{x_name} and {y_name} must be 1-D of equal length, got {xv.shape} '
                        f'and {yv.shape}')
    n = xv.size
    if n < 3:
        raise RecordTooShortError(f'{y_name} vs {x_name}: {n} sample(s); a log-log fit with '
                                  'a confidence interval needs at least 3')
    _positive(x_name, xv)
    _positive(y_name, yv)
    u, v = np.log(xv), np.log(yv)
    du, dv = u - u.mean(), v - v.mean()
    suu = float(du @ du)
    if np.ptp(u) <= _RTOL_CONSTANT * max(1.0, float(np.max(np.abs(u)))):
        raise DataError(f'{y_name} vs {x_name}: {x_name} is constant '
                        f'({float(xv[0]):.6g} in all {n} samples); no slope can be fitted')
    b = float(du @ dv) / suu
    a = float(v.mean() - b * u.mean())
    resid = v - a - b * u
    ssr = float(resid @ resid)
    sst = float(dv @ dv)
    dof = n - 2
    s2 = ssr / dof
    se_b = math.sqrt(s2 / suu)
    se_a = math.sqrt(s2 * (1.0 / n + float(u.mean()) ** 2 / suu))
    if sst <= (_RTOL_CONSTANT * max(1.0, float(np.max(np.abs(v))))) ** 2 * n:
        b, t_val, p, r2, se_b = 0.0, 0.0, 1.0, 0.0, 0.0
        a = float(v.mean())
    elif se_b == 0.0:
        t_val, p, r2 = math.copysign(math.inf, b), 0.0, 1.0
    else:
        t_val = b / se_b
        p = float(2.0 * stats.t.sf(abs(t_val), dof))
        r2 = float(min(1.0, max(0.0, 1.0 - ssr / sst)))
    q = float(stats.t.ppf(0.5 * (1.0 + confidence), dof))
    return LogLogFit(n=n, intercept=a, intercept_se=se_a, slope=b, slope_se=se_b,
                     slope_ci=(b - q * se_b, b + q * se_b), t_value=t_val, p_value=p,
                     r2=r2, confidence=float(confidence),
                     x_range=(float(xv.min()), float(xv.max())))


# ---------------------------------------------------------------------------------------------
# the analysis

@dataclass(frozen=True)
class GroupVariability:
    """Variability of one output within one blend group.

    Attributes
    ----------
    group : str or None
        Blend group (None: no blend recorded).
    n_windows : int
        Kept windows of the group.
    mean : float
        Mean of the window means (unit of the output).
    within_std : float
        Root mean square of the within-window standard deviations,
        :math:`\\sqrt{\\overline{s_k^2}}` (noise seen inside a container's window).
    within_cv : float
        ``within_std / |mean|`` (relative noise; NaN for a zero mean).
    between_std : float
        Standard deviation of the window means (ddof 1; NaN for one window): how much the
        level moves from container to container.
    """

    group: str | None
    n_windows: int
    mean: float
    within_std: float
    within_cv: float
    between_std: float

    def to_dict(self) -> dict[str, object]:
        return {'group': self.group, 'n_windows': self.n_windows, 'mean': self.mean,
                'within_std': self.within_std, 'within_cv': _json_float(self.within_cv),
                'between_std': _json_float(self.between_std)}


@dataclass(frozen=True)
class OutputCorrelation:
    """One output: its fits against MI and viscosity and whether it is a candidate.

    Attributes
    ----------
    channel : str
    mi_fit : LogLogFit or None
        :math:`\\ln y = a + b \\ln \\mathrm{MI}` over the samples with a measured MI and a
        kept window; None when it could not be fitted (``mi_error`` says why).
    mi_error : str or None
    viscosity_fit : LogLogFit or None
        :math:`\\ln y = a + b \\ln \\eta` over the samples that have a viscosity.
    viscosity_error : str or None
    variability : tuple of GroupVariability
        Per blend group, by increasing blend.
    candidate : bool
        MI slope CI excludes 0, :math:`R^2 \\ge` ``r2_min`` and ``change_to_noise`` >=
        ``snr_min``.
    reasons : tuple of str
        Why it is not a candidate (empty for a candidate).
    change_to_noise : float
        :math:`|\\hat y(\\mathrm{MI}_{max}) - \\hat y(\\mathrm{MI}_{min})| / s_w`, the fitted
        change over the sampled MI range over the root-mean-square within-window standard
        deviation :math:`s_w` of the output (NaN without a fit or without noise).
    """

    channel: str
    mi_fit: LogLogFit | None
    mi_error: str | None
    viscosity_fit: LogLogFit | None
    viscosity_error: str | None
    variability: tuple[GroupVariability, ...]
    candidate: bool
    reasons: tuple[str, ...] = ()
    change_to_noise: float = math.nan

    def __post_init__(self) -> None:
        if (self.mi_fit is None) == (self.mi_error is None):
            raise ValueError(f'{self.channel}: give exactly one of mi_fit and mi_error')
        if self.candidate and self.reasons:
            raise ValueError(f'{self.channel}: a candidate has no reasons against it')
        if not self.candidate and not self.reasons:
            raise ValueError(f'{self.channel}: a non-candidate needs its reasons')

    def to_dict(self) -> dict[str, object]:
        return {'channel': self.channel,
                'melt_index_fit': None if self.mi_fit is None else self.mi_fit.to_dict(),
                'melt_index_error': self.mi_error,
                'viscosity_fit': (None if self.viscosity_fit is None
                                  else self.viscosity_fit.to_dict()),
                'viscosity_error': self.viscosity_error,
                'variability': [g.to_dict() for g in self.variability],
                'change_to_noise': _json_float(self.change_to_noise),
                'candidate': self.candidate, 'reasons': list(self.reasons)}


@dataclass(frozen=True)
class CorrelationResult:
    """The whole analysis.

    Attributes
    ----------
    outputs : tuple of OutputCorrelation
        In the order of the table's channels.
    ranking : tuple of str
        Every output: candidates by R^2 (ties by |t|), then the other fitted outputs the
        same way, then those without a fit.
    candidates : tuple of str
        The candidates, in ranking order.
    r2_min, confidence : float
        The criteria used.
    table : SampleTable
        The samples analysed.
    snr_min : float
        The change-to-noise criterion used.
    """

    outputs: tuple[OutputCorrelation, ...]
    ranking: tuple[str, ...]
    candidates: tuple[str, ...]
    r2_min: float
    confidence: float
    table: SampleTable = field(repr=False)
    snr_min: float = DEFAULT_SNR_MIN

    def __getitem__(self, channel: str) -> OutputCorrelation:
        for o in self.outputs:
            if o.channel == channel:
                return o
        raise KeyError(f'no output {channel!r}; have {[o.channel for o in self.outputs]}')

    @property
    def n_melt_index(self) -> int:
        """Lab results with a measured melt index."""
        return sum(not math.isnan(s.result.melt_index_g_10min) for s in self.table.samples)

    @property
    def n_viscosity(self) -> int:
        """Lab results with a measured viscosity."""
        return sum(not math.isnan(s.result.viscosity_pa_s) for s in self.table.samples)

    def recommendation(self) -> str:
        """One line: the recommended controlled variables, or that there are none."""
        rule = (f'slope {100 * self.confidence:g} % CI excludes 0, R^2 >= '
                f'{self.r2_min:g} and change/noise >= {self.snr_min:g}')
        if not self.candidates:
            return f'recommendation: no output qualifies as controlled variable ({rule})'
        return (f'recommendation: controlled-variable candidates {", ".join(self.candidates)} '
                f'({rule}; ranked by R^2 against melt index)')

    def to_markdown(self, title: str = 'Quality correlation') -> str:
        """A Markdown page: the ranking table against MI, the viscosity table, the
        within-window variability per blend group and the dropped windows."""
        pct = f'{100 * self.confidence:g} %'
        lines = [f'# {title}', '',
                 f'{len(self.table.samples)} lab results ({self.n_melt_index} with melt index, '
                 f'{self.n_viscosity} with viscosity); log-log OLS '
                 '`ln(y) = a + b ln(x)` of each output\'s window mean.', '',
                 self.recommendation(), '', '## Against melt index (Fig. 4.3)', '',
                 f'| output | n | slope [{pct} CI] | R^2 | p | change/noise | candidate |',
                 '|---|---:|---|---:|---:|---:|---|']
        by = {o.channel: o for o in self.outputs}
        for ch in self.ranking:
            o = by[ch]
            f = o.mi_fit
            verdict = 'yes' if o.candidate else 'no: ' + '; '.join(o.reasons)
            if f is None:
                lines.append(f'| {ch} | - | - | - | - | - | {verdict} |')
            else:
                lines.append(f'| {ch} | {f.n} | {f.slope:.4g} [{f.slope_ci[0]:.4g}, '
                             f'{f.slope_ci[1]:.4g}] | {f.r2:.3f} | {f.p_value:.3g} | '
                             f'{_md(o.change_to_noise, 3)} | {verdict} |')
        lines += ['', '## Against viscosity (Fig. 4.4)', '',
                  f'| output | n | slope [{pct} CI] | R^2 | p |', '|---|---:|---|---:|---:|']
        for o in self.outputs:
            f = o.viscosity_fit
            if f is None:
                lines.append(f'| {o.channel} | - | not fitted: {o.viscosity_error} | - | - |')
            else:
                lines.append(f'| {o.channel} | {f.n} | {f.slope:.4g} [{f.slope_ci[0]:.4g}, '
                             f'{f.slope_ci[1]:.4g}] | {f.r2:.3f} | {f.p_value:.3g} |')
        lines += ['', '## Within-window variability per blend group', '',
                  '| output | blend | windows | mean | within std | within CV | between std |',
                  '|---|---|---:|---:|---:|---:|---:|']
        for o in self.outputs:
            for g in o.variability:
                lines.append(f'| {o.channel} | {g.group or "unknown"} | {g.n_windows} | '
                             f'{g.mean:.5g} | {g.within_std:.4g} | {_md(g.within_cv, 3)} | '
                             f'{_md(g.between_std, 4)} |')
        if self.table.dropped:
            lines += ['', f'## Dropped windows ({len(self.table.dropped)})', '',
                      '| lab result | output | reason |', '|---:|---|---|']
            lines += [f'| {d.sample} | {d.channel} | {d.reason} |' for d in self.table.dropped]
        return '\n'.join(lines) + '\n'

    def to_dict(self) -> dict[str, object]:
        """JSON-ready mapping of the analysis (NaN/inf as None)."""
        t = self.table
        return {'criteria': {'r2_min': self.r2_min, 'confidence': self.confidence,
                             'snr_min': self.snr_min,
                             'basis': 'log-log OLS against melt index',
                             'min_samples': t.min_samples, 'blend_step': t.blend_step},
                'channels': list(t.channels),
                'n_lab_results': len(t.samples), 'n_melt_index': self.n_melt_index,
                'n_viscosity': self.n_viscosity,
                'groups': [g for g in t.groups],
                'ranking': list(self.ranking), 'candidates': list(self.candidates),
                'recommendation': self.recommendation(),
                'outputs': [o.to_dict() for o in self.outputs],
                'samples': [s.to_dict() for s in t.samples],
                'dropped_windows': [d.to_dict() for d in t.dropped]}


def _md(x: float, digits: int) -> str:
    return f'{x:.{digits}g}' if math.isfinite(x) else '-'


def _variability(table: SampleTable, channel: str) -> tuple[GroupVariability, ...]:
    out = []
    for g in table.groups:
        st = [s.stats[channel] for s in table.samples if s.group == g and channel in s.stats]
        if not st:
            continue
        means = np.array([s.mean for s in st])
        within = float(np.sqrt(np.mean(np.array([s.std for s in st]) ** 2)))
        m = float(means.mean())
        out.append(GroupVariability(
            g, len(st), m, within, within / abs(m) if m != 0.0 else math.nan,
            float(np.std(means, ddof=1)) if len(st) > 1 else math.nan))
    return tuple(out)


def _fit_against(table: SampleTable, channel: str, field_name: str, label: str,
                 confidence: float) -> tuple[LogLogFit | None, str | None]:
    xs, ys = [], []
    for s in table.samples:
        x = getattr(s.result, field_name)
        if not math.isnan(x) and channel in s.stats:
            xs.append(x)
            ys.append(s.stats[channel].mean)
    try:
        return loglog_fit(xs, ys, confidence=confidence, x_name=label,
                          y_name=channel), None
    except DataError as exc:
        return None, str(exc)


def _rank_key(o: OutputCorrelation) -> tuple:
    f = o.mi_fit
    if f is None:
        return (2, 0.0, 0.0, o.channel)
    return (0 if o.candidate else 1, -f.r2, -abs(f.t_value), o.channel)


def rank_outputs(outputs: Sequence[OutputCorrelation]) -> tuple[str, ...]:
    """Channels in ranking order.

    Candidates first, then the other fitted outputs, then those without a fit; within each
    by decreasing R^2 against MI, ties by decreasing |t| of the slope, then by name.
    """
    return tuple(o.channel for o in sorted(outputs, key=_rank_key))


def _change_to_noise(table: SampleTable, channel: str, fit: LogLogFit) -> float:
    """Fitted change of ``channel`` over the fit's MI range / its RMS within-window std."""
    stds = [s.stats[channel].std for s in table.samples if channel in s.stats]
    noise = float(np.sqrt(np.mean(np.square(stds)))) if stds else math.nan
    if not (math.isfinite(noise) and noise > 0.0):
        return math.nan
    lo, hi = fit.predict(np.array(fit.x_range))
    return float(abs(hi - lo) / noise)


def correlate(table: SampleTable, *, r2_min: float = DEFAULT_R2_MIN,
              confidence: float = DEFAULT_CONFIDENCE,
              snr_min: float = DEFAULT_SNR_MIN) -> CorrelationResult:
    """Correlate each output with melt index and viscosity; rank the candidates.

    Parameters
    ----------
    table : SampleTable
        From :func:`window_samples`.
    r2_min : float
        Smallest R^2 (against ln MI) of a candidate, in [0, 1].
    confidence : float
        Level of the slope confidence intervals, in (0, 1).
    snr_min : float
        Smallest change-to-noise ratio of a candidate (>= 0; 0 switches the criterion off).

    Returns
    -------
    CorrelationResult
        Per output the fits (or why there is none), the within-window variability per blend
        group, whether it is a candidate and why not. An output whose own windows cannot be
        fitted (fewer than 3 left, a non-positive mean, one MI value only) is no candidate,
        its ``mi_error`` saying why; the viscosity fit is informative and not part of the
        criterion.

    Raises
    ------
    DataError
        Fewer than 3 lab results with a melt index, or all with the same melt index (no
        correlation can be computed for any output).
    ValueError
        ``r2_min`` outside [0, 1] or ``confidence`` outside (0, 1).

    Notes
    -----
    Output :math:`j` is a candidate when, for :math:`\\ln \\bar y_j = a + b \\ln MI`,

    .. math:: 0 \\notin b \\pm t_{(1+c)/2,\\,n-2}\\,\\mathrm{se}(b),
              \\quad R^2 \\ge R^2_{min}
              \\quad\\text{and}\\quad
              |\\hat y(\\mathrm{MI}_{max}) - \\hat y(\\mathrm{MI}_{min})| \\ge
              \\mathrm{snr}_{min}\\, s_w .

    The confidence interval assumes independent containers; a slow disturbance (the
    simulator's hour-scale wander, a real line's drift) correlates neighbouring containers,
    so with the blends run in time order it can line up with the MI: the change-to-noise
    criterion is what keeps such an output out.

    The thesis's selection (sec. 4.6.1): P_m die, T_m A and T_m die correlate; P_m A, P_m B
    and the torque do not.
    """
    _check_level('r2_min', r2_min, 0.0, 1.0, closed=True)
    _check_level('confidence', confidence, 0.0, 1.0, closed=False)
    if not (isinstance(snr_min, (int, float)) and math.isfinite(snr_min) and snr_min >= 0.0):
        raise ValueError(f'snr_min must be a finite number >= 0, got {snr_min!r}')
    mi = np.array([s.result.melt_index_g_10min for s in table.samples], dtype=float)
    mi = mi[~np.isnan(mi)]
    if mi.size < 3:
        raise RecordTooShortError(f'{mi.size} lab result(s) with a melt index; the '
                                  'correlation needs at least 3')
    if np.ptp(mi) == 0.0:
        raise DataError(f'every lab result has the melt index {mi[0]:.6g} g/10 min: '
                        'a constant regressor, no correlation can be computed; sample '
                        'several blends')
    if not any(s.stats for s in table.samples):
        first = table.dropped[0].reason if table.dropped else 'no windows'
        raise DataError(f'no sample window of the {len(table.samples)} lab results holds '
                        f'usable output samples (first: {first}); are the lab windows and the '
                        'recorded stamps on the same clock (use_sim_time)?')
    outputs = []
    for ch in table.channels:
        mfit, merr = _fit_against(table, ch, 'melt_index_g_10min', 'melt index', confidence)
        vfit, verr = _fit_against(table, ch, 'viscosity_pa_s', 'viscosity', confidence)
        reasons = []
        snr = math.nan
        if mfit is None:
            reasons.append(f'not fitted: {merr}')
        else:
            snr = _change_to_noise(table, ch, mfit)
            if not mfit.excludes_zero:
                lo, hi = mfit.slope_ci
                reasons.append(f'slope {100 * confidence:g} % CI [{lo:.3g}, {hi:.3g}] '
                               'includes 0')
            if mfit.r2 < r2_min:
                reasons.append(f'R^2 = {mfit.r2:.3f} < r2_min = {r2_min:g}')
            if snr_min > 0.0 and not snr >= snr_min:
                reasons.append(f'change/noise = {snr:.3g} < snr_min = {snr_min:g}: the MI '
                               'range moves it less than its noise in a window')
        outputs.append(OutputCorrelation(ch, mfit, merr, vfit, verr, _variability(table, ch),
                                         not reasons, tuple(reasons), snr))
    ranking = rank_outputs(outputs)
    cand = {o.channel for o in outputs if o.candidate}
    return CorrelationResult(tuple(outputs), ranking,
                             tuple(ch for ch in ranking if ch in cand), float(r2_min),
                             float(confidence), table, float(snr_min))
