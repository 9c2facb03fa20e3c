"""Optimised grade change of the blend: least time off-spec at the die.

A grade change moves the blend (HDPE1 mass fraction ``w``) from ``w_from`` to ``w_to``. The
material at the die follows the residence-time distribution of
:class:`~tse_mpc.blend_model.BlendModel`, so a step of the blend spreads over minutes. The
product is **on-spec** while its melt index lies within ``+-band`` (relative, default 5 %)
of a grade's MI. Two measures of a transition (both reported by :class:`OffSpec`):

* **off-spec** (the one minimised): the samples whose die MI lies in *neither* the old nor the
  new grade's band; the off-spec mass is the feed integrated over that time;
* **literal**: from the change (``t = 0``) until the die MI is in the new band for good.

The plan
--------
``ln MI`` at the die is linear in the blend history (log-additive mixing through a linear
RTD), so every requirement is a linear constraint on the blend samples ``w_0 .. w_{M-1}``
(zero-order hold, sample ``t_s``; after them the blend is ``w_to`` and held):

* bounds ``w_min <= w_k <= w_max``, rate ``|w_k - w_{k-1}| <= r t_s`` (``w_{-1}`` the blend
  in force, and the step into the held ``w_to`` too);
* die MI inside the old band at every sample ``n <= n_L`` and inside the new band at every
  sample ``n >= n_L + d``. The horizon ends a little after the last free sample has reached
  the die, with both lag states inside the new band: with the blend then held at ``w_to``
  (inside that band) the band is invariant for two lags in series, so the die stays in it
  for good (the tests check it on a horizon of 4000 s).
* by default (``monotone``) the blend never goes back beyond where it starts.

A change during a change (``history``: the blend fed since the last steady state) has the
material on its way in the prediction and no old band: the least time until in the new band
for good.

The model is written sparsely: the blend samples, the two lag states at every sample and the
exact discrete dynamics (fractional dead time included) as equality rows, so the bands are
bounds of the die state. The off-spec time is at most ``(d - 1) t_s``. Feasibility is
monotone in ``d`` and, as the line is time-invariant and starts at steady state (waiting first
is always allowed), in ``n_L`` too. The planner solves linear programmes
(``scipy.optimize.linprog``, HiGHS dual simplex):

1. the least ``d`` at an ``n_L`` with room to *pre-shape* (the die MI may first move to the
   near edge of the old band): the least off-spec time; the naive step bounds ``d``;
2. the least ``n_L`` at that ``d``: the earliest such plan (shortest literal transition);
   no plan can enter the new band before the full-rate ramp to the bound does (the RTD's
   pulse response is positive), which bounds ``n_L`` from below;

   both searches gallop from the full-rate ramp's figures (the optimum is usually within a
   sample or two of them), then bisect;
3. one LP at both: the feasible plan of least ``sum |w_k - w_to| + sum |w_k - w_{k-1}|``
   (at the new grade soon, no chattering, few and small moves).

About seven LPs of ~500 variables: 0.1-0.3 s per plan at 6 kg/h on the 2-core test machine
(the horizon and the time grow as ``F_0 / F``: 0.5-0.7 s at 2 kg/h).

Why LPs and not a QP (OSQP): minimum time is not a quadratic objective; as a sequence of
feasibility problems it is exact, and HiGHS certifies infeasibility (its status is a proof,
within tolerances of 1e-7), where OSQP's infeasibility detection depends on its iteration
tolerances and a wrong "infeasible" would bias the bisection.

``band_margin`` plans against a band narrowed by that fraction (robustness against the
model's error), while the plan's :class:`OffSpec` is always scored on the full band.

The plan is exact on the sample grid; between samples the die MI moves smoothly (two lags)
and by less than ``t_s max|d ln MI/dt|``.

Plain module: no ROS import.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import math
import time

import numpy as np
from scipy.linalg import expm
from scipy.optimize import linprog
from scipy.sparse import csr_matrix

from .blend_model import BlendModel

__all__ = ['TransitionInfeasible', 'OffSpec', 'TransitionPlan', 'plan_transition',
           'naive_transition', 'setpoint_trajectory', 'score_off_spec']

#: The LP keeps the die ln MI this far inside each band (HiGHS's feasibility tolerance is
#: 1e-7), so the plan scores as on-spec without an evaluation tolerance.
_LP_INSET = 1e-6
#: The planning horizon ends when the response to the last move has settled to this fraction.
_SETTLE = 1e-4
#: A plan ends when the predicted die ln MI is within this fraction of the band's half-width
#: of the target (the remaining jump of the reference at the end of a plan).
_END = 0.01


class TransitionInfeasible(ValueError):
    """A grade change that cannot be planned (the message says why)."""


@dataclass(frozen=True)
class OffSpec:
    """Off-spec figures of one predicted (or measured) transition.

    Attributes
    ----------
    duration_s : float
        Time in neither the old nor the new band, s (samples times ``t_s``).
    mass_kg : float
        Feed over that time, kg.
    start_s, end_s : float
        Start of the first and end of the last off-spec sample, s from the change (NaN
        when never off-spec).
    literal_s : float
        From the change until in the new band for good, s (``inf`` when it never is).
    literal_mass_kg : float
        Feed over ``literal_s``, kg.
    """

    duration_s: float
    mass_kg: float
    start_s: float
    end_s: float
    literal_s: float
    literal_mass_kg: float


@dataclass(frozen=True)
class TransitionPlan:
    """A planned blend trajectory and its predicted die melt index.

    Attributes
    ----------
    times_s : ndarray, shape (N,)
        ``t_n = n t_s``, s from the start of the plan.
    blend : ndarray, shape (N,)
        Blend command held on ``[t_n, t_{n+1})``, HDPE1 mass fraction; ``blend[-1] = w_to``,
        held after the plan.
    predicted_mi : ndarray, shape (N,)
        Predicted die melt index at ``t_n``, g/10 min (``mi_from`` at ``t_0``, ends within 1 %
        of the band's half-width of ``mi_to``).
    w_from, w_to : float
        Blend of the old grade's steady state (the reference of the prediction) and after.
    mi_from, mi_to : float
        The old and new grade's melt index, g/10 min.
    ts_s, feed_kg_h, band : float
        Sample time (s), feed rate (kg/h) and relative half-width of the on-spec band.
    method : str
        ``'lp'`` (optimised), ``'step'`` (naive, rate-limited step) or ``'step (LP failed)'``
        (the planner's fallback on numerical trouble of the solver).
    off_spec : OffSpec
        Predicted figures, scored on the full band.
    solve_time_s : float
        Wall time of the planning, s.
    n_lp : int
        Linear programmes solved.
    w_prev : float
        The blend in force just before the plan (``w_from``, or the last of the history):
        ``blend[0]`` is within one rate step of it.
    """

    times_s: np.ndarray
    blend: np.ndarray
    predicted_mi: np.ndarray
    w_from: float
    w_to: float
    mi_from: float
    mi_to: float
    ts_s: float
    feed_kg_h: float
    band: float
    method: str
    off_spec: OffSpec
    solve_time_s: float = 0.0
    n_lp: int = 0
    w_prev: float = math.nan

    @property
    def duration_s(self) -> float:
        """Length of the plan, s (after it the blend is ``w_to`` and the die has settled)."""
        return float(self.times_s.size * self.ts_s)

    @property
    def predicted_ln_mi(self) -> np.ndarray:
        """``ln`` of :attr:`predicted_mi`."""
        return np.log(self.predicted_mi)

    @property
    def progress(self) -> np.ndarray:
        """Normalised transition of the die material, 0 at the start, 1 at the end.

        ``(ln MI(t) - ln MI_from) / (ln MI_to - ln MI_from)`` (may leave [0, 1] where the plan
        overshoots inside the new band); all ones when the grades are equal.
        """
        span = math.log(self.mi_to / self.mi_from)
        if span == 0.0:
            return np.ones_like(self.predicted_mi)
        return (self.predicted_ln_mi - math.log(self.mi_from)) / span

    def at(self, t_s: float) -> int:
        """Index of the plan sample in force at ``t_s`` (s from the start; clipped)."""
        k = int(math.floor(t_s / self.ts_s + 1e-9))
        return min(max(k, 0), self.times_s.size - 1)


# -- inputs -------------------------------------------------------------------------------
def _num(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise TransitionInfeasible(f'{name}: expected a number, got {value!r}')
    v = float(value)
    if not math.isfinite(v):
        raise TransitionInfeasible(f'{name}: must be finite, got {value!r}')
    return v


@dataclass(frozen=True)
class _Request:
    w_from: float
    w_to: float
    mi_from: float
    mi_to: float
    lo: float
    hi: float
    step: float          # largest move per sample
    ts: float
    feed: float
    band: float
    history: tuple[float, ...] = ()

    @property
    def w_prev(self) -> float:
        """The blend in force before the plan."""
        return self.history[-1] if self.history else self.w_from


def _history(history: object) -> tuple[float, ...]:
    if history is None:
        return ()
    try:
        values = tuple(_num('history', v) for v in np.asarray(history, dtype=object).ravel())
    except TypeError:
        raise TransitionInfeasible(f'history: expected a sequence of blends, got '
                                   f'{history!r}') from None
    if any(not 0.0 <= v <= 1.0 for v in values):
        raise TransitionInfeasible('history: every blend must lie in [0, 1]')
    return values


def _request(model: BlendModel, w_from: float, w_to: float | None, mi_to: float | None,
             mi_from: float | None, bounds: tuple[float, float], rate_per_s: float,
             ts_s: float, feed_kg_h: float | None, band: float,
             history: object = None) -> _Request:
    if not isinstance(model, BlendModel):
        raise TransitionInfeasible(f'model: expected a BlendModel, got {type(model).__name__}')
    w0 = _num('w_from', w_from)
    try:
        lo, hi = (_num('bounds', b) for b in bounds)
    except (TypeError, ValueError) as exc:
        raise TransitionInfeasible(f'bounds: expected (min, max) blend fractions, got '
                                   f'{bounds!r} ({exc})') from None
    if not 0.0 <= lo < hi <= 1.0:
        raise TransitionInfeasible(f'bounds: need 0 <= min < max <= 1, got [{lo:g}, {hi:g}]')
    rate = _num('rate_per_s', rate_per_s)
    ts = _num('ts_s', ts_s)
    if rate <= 0.0:
        raise TransitionInfeasible(f'rate_per_s: must be > 0, got {rate:g}')
    if ts <= 0.0:
        raise TransitionInfeasible(f'ts_s: must be > 0, got {ts:g}')
    feed = model.nominal_feed_kg_h if feed_kg_h is None else _num('feed_kg_h', feed_kg_h)
    if feed <= 0.0:
        raise TransitionInfeasible(f'feed_kg_h: must be > 0, got {feed:g}')
    b = _num('band', band)
    if not 0.0 < b < 0.5:
        raise TransitionInfeasible(f'band: relative half-width must be in (0, 0.5), got {b:g}')
    m_from = model.mi(w0) if mi_from is None else _num('mi_from', mi_from)
    if m_from <= 0.0:
        raise TransitionInfeasible(f'mi_from: must be > 0, got {m_from:g}')
    if (w_to is None) == (mi_to is None):
        raise TransitionInfeasible('give exactly one of w_to (blend) and mi_to (melt index)')
    if mi_to is not None:
        m_to = _num('mi_to', mi_to)
        if m_to <= 0.0:
            raise TransitionInfeasible(f'mi_to: must be > 0, got {m_to:g}')
        w1 = w0 + math.log(m_to / m_from) / model.gain
    else:
        w1 = _num('w_to', w_to)
        m_to = m_from * math.exp(model.gain * (w1 - w0))
    tol = 1e-9
    hist = _history(history)
    if not 0.0 <= w0 <= 1.0:
        raise TransitionInfeasible(f'w_from: a blend must lie in [0, 1], got {w0:g}')
    w_prev = hist[-1] if hist else w0
    if not lo - tol <= w_prev <= hi + tol:
        raise TransitionInfeasible(f'start blend {w_prev:.4g} lies outside the bounds '
                                   f'[{lo:g}, {hi:g}]: bring it inside first')
    if not lo - tol <= w1 <= hi + tol:
        raise TransitionInfeasible(
            f'target MI {m_to:.4g} g/10 min needs the blend {w1:.4g} (from {w0:.4g} at MI '
            f'{m_from:.4g} g/10 min), outside the bounds [{lo:g}, {hi:g}]: not reachable')
    if not hist:
        w0 = min(hi, max(lo, w0))
    return _Request(w0, min(hi, max(lo, w1)), m_from, m_to, lo, hi, rate * ts, ts, feed, b,
                    hist)


def _predict(model: BlendModel, r: _Request, blend: np.ndarray) -> np.ndarray:
    """Die ln MI of ``blend`` after the history, from steady state at ``w_from`` before it
    (offset to ``mi_from``)."""
    n = len(r.history)
    z = model.die_blend(np.r_[r.history, blend], r.ts, r.feed, initial=r.w_from)[n:]
    return math.log(r.mi_from) + model.gain * (z - r.w_from)


def _in_band(ln_y: np.ndarray, mi: float, band: float) -> np.ndarray:
    c = math.log(mi)
    return (ln_y >= c + math.log1p(-band)) & (ln_y <= c + math.log1p(band))


def score_off_spec(predicted_mi: np.ndarray, mi_from: float, mi_to: float, band: float,
                   ts_s: float, feed_kg_h: float) -> OffSpec:
    """Off-spec figures of a die MI trajectory sampled every ``ts_s`` from the change.

    Parameters
    ----------
    predicted_mi : array_like, shape (N,)
        Die melt index at ``t_n = n t_s``, g/10 min (predicted or measured).
    mi_from, mi_to : float
        The old and new grade, g/10 min.
    band : float
        Relative half-width of the on-spec band (0.05 = +-5 %).
    ts_s : float
        Sample time, s: each sample stands for ``[t_n, t_{n+1})``.
    feed_kg_h : float
        Feed rate, kg/h.
    """
    y = np.log(np.asarray(predicted_mi, dtype=float))
    in_old, in_new = _in_band(y, mi_from, band), _in_band(y, mi_to, band)
    off = ~in_old & ~in_new
    count = int(np.count_nonzero(off))
    out_new = np.flatnonzero(~in_new)
    if in_new.size and in_new[-1]:
        n_end = int(out_new[-1] + 1) if out_new.size else 0
        literal = n_end * ts_s
    else:
        literal = math.inf
    first = np.flatnonzero(off)
    per_s = feed_kg_h / 3600.0
    return OffSpec(count * ts_s, count * ts_s * per_s,
                   float(first[0] * ts_s) if first.size else math.nan,
                   float((first[-1] + 1) * ts_s) if first.size else math.nan, literal,
                   literal * per_s)


def _trim(model: BlendModel, r: _Request, blend: np.ndarray, ln_y: np.ndarray) -> int:
    """Samples to keep: until the blend is ``w_to`` and the die is within ``_END`` band."""
    far = np.abs(ln_y - math.log(r.mi_to)) > _END * math.log1p(r.band)
    moving = np.abs(blend - r.w_to) > 1e-12
    idx = np.flatnonzero(far | moving)
    return int(idx[-1] + 2) if idx.size else 1


def _build(model: BlendModel, r: _Request, blend: np.ndarray, method: str, t0: float,
           n_lp: int) -> TransitionPlan:
    blend = np.clip(np.asarray(blend, dtype=float), r.lo, r.hi)
    ln_y = _predict(model, r, blend)
    n = min(blend.size, _trim(model, r, blend, ln_y))
    blend, ln_y = blend[:n].copy(), ln_y[:n]
    blend[-1] = r.w_to
    mi = np.exp(ln_y)
    score = score_off_spec(mi, r.mi_from, r.mi_to, r.band, r.ts, r.feed)
    return TransitionPlan(np.arange(n) * r.ts, blend, mi, r.w_from, r.w_to, r.mi_from,
                          r.mi_to, r.ts, r.feed, r.band, method, score,
                          time.perf_counter() - t0, n_lp, r.w_prev)


def _ramp(r: _Request, n: int) -> np.ndarray:
    k = np.arange(1, n + 1)
    d = r.w_to - r.w_prev
    return r.w_prev + np.sign(d) * np.minimum(np.abs(d), k * r.step)


def _least(feasible, guess: int, lo: int, hi: int) -> int:
    """Least integer in ``(lo, hi]`` where the monotone ``feasible`` holds (it holds at
    ``hi``): a galloping search from ``guess``, then bisection."""
    g = min(max(guess, lo + 1), hi)
    if g < hi:
        step = 1
        if feasible(g):
            hi = g
            while hi - step > lo:
                if not feasible(hi - step):
                    lo = hi - step
                    break
                hi -= step
                step *= 2
        else:
            lo = g
            while lo + step < hi:
                if feasible(lo + step):
                    hi = lo + step
                    break
                lo += step
                step *= 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if feasible(mid):
            hi = mid
        else:
            lo = mid
    return hi


def _settle_samples(model: BlendModel, r: _Request) -> int:
    return int(math.ceil(model.rtd(r.feed).settle_s(_SETTLE) / r.ts)) + 2


def naive_transition(model: BlendModel, w_from: float, w_to: float | None = None, *,
                     mi_to: float | None = None, mi_from: float | None = None,
                     bounds: tuple[float, float] = (0.0, 1.0), rate_per_s: float = 0.02,
                     ts_s: float = 2.0, feed_kg_h: float | None = None,
                     band: float = 0.05, history: object = None) -> TransitionPlan:
    """The naive grade change: a step of the blend to ``w_to`` (at the rate limit).

    Same arguments and prediction as :func:`plan_transition` (without ``band_margin`` and
    ``monotone``).

    Raises
    ------
    TransitionInfeasible
        Invalid arguments or a target outside the bounds.
    """
    t0 = time.perf_counter()
    r = _request(model, w_from, w_to, mi_to, mi_from, bounds, rate_per_s, ts_s, feed_kg_h,
                 band, history)
    n_ramp = int(math.ceil(abs(r.w_to - r.w_prev) / r.step - 1e-9))
    blend = _ramp(r, n_ramp + _settle_samples(model, r))
    return _build(model, r, blend, 'step', t0, 0)


def _discretise(lag_s: float, ts: float, frac: float) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
    """Exact sample-to-sample map of the two equal lags with a fractional input delay.

    Over one sample the delayed input is ``u_a`` for ``frac t_s`` then ``u_b``:
    ``x(k+1) = Phi x(k) + G_a u_a + G_b u_b``, state ``(x_1, x_2)``, ``x_2`` at the die.
    """
    if lag_s == 0.0:     # plug flow: the state is the delayed input
        g_b = np.ones(2) if frac < 1.0 else np.zeros(2)
        g_a = np.ones(2) - g_b if frac > 0.0 else np.zeros(2)
        return np.zeros((2, 2)), g_a, g_b
    a = np.array([[-1.0, 0.0], [1.0, -1.0]]) / lag_s
    b = np.array([1.0 / lag_s, 0.0])

    def gamma(h: float) -> tuple[np.ndarray, np.ndarray]:
        aug = np.zeros((3, 3))
        aug[:2, :2], aug[:2, 2] = a * h, b * h
        e = expm(aug)
        return e[:2, :2], e[:2, 2]

    phi, _ = gamma(ts)
    e_rest, _ = gamma(ts - frac * ts)
    _, g_first = gamma(frac * ts)
    _, g_b = gamma(ts - frac * ts)
    return phi, e_rest @ g_first, g_b


class _Lp:
    """The feasibility / target-seeking LP of one request at given ``n_L`` and ``d``.

    Sparse: the blend samples, the two lag states at every sample and the exact discrete
    dynamics as equality rows, so the band constraints are bounds of the die state. The
    horizon ends a little after the last free sample has reached the die, with *both* lag
    states inside the new band: with the blend then held at ``w_to`` (inside that band), the
    band is invariant for the two lags in series, so the die stays in it for good.
    """

    def __init__(self, model: BlendModel, r: _Request, band_lp: float,
                 monotone: bool) -> None:
        self.model, self.r = model, r
        rtd = model.rtd(r.feed)
        self.rtd = rtd
        q = rtd.dead_time_s / r.ts
        self.nd = int(math.floor(q + 1e-12))
        self.frac = max(0.0, q - self.nd)
        self.phi, self.g_a, self.g_b = _discretise(rtd.lag_s, r.ts, self.frac)
        self.n0 = int(math.floor(q)) + 1                    # first die sample that moves
        self.n_tail = self.nd + 2 + int(math.ceil(2.0 * rtd.lag_s / r.ts))
        self.n_ramp = int(math.ceil(abs(r.w_to - r.w_prev) / r.step - 1e-9))
        self.n_extra = int(math.ceil((rtd.dead_time_s + 4.0 * rtd.lag_s) / r.ts)) + \
            self.n_ramp + 1
        k, c_from = model.gain, math.log(r.mi_from)
        up, dn = math.log1p(band_lp) - _LP_INSET, math.log1p(-band_lp) + _LP_INSET

        def die_bounds(mi: float) -> tuple[float, float]:   # ln MI band -> die blend band
            lo_z = r.w_from + (math.log(mi) + dn - c_from) / k
            hi_z = r.w_from + (math.log(mi) + up - c_from) / k
            return min(lo_z, hi_z), max(lo_z, hi_z)
        self.old, self.new = die_bounds(r.mi_from), die_bounds(r.mi_to)
        if monotone and r.w_to != r.w_prev:
            # never back beyond where it starts (overshoot beyond the new grade is fine)
            self.w_box = (max(r.lo, r.w_prev), r.hi) if r.w_to > r.w_prev else \
                (r.lo, min(r.hi, r.w_prev))
        else:
            self.w_box = (r.lo, r.hi)
        # the input before t = 0 (index -1 = the last of the history), and the lag states
        self.past = np.r_[r.history] if r.history else np.zeros(0)
        x = np.array([r.w_from, r.w_from])
        for k in range(-self.past.size, 0):
            x = self.phi @ x + self.g_a * self.u_past(k - self.nd - 1) + \
                self.g_b * self.u_past(k - self.nd)
        self.x0 = x
        self.count = 0

    def u_past(self, j: int) -> float:
        """The blend fed at sample ``j < 0``."""
        return float(self.past[j]) if j >= -self.past.size else self.r.w_from

    def inside(self, ln_y: np.ndarray, band: tuple[float, float]) -> np.ndarray:
        """Whether die ln MI values lie in a die-blend ``band`` of this LP (with its inset)."""
        z = self.r.w_from + (ln_y - math.log(self.r.mi_from)) / self.model.gain
        return (z >= band[0]) & (z <= band[1])

    def solve(self, n_l: int, d: int, seek: bool = False) -> np.ndarray | None:
        """The blend samples ``w_0 .. w_{M-1}`` of a feasible plan, or None.

        ``seek``: minimise ``sum |w_k - w_to| + sum |w_k - w_{k-1}|`` (reach the target
        soon, with few and small moves) instead of a pure feasibility problem.
        """
        r = self.r
        m = n_l + d + self.n_extra                # free blend samples
        n = m + self.n_tail                       # die samples 0..n
        nx = n + 1
        na = 2 * m if seek else 0                 # |w - w_to| and |dw| auxiliaries
        nv = m + 2 * nx + na
        i1, i2 = m, m + nx
        # dynamics rows: x_s[k+1] - Phi_s x[k] - G_a,s w[k-nd-1] - G_b,s w[k-nd] = 0
        ks = np.arange(n)
        r_list, c_list, v_list, b_eq = [], [], [], np.zeros(2 * n)
        for s, off in ((0, i1), (1, i2)):
            rows = s * n + ks
            r_list += [rows, rows, rows]
            c_list += [off + ks + 1, i1 + ks, i2 + ks]
            v_list += [np.ones(n), np.full(n, -self.phi[s, 0]), np.full(n, -self.phi[s, 1])]
            for shift, gain in ((self.nd + 1, self.g_a[s]), (self.nd, self.g_b[s])):
                if gain == 0.0:
                    continue
                j = ks - shift
                inside = (j >= 0) & (j < m)
                r_list.append(rows[inside])
                c_list.append(j[inside])
                v_list.append(np.full(int(inside.sum()), -gain))
                past = np.array([self.u_past(int(i)) if i < 0 else 0.0 for i in j[j < 0]])
                b_eq[rows[j < 0]] += gain * past
                b_eq[rows[j >= m]] += gain * r.w_to
        a_eq = csr_matrix((np.concatenate(v_list), (np.concatenate(r_list),
                                                     np.concatenate(c_list))),
                          shape=(2 * n, nv))
        # rate limits between free samples: +-(w_j - w_{j-1}) <= step (or <= t_j with seek)
        j = np.arange(1, m)
        nr = m - 1
        rows = np.concatenate([np.arange(nr), np.arange(nr), nr + np.arange(nr),
                               nr + np.arange(nr)])
        cols = np.concatenate([j, j - 1, j, j - 1])
        vals = np.concatenate([np.ones(nr), -np.ones(nr), -np.ones(nr), np.ones(nr)])
        b_ub = np.full(2 * nr, r.step)
        c = np.zeros(nv)
        bounds = np.empty((nv, 2))
        bounds[:, 0], bounds[:, 1] = -np.inf, np.inf
        if seek:
            it, iu = m + 2 * nx + m, m + 2 * nx      # t_j (j = 1..m-1 at it + j - 1), u_k
            # |dw| <= t_j: replace the rate rows' right-hand side by the auxiliaries
            rows = np.concatenate([rows, np.arange(2 * nr)])
            cols = np.concatenate([cols, it + np.concatenate([j - 1, j - 1])])
            vals = np.concatenate([vals, -np.ones(2 * nr)])
            b_ub = np.zeros(2 * nr)
            # |w_k - w_to| <= u_k
            k = np.arange(m)
            rows = np.concatenate([rows, 2 * nr + k, 2 * nr + k, 2 * nr + m + k,
                                   2 * nr + m + k])
            cols = np.concatenate([cols, k, iu + k, k, iu + k])
            vals = np.concatenate([vals, np.ones(m), -np.ones(m), -np.ones(m), -np.ones(m)])
            b_ub = np.concatenate([b_ub, np.full(m, r.w_to), np.full(m, -r.w_to)])
            c[iu:iu + m] = 1.0
            c[it:it + m - 1] = 1.0
            bounds[iu:iu + m] = (0.0, np.inf)
            bounds[it:it + m - 1] = (0.0, r.step)
            bounds[it + m - 1] = (0.0, 0.0)           # unused slot
        a_ub = csr_matrix((vals, (rows, cols)), shape=(int(rows.max()) + 1 if rows.size else 0,
                                                        nv))
        lo_w, hi_w = self.w_box
        bounds[:m] = (lo_w, hi_w)
        bounds[0] = (max(lo_w, r.w_prev - r.step), min(hi_w, r.w_prev + r.step))
        bounds[m - 1] = (max(bounds[m - 1, 0], r.w_to - r.step),
                         min(bounds[m - 1, 1], r.w_to + r.step))
        if np.any(bounds[[0, m - 1], 0] > bounds[[0, m - 1], 1]):
            return None
        bounds[i1] = (self.x0[0], self.x0[0])                  # the state at t = 0
        bounds[i2] = (self.x0[1], self.x0[1])
        old = np.arange(self.n0, min(n_l, n) + 1)
        bounds[i2 + old] = self.old
        bounds[i2 + np.arange(max(n_l + d, 1), nx)] = self.new
        bounds[i1 + n] = self.new                              # invariance at the end
        self.count += 1
        res = linprog(c, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=bounds,
                      method='highs-ds')
        if res.status != 0:
            return None
        return np.clip(res.x[:m], r.lo, r.hi)


def plan_transition(model: BlendModel, w_from: float, w_to: float | None = None, *,
                    mi_to: float | None = None, mi_from: float | None = None,
                    bounds: tuple[float, float] = (0.0, 1.0), rate_per_s: float = 0.02,
                    ts_s: float = 2.0, feed_kg_h: float | None = None, band: float = 0.05,
                    band_margin: float = 0.0, monotone: bool = True,
                    history: object = None) -> TransitionPlan:
    """The grade change of least off-spec time (module docstring).

    Parameters
    ----------
    model : BlendModel
        The material model (mixing rule, RTD).
    w_from : float
        Blend the line runs at (steady state), HDPE1 mass fraction.
    w_to : float, optional
        Target blend; or
    mi_to : float, optional
        Target melt index, g/10 min: ``w_to = w_from + ln(mi_to / mi_from) / K``.
    mi_from : float, optional
        Melt index the line makes now, g/10 min (default the model's MI of ``w_from``): with
        a measured or set-point value the plan works in increments, so a steady model offset
        cancels.
    bounds : (float, float)
        Blend bounds, 0 <= min < max <= 1.
    rate_per_s : float
        Largest ``|dw/dt|``, mass fraction per s (the per-sample limit is ``rate t_s``).
    ts_s : float
        Sample time of the plan, s (the controller's).
    feed_kg_h : float, optional
        Feed rate, kg/h (default the model's nominal), constant during the change.
    band : float
        Relative half-width of the on-spec band (0.05 = +-5 %).
    band_margin : float
        Fraction of the band kept free in planning, [0, 1).
    monotone : bool
        Never move the blend back beyond the old grade (default). The unrestricted optimum
        first swings the blend towards the other bound to sweep the die MI across the old
        band, edge to edge: on the nominal 30 -> 70 % change that buys 4 s of off-spec
        (46 instead of 50 s) for a literal transition 22 s longer (130 instead of 108 s), and
        keeps the product at the band's edges for a minute, where any model error makes it
        off-spec.
    history : sequence of float, optional
        A change during a change: the blend fed over the last samples (oldest first, one per
        ``t_s``, the last one in force now), after a steady state on ``w_from`` at
        ``mi_from``. The material still on its way is then in the prediction, the old band
        plays no part and the plan is the least time until in the new band for good (its
        :class:`OffSpec` still counts from the new plan's start).

    Returns
    -------
    TransitionPlan
        ``method = 'lp'``; ``blend`` starts within one rate step of ``w_prev`` (``w_from``,
        or the last of the history) and ends on ``w_to``.

    Raises
    ------
    TransitionInfeasible
        Invalid arguments, a start or target blend outside the bounds (the message names the
        blend and the bounds).
    """
    t0 = time.perf_counter()
    r = _request(model, w_from, w_to, mi_to, mi_from, bounds, rate_per_s, ts_s, feed_kg_h,
                 band, history)
    margin = _num('band_margin', band_margin)
    if not 0.0 <= margin < 1.0:
        raise TransitionInfeasible(f'band_margin: must be in [0, 1), got {margin:g}')
    band_lp = r.band * (1.0 - margin)
    if not r.history and abs(r.w_to - r.w_from) <= 1e-12:
        return _build(model, r, np.full(1, r.w_to), 'lp', t0, 0)
    lp = _Lp(model, r, band_lp, monotone)
    n_ramp = int(math.ceil(abs(r.w_to - r.w_prev) / r.step - 1e-9))
    step = _ramp(r, n_ramp + _settle_samples(model, r))   # the naive step: feasible
    y = _predict(model, r, step)
    in_old = _in_band(y, r.mi_from, band_lp) & lp.inside(y, lp.old)
    in_new = _in_band(y, r.mi_to, band_lp) & lp.inside(y, lp.new)
    if r.history:
        # a change during a change: the least time until in the new band for good
        if np.all(in_new[1:]):
            return _build(model, r, step, 'lp', t0, 0)
        e_lo, e_hi = 0, int(np.flatnonzero(~in_new)[-1] + 1)
        while e_hi - e_lo > 1:
            mid = (e_lo + e_hi) // 2
            if lp.solve(-1, mid + 1) is not None:
                e_hi = mid
            else:
                e_lo = mid
        n_l, d = -1, e_hi + 1
    else:
        if not np.any(~in_old & ~in_new):      # the step is never off-spec: nothing to gain
            return _build(model, r, step, 'lp', t0, 0)
        leave = int(np.flatnonzero(~in_old)[0])
        enter = int(np.flatnonzero(~in_new)[-1] + 1)
        # the full-rate ramp to the bound: no plan enters the new band before it does (the
        # RTD's pulse response is positive), and the optimum is usually close to it
        fast = _ramp(dataclasses.replace(r, w_to=r.hi if r.w_to > r.w_from else r.lo),
                     step.size)
        y_fast = _predict(model, r, fast)
        out_fast = np.flatnonzero(~(_in_band(y_fast, r.mi_from, band_lp) &
                                    lp.inside(y_fast, lp.old)))
        leave_fast = int(out_fast[0]) if out_fast.size else leave
        reached = np.flatnonzero(lp.inside(y_fast, lp.new) &
                                 _in_band(y_fast, r.mi_to, band_lp))
        enter_fast = int(reached[0]) if reached.size else enter
        # room to pre-shape the die MI inside the old band before leaving it; there the
        # naive step, delayed, is feasible for d = enter - leave + 1
        n_l_hi = max(leave - 1, 0) + int(math.ceil(0.5 * lp.rtd.mean_s / r.ts))
        d = _least(lambda x: lp.solve(n_l_hi, x) is not None, enter_fast - leave_fast + 1,
                   0, max(1, enter - leave + 1))
        n_l = max(0, _least(lambda x: lp.solve(max(x, 0), d) is not None, leave_fast - 1,
                            max(-1, enter_fast - d - 1), n_l_hi))
    blend = lp.solve(n_l, d, seek=True)
    if blend is None:
        blend = lp.solve(n_l, d)
    if blend is None:       # numerical trouble only: the naive step is the fallback
        return _build(model, r, step, 'step (LP failed)', t0, lp.count)
    full = np.concatenate([blend, np.full(_settle_samples(model, r), r.w_to)])
    return _build(model, r, full, 'lp', t0, lp.count)


def setpoint_trajectory(plan: TransitionPlan, value_from: float, value_to: float
                        ) -> np.ndarray:
    """A set-point that follows the predicted die material, sampled like ``plan.times_s``.

    ``value_from + progress(t) (value_to - value_from)`` with the plan's normalised
    transition of ``ln MI`` at the die (:attr:`TransitionPlan.progress`): for a downstream
    controller's set-point that depends on the material (T_m or P_m of the MPC: both fall
    as the MI rises, THESIS.md sec. 8), so it is moved with the material instead of
    fighting it.

    Raises
    ------
    ValueError
        Non-finite values.
    """
    a, b = float(value_from), float(value_to)
    if not (math.isfinite(a) and math.isfinite(b)):
        raise ValueError(f'value_from, value_to: must be finite, got {value_from!r}, '
                         f'{value_to!r}')
    return a + plan.progress * (b - a)
