"""The quality controller's own model of the material: HDPE1/HDPE2 blend to melt index at the die.

This is the *controller's* model (the simulator's truth is written separately, and may differ:
that is what the feedback is for). Two parts:

**Mixing rule** (log-additive, the usual rule for the melt index of compatible PE blends):

.. math::

    \\ln MI(w) = w \\ln MI_1 + (1 - w) \\ln MI_2

with ``w`` the mass fraction of HDPE1 (SCLAIR 2907, MI_1 = 4.9 g/10 min) in HDPE2 (SCLAIR 19G,
MI_2 = 1.2 g/10 min), THESIS.md sec. 2 and 8. The grades: 30 % HDPE1 gives MI 1.83, 70 %
gives MI 3.21 g/10 min. ``ln MI`` is linear in ``w``, with the gain
``K = ln(MI_1 / MI_2) = 1.407`` (ln MI per unit of mass fraction).

**Residence-time distribution** from the feed throat to the die: a dead time plus two equal
first-order lags,

.. math::

    E(s) = \\frac{e^{-\\theta s}}{(\\tau s + 1)^2}, \\qquad
    \\theta + 2 \\tau = \\bar t,

with the dead time ``theta = 30 s`` and the mean residence time ``t_bar = 98 s`` at the
nominal feed ``F_0 = 6 kg/h`` (so ``tau = 34 s``). Assumption (the thesis gives no RTD): the
melt hold-up of the screw does not change with the feed, so both the dead time and the lags
scale with ``F_0 / F``: at 3 kg/h the material takes twice as long. The blend reaching the die
is the blend fed, filtered by ``E``; since ``ln MI`` is linear in the blend, ``ln MI`` at the
die is the same filter applied to ``ln MI`` of the feed (exact: linear mixing in ``ln MI``
commutes with the linear RTD).

Discrete response: the blend trajectory is held over each sample (``blend[k]`` on
``[k t_s, (k+1) t_s)``, zero-order hold) and the die is sampled at ``t_n = n t_s``; the
response is computed exactly from the RTD's step response (fractional dead times included),

.. math::

    z(t_n) = w_{init} + \\sum_{k < n} (w_k - w_{init})\\,[S((n-k) t_s) - S((n-k-1) t_s)],

    S(t) = 1 - \\left(1 + \\frac{t - \\theta}{\\tau}\\right) e^{-(t - \\theta)/\\tau}
    \\quad (t > \\theta), \\qquad S(t) = 0 \\quad (t \\le \\theta),

with the line at steady state on ``w_init`` before ``t = 0``.

**FOPDT approximation for tuning**: Skogestad's half rule (the one SIMC is built on): half of
the second lag goes to the dead time, half to the first lag, ``theta_eff = theta + tau / 2``,
``tau_eff = 1.5 tau`` (47 s and 51 s at 6 kg/h), gain ``K``.

Plain module: no ROS import.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .pi_control import Fopdt

__all__ = ['Rtd', 'BlendModel', 'HDPE1_MI', 'HDPE2_MI', 'GRADE_30', 'GRADE_70']

#: Melt index of HDPE1 (SCLAIR 2907), g/10 min (ASTM D1238, 190 degC, 2.16 kg).
HDPE1_MI = 4.9
#: Melt index of HDPE2 (SCLAIR 19G), g/10 min.
HDPE2_MI = 1.2
#: The two blend grades of the thesis runs: HDPE1 mass fraction.
GRADE_30 = 0.3
GRADE_70 = 0.7


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f'{name}: expected a number, got {value!r}')
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f'{name}: must be finite, got {value!r}')
    return v


def _positive(name: str, value: object) -> float:
    v = _number(name, value)
    if not v > 0.0:
        raise ValueError(f'{name}: must be > 0, got {v:g}')
    return v


@dataclass(frozen=True)
class Rtd:
    """Residence-time distribution at one feed rate: dead time plus two equal lags.

    Attributes
    ----------
    dead_time_s : float
        Dead time ``theta``, s (>= 0).
    lag_s : float
        Time constant ``tau`` of each of the two equal lags, s (>= 0; 0 = plug flow).
    feed_kg_h : float
        The feed rate it holds at, kg/h.
    """

    dead_time_s: float
    lag_s: float
    feed_kg_h: float

    def __post_init__(self) -> None:
        for name in ('dead_time_s', 'lag_s'):
            if _number(name, getattr(self, name)) < 0.0:
                raise ValueError(f'{name}: must be >= 0, got {getattr(self, name):g}')
        _positive('feed_kg_h', self.feed_kg_h)

    @property
    def mean_s(self) -> float:
        """Mean residence time ``theta + 2 tau``, s."""
        return self.dead_time_s + 2.0 * self.lag_s

    def step(self, t: np.ndarray | float) -> np.ndarray:
        """Unit-step response ``S(t)`` (fraction of the new material at the die), t in s."""
        t = np.asarray(t, dtype=float)
        x = t - self.dead_time_s
        if self.lag_s == 0.0:
            return np.where(x > 0.0, 1.0, 0.0)
        xp = np.maximum(x, 0.0) / self.lag_s
        return np.where(x > 0.0, 1.0 - (1.0 + xp) * np.exp(-xp), 0.0)

    def pulse(self, ts_s: float, n: int) -> np.ndarray:
        """ZOH pulse response ``g[m] = S(m t_s) - S((m-1) t_s)``, m = 0..n-1 (``g[0] = 0``)."""
        s = self.step(np.arange(n) * ts_s)
        return np.diff(s, prepend=0.0)

    def settle_s(self, fraction: float = 1e-4) -> float:
        """Time after a step until ``1 - S(t) < fraction``, s."""
        if self.lag_s == 0.0:
            return self.dead_time_s
        # (1 + x) e^-x < fraction: Newton on x from a safe start
        x = max(1.0, -math.log(fraction))
        for _ in range(50):
            f = math.log1p(x) - x - math.log(fraction)
            x_new = x - f / (1.0 / (1.0 + x) - 1.0)
            if abs(x_new - x) < 1e-9:
                break
            x = x_new
        return self.dead_time_s + x * self.lag_s


@dataclass(frozen=True)
class BlendModel:
    """Log-additive mixing and the dead-time-plus-two-lags RTD (module docstring).

    Parameters
    ----------
    mi1_g_10min : float
        Melt index of HDPE1, g/10 min (> 0), 4.9 (THESIS.md sec. 2).
    mi2_g_10min : float
        Melt index of HDPE2, g/10 min (> 0, != ``mi1``), 1.2.
    dead_time_s : float
        Dead time from the feed to the die at the nominal feed, s (assumption: 30 s).
    mean_residence_s : float
        Mean residence time at the nominal feed, s (>= dead time; assumption: 98 s).
    nominal_feed_kg_h : float
        Feed rate the two times above hold at, kg/h (6 kg/h, the thesis's dynamic runs).

    Raises
    ------
    ValueError
        A non-finite or non-positive value, equal melt indices, or a mean residence time
        shorter than the dead time.
    """

    mi1_g_10min: float = HDPE1_MI
    mi2_g_10min: float = HDPE2_MI
    dead_time_s: float = 30.0
    mean_residence_s: float = 98.0
    nominal_feed_kg_h: float = 6.0

    def __post_init__(self) -> None:
        for name in ('mi1_g_10min', 'mi2_g_10min', 'mean_residence_s', 'nominal_feed_kg_h'):
            object.__setattr__(self, name, _positive(name, getattr(self, name)))
        theta = _number('dead_time_s', self.dead_time_s)
        if theta < 0.0:
            raise ValueError(f'dead_time_s: must be >= 0, got {theta:g}')
        object.__setattr__(self, 'dead_time_s', theta)
        if self.mi1_g_10min == self.mi2_g_10min:
            raise ValueError(f'mi1_g_10min, mi2_g_10min: equal melt indices '
                             f'({self.mi1_g_10min:g}) leave the blend without effect')
        if self.mean_residence_s < theta:
            raise ValueError(f'mean_residence_s: {self.mean_residence_s:g} s is shorter than '
                             f'the dead time {theta:g} s')

    # -- mixing -----------------------------------------------------------------------------
    @property
    def gain(self) -> float:
        """``K = d ln MI / d w = ln(MI_1 / MI_2)`` (ln MI per unit mass fraction of HDPE1)."""
        return math.log(self.mi1_g_10min / self.mi2_g_10min)

    @property
    def mi_range(self) -> tuple[float, float]:
        """``(lowest, highest)`` melt index any blend 0..1 gives, g/10 min."""
        return (min(self.mi1_g_10min, self.mi2_g_10min),
                max(self.mi1_g_10min, self.mi2_g_10min))

    def ln_mi(self, blend: np.ndarray | float) -> np.ndarray | float:
        """``ln MI`` of a blend (HDPE1 mass fraction; array or scalar), ln(g/10 min)."""
        w = np.asarray(blend, dtype=float)
        out = w * math.log(self.mi1_g_10min) + (1.0 - w) * math.log(self.mi2_g_10min)
        return float(out) if out.ndim == 0 else out

    def mi(self, blend: np.ndarray | float) -> np.ndarray | float:
        """Melt index of a blend, g/10 min."""
        out = np.exp(self.ln_mi(blend))
        return float(out) if np.ndim(out) == 0 else out

    def blend_of_mi(self, mi_g_10min: float) -> float:
        """The blend (HDPE1 mass fraction) whose melt index is ``mi_g_10min``.

        Raises
        ------
        ValueError
            A non-finite or non-positive melt index, or one outside :attr:`mi_range` (no blend
            of the two gives it).
        """
        mi = _positive('melt index', mi_g_10min)
        lo, hi = self.mi_range
        if not lo * (1.0 - 1e-12) <= mi <= hi * (1.0 + 1e-12):
            raise ValueError(f'melt index {mi:g} g/10 min: no blend gives it (HDPE1 '
                             f'{self.mi1_g_10min:g}, HDPE2 {self.mi2_g_10min:g} g/10 min: '
                             f'{lo:g}..{hi:g})')
        w = (math.log(mi) - math.log(self.mi2_g_10min)) / self.gain
        return min(1.0, max(0.0, w))

    # -- residence time ---------------------------------------------------------------------
    def rtd(self, feed_kg_h: float | None = None) -> Rtd:
        """The RTD at ``feed_kg_h`` (default nominal): both times scale with ``F_0 / F``."""
        f = self.nominal_feed_kg_h if feed_kg_h is None else _positive('feed_kg_h', feed_kg_h)
        scale = self.nominal_feed_kg_h / f
        lag = 0.5 * (self.mean_residence_s - self.dead_time_s)
        return Rtd(self.dead_time_s * scale, lag * scale, f)

    def die_blend(self, blend: np.ndarray, ts_s: float, feed_kg_h: float | None = None,
                  initial: float | None = None) -> np.ndarray:
        """Blend arriving at the die, sampled at ``t_n = n t_s`` (module docstring).

        Parameters
        ----------
        blend : array_like, shape (N,)
            Blend fed, HDPE1 mass fraction, ``blend[k]`` held on ``[k t_s, (k+1) t_s)``.
        ts_s : float
            Sample time, s (> 0).
        feed_kg_h : float, optional
            Feed rate, kg/h (default nominal), constant over the trajectory.
        initial : float, optional
            Blend the line ran at (steady state) before ``t = 0`` (default ``blend[0]``).

        Returns
        -------
        ndarray, shape (N,)
            Blend at the die at ``t_0 .. t_{N-1}`` (``z[0] = initial``).
        """
        w = np.asarray(blend, dtype=float).reshape(-1)
        if w.size == 0:
            raise ValueError('blend: empty trajectory')
        if not np.all(np.isfinite(w)):
            raise ValueError('blend: NaN or infinite values')
        ts = _positive('ts_s', ts_s)
        w0 = float(w[0]) if initial is None else _number('initial', initial)
        g = self.rtd(feed_kg_h).pulse(ts, w.size)
        return w0 + np.convolve(w - w0, g)[:w.size]

    def die_ln_mi(self, blend: np.ndarray, ts_s: float, feed_kg_h: float | None = None,
                  initial: float | None = None) -> np.ndarray:
        """``ln MI`` at the die of a blend trajectory (see :meth:`die_blend`)."""
        return self.ln_mi(self.die_blend(blend, ts_s, feed_kg_h, initial))

    def die_mi(self, blend: np.ndarray, ts_s: float, feed_kg_h: float | None = None,
               initial: float | None = None) -> np.ndarray:
        """Melt index at the die of a blend trajectory, g/10 min (see :meth:`die_blend`)."""
        return np.exp(self.die_ln_mi(blend, ts_s, feed_kg_h, initial))

    # -- tuning -----------------------------------------------------------------------------
    def fopdt(self, feed_kg_h: float | None = None) -> Fopdt:
        """FOPDT of blend -> ln MI at the die by the half rule (module docstring).

        ``gain`` is :attr:`gain` (ln MI per unit fraction); ``rms_error`` is the RMS
        difference of the two unit-step responses over ``theta + 10 tau``, relative to 1.
        """
        r = self.rtd(feed_kg_h)
        theta, tau = r.dead_time_s + 0.5 * r.lag_s, 1.5 * r.lag_s
        if tau == 0.0:
            return Fopdt(self.gain, 1e-9, theta, 0.0)
        t = np.linspace(0.0, r.dead_time_s + 10.0 * r.lag_s, 2001)
        fit = Fopdt(1.0, tau, theta, 0.0)
        rms = float(np.sqrt(np.mean((fit.step(t) - r.step(t)) ** 2)))
        return Fopdt(self.gain, tau, theta, rms)
