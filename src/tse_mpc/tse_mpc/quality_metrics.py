"""Figures of a quality run: estimate errors, off-spec product, what the actuators received.

Plain numpy on the arrays of :class:`tse_mpc.quality_loop.QualityRecord` (or a bag resampled
to them).  Three measures:

- :func:`estimate_rmse`: root-mean-square error of a melt-index estimate against the true
  die MI (a simulated line has it), g/10 min;
- :func:`measured_off_spec`: the off-spec interval of one grade change on the TRUE die MI,
  with the band rule of the planner (:func:`tse_mpc.grade_transition.score_off_spec`)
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

    ``transition_s`` / ``transition_kg``: from the change until the die MI enters the new
    grade's band and stays in it for ``hold_s`` (``inf`` when it never does before the end);
    ``off_spec_s`` / ``off_spec_kg``: the time in neither grade's band during the transition
    (until the end of the window when it never settles) and the feed over it, the figures of
    the grade change; ``after_s`` / ``after_kg``: the time out of the new band after the
    transition until the end of the window (a steady-state quality figure: the estimate's
    and the loop's errors, not the change); ``excursions``: how often the MI left the new
    band after the transition.
    """

    transition_s: float
    transition_kg: float
    off_spec_s: float
    off_spec_kg: float
    settled: bool
    after_s: float
    after_kg: float
    excursions: int

    def to_dict(self) -> dict[str, float | bool]:
        return asdict(self)


def measured_off_spec(t_s: np.ndarray, mi: np.ndarray, feed_kg_h: np.ndarray,
                      t_change_s: float, t_end_s: float, mi_from: float, mi_to: float,
                      band: float = 0.05, hold_s: float = 600.0) -> OffSpecMeasured:
    """Off-spec figures of the change at ``t_change_s`` evaluated until ``t_end_s``.

    ``t_s`` must be uniformly sampled (the soft-sensor tick); each sample stands for the
    interval after it. The band rule is the planner's
    (:func:`tse_mpc.grade_transition.score_off_spec`).
    """
    t, y, f = (np.asarray(a, float) for a in (t_s, mi, feed_kg_h))
    sel = (t >= t_change_s - _TOL) & (t < t_end_s - _TOL)
    if sel.sum() < 2:
        raise ValueError(f'no samples between {t_change_s:g} and {t_end_s:g} s')
    ts = float(np.median(np.diff(t[sel])))
    y, f = y[sel], f[sel]
    y_log = np.log(y)

    def inside(mi_grade: float) -> np.ndarray:
        c = math.log(mi_grade)
        return (y_log >= c + math.log1p(-band)) & (y_log <= c + math.log1p(band))

    in_old, in_new = inside(mi_from), inside(mi_to)
    per_sample_kg = f * ts / 3600.0
    off = ~in_old & ~in_new
    need = max(1, int(round(hold_s / ts)))
    run = np.convolve(in_new.astype(int), np.ones(need, int), 'valid')   # window sums
    ok = np.flatnonzero(run == need)
    if ok.size:
        k = int(ok[0])
        transition, kg = k * ts, float(per_sample_kg[:k].sum())
        after = in_new[k:]
        excursions = int(np.count_nonzero(after[:-1] & ~after[1:]))     # in -> out
    else:
        k = y.size
        transition, kg, excursions = math.inf, math.inf, 0
    out_after = ~in_new[k:]
    return OffSpecMeasured(transition, kg, float(off[:k].sum() * ts),
                           float(per_sample_kg[:k][off[:k]].sum()), bool(ok.size),
                           float(out_after.sum() * ts),
                           float(per_sample_kg[k:][out_after].sum()), excursions)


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
                max_rate_per_s: float, t_from_s: float = -math.inf,
                quantum_s: float = 0.0) -> WireChecks:
    """Violations of ``[low, high]`` and of the rate limit on a received command series.

    ``t_s``, ``u``: every command the actuator received and when (s); NaN entries count as
    bound violations (a command that is not a number reached the actuator). The rate rule
    compares each change with ``max_rate_per_s`` times the time since the previous change
    plus ``quantum_s``, the resolution of the stamps (0 for the pure loops, whose times are
    exact; :data:`tse_mpc.loop_metrics.STAMP_QUANTUM_S` for a recorded run, as
    :func:`tse_mpc.loop_metrics.command_checks`). ``max_rate_used`` is the largest
    ``|du| / (dt + quantum_s)`` seen, per s (above ``max_rate_per_s``: a violation).
    """
    t, v = np.asarray(t_s, float), np.asarray(u, float)
    counted = t >= t_from_s
    bound = int(np.sum(counted & (~np.isfinite(v) | (v < low - _TOL) | (v > high + _TOL))))
    if v.size < 2:
        return WireChecks(0, bound, 0, 0.0, low, high)
    # the spacing of a change is measured from the change before it, also when that one
    # lies before t_from_s (a window must not make a move look faster than it was)
    change = np.flatnonzero(np.diff(v) != 0.0) + 1
    rate_bad, used, n_changes = 0, 0.0, 0
    t_prev, v_prev = t[0], v[0]
    for i in change:
        if counted[i]:
            dt = max(t[i] - t_prev, 0.0)
            du = abs(v[i] - v_prev)
            used = max(used, du / max(dt + quantum_s, 1e-12))
            n_changes += 1
            if du > max_rate_per_s * (dt + quantum_s) + 1e-9:
                rate_bad += 1
        t_prev, v_prev = t[i], v[i]
    return WireChecks(n_changes, bound, rate_bad, float(used), low, high)
