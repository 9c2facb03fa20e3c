"""Figures of a quality run: estimate errors, off-spec product, what the actuators received.

Plain numpy on the arrays of :class:`tse_mpc.quality_loop.QualityRecord` (or a bag resampled
to them).  Three measures:

- :func:`estimate_rmse`: root-mean-square error of a melt-index estimate against the true
  die MI (a simulated line has it), g/10 min;
- :func:`measured_off_spec`: the off-spec interval of one grade change on the TRUE die MI,
  with the same band rule as the planner (:func:`tse_mpc.grade_transition.score_off_spec`)
  and the off-spec mass from the delivered feed rate;
- :func:`wire_checks`: bound and rate violations of a command as the actuator received it,
  at its true spacing: every change of the command is compared with the rate limit times the
  time since the previous change (a controller's move of ``rate * t_s`` at one sample is
  allowed, two moves closer than their limit are not).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from tse_mpc.grade_transition import score_off_spec

__all__ = ['OffSpecMeasured', 'WireChecks', 'estimate_rmse', 'measured_off_spec', 'wire_checks']

_TOL = 1e-9


def estimate_rmse(t_s: np.ndarray, truth: np.ndarray, estimate: np.ndarray,
                  t_from_s: float = -math.inf) -> tuple[float, int]:
    """``(rmse, n)`` of ``estimate - truth`` over the samples from ``t_from_s`` on.

    A sample where the estimate is NaN (no estimate yet) counts as missing and makes the
    result NaN when it falls inside the window: an estimator is scored on every sample.
    """
    t, y, e = (np.asarray(a, float) for a in (t_s, truth, estimate))
    sel = (t >= t_from_s) & np.isfinite(y)
    if not sel.any():
        return math.nan, 0
    d = e[sel] - y[sel]
    return float(np.sqrt(np.mean(d * d))), int(sel.sum())


@dataclass(frozen=True)
class OffSpecMeasured:
    """Off-spec figures of one measured grade change (s from the change, kg).

    ``transition_s`` is the literal figure: from the change until the die MI is in the new
    grade's band for good; ``off_spec_s`` / ``off_spec_kg`` count the time in neither grade's
    band (and the feed over it); ``inf`` when the run ends before the MI settles.
    """

    transition_s: float
    transition_kg: float
    off_spec_s: float
    off_spec_kg: float
    settled: bool

    def to_dict(self) -> dict[str, float | bool]:
        return asdict(self)


def measured_off_spec(t_s: np.ndarray, mi: np.ndarray, feed_kg_h: np.ndarray,
                      t_change_s: float, t_end_s: float, mi_from: float, mi_to: float,
                      band: float = 0.05) -> OffSpecMeasured:
    """Off-spec figures of the change at ``t_change_s`` evaluated until ``t_end_s``.

    ``t_s`` must be uniformly sampled (the soft-sensor tick); each sample stands for the
    interval after it.
    """
    t, y, f = (np.asarray(a, float) for a in (t_s, mi, feed_kg_h))
    sel = (t >= t_change_s - _TOL) & (t < t_end_s - _TOL)
    if sel.sum() < 2:
        raise ValueError(f'no samples between {t_change_s:g} and {t_end_s:g} s')
    ts = float(np.median(np.diff(t[sel])))
    y, f = y[sel], f[sel]
    s = score_off_spec(y, mi_from, mi_to, band, ts, 1.0)
    y_log = np.log(y)

    def inside(mi_grade: float) -> np.ndarray:      # the planner's rule (score_off_spec)
        c = math.log(mi_grade)
        return (y_log >= c + math.log1p(-band)) & (y_log <= c + math.log1p(band))

    in_old, in_new = inside(mi_from), inside(mi_to)
    per_sample_kg = f * ts / 3600.0
    off = ~in_old & ~in_new
    off_kg = float(per_sample_kg[off].sum())
    settled = math.isfinite(s.literal_s)
    n_lit = int(round(s.literal_s / ts)) if settled else y.size
    lit_kg = float(per_sample_kg[:n_lit].sum())
    return OffSpecMeasured(s.literal_s, lit_kg if settled else math.inf, s.duration_s,
                           off_kg, settled)


@dataclass(frozen=True)
class WireChecks:
    """Bound and rate checks of a command as received (see :func:`wire_checks`)."""

    changes: int
    bound_violations: int
    rate_violations: int
    max_rate_used: float
    low: float
    high: float

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def wire_checks(t_s: np.ndarray, u: np.ndarray, low: float, high: float,
                max_rate_per_s: float, t_from_s: float = -math.inf) -> WireChecks:
    """Violations of ``[low, high]`` and of the rate limit on a received command series.

    ``t_s``, ``u``: every command the actuator received and when (s); NaN entries count as
    bound violations (a command that is not a number reached the actuator). The rate rule
    compares each change with ``max_rate_per_s`` times the time since the previous change.
    ``max_rate_used`` is the largest ``|du| / dt`` seen, per s.
    """
    t, v = np.asarray(t_s, float), np.asarray(u, float)
    sel = t >= t_from_s
    t, v = t[sel], v[sel]
    bound = int(np.sum(~np.isfinite(v) | (v < low - _TOL) | (v > high + _TOL)))
    if v.size < 2:
        return WireChecks(0, bound, 0, 0.0, low, high)
    change = np.flatnonzero(np.diff(v) != 0.0) + 1
    rate_bad, used = 0, 0.0
    t_prev, v_prev = t[0], v[0]
    for i in change:
        dt = max(t[i] - t_prev, 1e-12)
        du = abs(v[i] - v_prev)
        used = max(used, du / dt)
        if du > max_rate_per_s * dt + 1e-9:
            rate_bad += 1
        t_prev, v_prev = t[i], v[i]
    return WireChecks(int(change.size), bound, rate_bad, float(used), low, high)
