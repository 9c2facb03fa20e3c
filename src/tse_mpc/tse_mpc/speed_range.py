"""Scenario ``speed_range``: a T_m set-point staircase over the three ch. 7 regimes, metrics.

The staircase (like thesis Fig. 7.11-7.12) starts at the ``thesis_ch7`` plant's rest point
(N = 140 rpm, T_m = 210.32 degC), climbs into regime 3 (N about 155 rpm), comes back through
regime 2 to the regime 1/2 boundary and deep into regime 1 (N about 106 rpm), then returns.
Set-points come from the plant's static map T_m(N) of eq. 7.3 (slope only about 0.014
degC/rpm between 110 and 130 rpm, because the centre temperatures of Table 7.2 rise less
than the local gains predict).

:func:`speed_range_metrics` computes, from a closed-loop record (pure Python or a bag):
IAE, the worst inverse-response dip and overshoot at set-point steps whose screw-speed
trajectory crosses a regime, total variation of N, the largest |dN|, and constraint
violations. No ROS and no plant import here: the runner hands in arrays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tse_mpc.memberships import RegimeMemberships
from tse_mpc.npi_control import SpeedLimits

__all__ = ['SetpointStep', 'Staircase', 'speed_range_staircase', 'ClosedLoopRecord',
           'StepMetrics', 'ScenarioMetrics', 'speed_range_metrics', 'moving_average',
           'noise_band_c']


@dataclass(frozen=True)
class SetpointStep:
    """One tread of the staircase: T_m set-point ``setpoint_c`` (degC) from ``start_s`` (s)."""

    start_s: float
    setpoint_c: float
    label: str = ''


@dataclass(frozen=True)
class Staircase:
    """A piecewise-constant set-point schedule.

    Parameters
    ----------
    steps : tuple of SetpointStep
        Strictly increasing start times, the first at 0 s.
    duration_s : float
        End of the scenario (s), after the last start.
    """

    steps: tuple[SetpointStep, ...]
    duration_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, 'steps', tuple(self.steps))
        if not self.steps or self.steps[0].start_s != 0.0:
            raise ValueError('steps: the first step must start at 0 s')
        starts = [s.start_s for s in self.steps]
        if any(b <= a for a, b in zip(starts, starts[1:])):
            raise ValueError(f'steps: start times must increase strictly, got {starts}')
        if not all(math.isfinite(s.setpoint_c) for s in self.steps):
            raise ValueError('steps: set-points must be finite')
        if not (math.isfinite(self.duration_s) and self.duration_s > starts[-1]):
            raise ValueError(f'duration_s must be after the last start {starts[-1]} s, got '
                             f'{self.duration_s}')

    def setpoint_at(self, t_s: float | ArrayLike) -> float | NDArray[np.float64]:
        """Set-point (degC) in force at ``t_s`` (s); vectorised."""
        starts = np.array([s.start_s for s in self.steps])
        values = np.array([s.setpoint_c for s in self.steps])
        idx = np.clip(np.searchsorted(starts, np.asarray(t_s, float), side='right') - 1,
                      0, len(starts) - 1)
        out = values[idx]
        return float(out) if np.ndim(out) == 0 else out

    def windows(self) -> list[tuple[float, float, SetpointStep]]:
        """(start, end, step) of every tread."""
        ends = [s.start_s for s in self.steps[1:]] + [self.duration_s]
        return [(s.start_s, e, s) for s, e in zip(self.steps, ends)]


def speed_range_staircase(hold_s: float = 900.0, settle_s: float = 600.0) -> Staircase:
    """The ``speed_range`` staircase (T_m set-points, degC) for the ``thesis_ch7`` plant.

    Parameters
    ----------
    hold_s : float
        Duration of each tread after the first (s); 900 s covers the slow regime-1/2
        transitions (about 6 local time constants).
    settle_s : float
        First tread at the rest point (s).

    Returns
    -------
    Staircase
        Treads (N where the static map gives the set-point): 210.32 (140 rpm), 211.57 (155,
        regime 3), 210.32 (140), 209.5 (130, regime 2), 209.25 (about 118, regime 1/2
        boundary), 208.3 (about 105, regime 1), 209.5 (130), 210.32 (140).
    """
    values = [(210.32, 'rest 140 rpm'), (211.57, 'regime 3, 155 rpm'),
              (210.32, 'back to 140 rpm'), (209.5, 'regime 2, 130 rpm'),
              (209.25, 'regime 1/2 boundary, ~118 rpm'), (208.3, 'regime 1, ~105 rpm'),
              (209.5, 'regime 2, 130 rpm'), (210.32, 'back to 140 rpm')]
    steps = [SetpointStep(0.0, values[0][0], values[0][1])]
    t = settle_s
    for v, label in values[1:]:
        steps.append(SetpointStep(t, v, label))
        t += hold_s
    return Staircase(tuple(steps), duration_s=t)


def moving_average(x: ArrayLike, n: int) -> NDArray[np.float64]:
    """Causal moving average over ``n`` samples (shorter at the start)."""
    x = np.asarray(x, dtype=float)
    if n <= 1:
        return x.copy()
    c = np.cumsum(np.r_[0.0, x])
    idx = np.arange(1, x.size + 1)
    lo = np.maximum(idx - n, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def noise_band_c(white_std_c: float, surging_std_c: float = 0.0, k_sigma: float = 2.0
                 ) -> float:
    """Half-width of the T_m noise band: k sigma of the plant's fast noise (degC)."""
    return k_sigma * math.hypot(white_std_c, surging_std_c)


@dataclass
class ClosedLoopRecord:
    """Samples of one closed-loop run at the plant rate.

    Attributes
    ----------
    time_s, melt_temperature_c, setpoint_c, screw_speed_rpm, command_rpm : ndarray
        Time (s), measured T_m (degC), set-point (degC), measured N (rpm), commanded N as sent
        to the drive (rpm).
    weights : ndarray, shape (n, M)
        Scheduler weights h_i.
    """

    time_s: NDArray[np.float64]
    melt_temperature_c: NDArray[np.float64]
    setpoint_c: NDArray[np.float64]
    screw_speed_rpm: NDArray[np.float64]
    command_rpm: NDArray[np.float64]
    weights: NDArray[np.float64]

    def __post_init__(self) -> None:
        n = np.asarray(self.time_s).size
        for f in ('time_s', 'melt_temperature_c', 'setpoint_c', 'screw_speed_rpm',
                  'command_rpm'):
            arr = np.asarray(getattr(self, f), dtype=float)
            if arr.shape != (n,):
                raise ValueError(f'{f}: expected shape ({n},), got {arr.shape}')
            setattr(self, f, arr)
        w = np.asarray(self.weights, dtype=float)
        if w.ndim != 2 or w.shape[0] != n:
            raise ValueError(f'weights: expected shape ({n}, M), got {w.shape}')
        self.weights = w


@dataclass(frozen=True)
class StepMetrics:
    """Per-tread response figures."""

    label: str
    start_s: float
    setpoint_c: float
    direction: int              # +1 up, -1 down, 0 first tread
    regimes_crossed: tuple[int, ...]   # dominant regimes visited during the tread
    inverse_dip_c: float        # largest move against the set-point direction (degC)
    overshoot_c: float          # largest excursion beyond the new set-point (degC)
    iae_c_s: float


@dataclass(frozen=True)
class ScenarioMetrics:
    """The comparison figures of the ``speed_range`` scenario."""

    iae_c_s: float
    worst_crossing_dip_c: float
    worst_crossing_overshoot_c: float
    total_variation_rpm: float
    max_abs_dn_rpm: float            # largest command change over one controller sample
    max_rate_rpm_s: float            # largest |dN/dt| of the command between two records
    bound_violations: int
    rate_violations: int
    noise_band_c: float
    steps: tuple[StepMetrics, ...] = field(default=())

    def row(self) -> dict[str, float]:
        """The table row (name -> value)."""
        return {'IAE degC*s': self.iae_c_s, 'worst dip degC': self.worst_crossing_dip_c,
                'worst overshoot degC': self.worst_crossing_overshoot_c,
                'TV(N) rpm': self.total_variation_rpm, 'max|dN| rpm': self.max_abs_dn_rpm,
                'max|dN/dt| rpm/s': self.max_rate_rpm_s,
                'violations': self.bound_violations + self.rate_violations}


def speed_range_metrics(rec: ClosedLoopRecord, staircase: Staircase,
                        memberships: RegimeMemberships, limits: SpeedLimits,
                        noise_band: float, controller_ts_s: float = 4.0,
                        smooth_s: float = 10.0) -> ScenarioMetrics:
    """Metrics of one run (see module docstring).

    Parameters
    ----------
    rec : ClosedLoopRecord
        Uniformly sampled run.
    staircase : Staircase
        The set-point schedule the run followed.
    memberships : RegimeMemberships
        To find the regimes each tread visits (dominant regime of the measured N).
    limits : SpeedLimits
        Bounds and rate limit to count violations (tolerance 1e-6 rpm).
    noise_band : float
        Reported with the metrics (degC), see :func:`noise_band_c`.
    controller_ts_s : float
        Controller sample time (s): max |dN| is the largest change of the command over one
        controller sample.
    smooth_s : float
        Dips and overshoots are measured on a causal moving average of T_m over this window
        (s), so white sensor noise does not count as a kick.

    Returns
    -------
    ScenarioMetrics
    """
    t = rec.time_s
    if t.size < 2:
        raise ValueError('rec: need at least two samples')
    dt = float(np.median(np.diff(t)))
    err = np.abs(rec.setpoint_c - rec.melt_temperature_c)
    y_s = moving_average(rec.melt_temperature_c, max(1, int(round(smooth_s / dt))))
    dom = np.argmax(memberships.weights(rec.screw_speed_rpm), axis=1)
    steps = []
    prev_sp = None
    for start, end, st in staircase.windows():
        sel = (t >= start) & (t < end)
        if not np.any(sel):
            continue
        i0 = int(np.argmax(sel))
        direction = 0 if prev_sp is None else int(np.sign(st.setpoint_c - prev_sp))
        y0 = y_s[i0]
        ys = y_s[sel]
        if direction == 0:
            dip = over = 0.0
        else:
            dip = max(0.0, float(np.max(-direction * (ys - y0))))
            over = max(0.0, float(np.max(direction * (ys - st.setpoint_c))))
        visited = tuple(int(v) for v in np.unique(dom[sel]))
        steps.append(StepMetrics(label=st.label, start_s=start, setpoint_c=st.setpoint_c,
                                 direction=direction, regimes_crossed=visited,
                                 inverse_dip_c=dip, overshoot_c=over,
                                 iae_c_s=float(np.sum(err[sel]) * dt)))
        prev_sp = st.setpoint_c
    crossing = [s for s in steps if s.direction != 0 and len(s.regimes_crossed) > 1]
    u = rec.command_rpm
    du = np.diff(u)
    tol = 1e-6
    bound_v = int(np.sum((u < limits.u_min_rpm - tol) | (u > limits.u_max_rpm + tol)))
    rate_v = int(np.sum(np.abs(du) > limits.rate_rpm_s * np.diff(t) + tol))
    n_ts = max(1, int(round(controller_ts_s / dt)))
    du_ts = u[n_ts:] - u[:-n_ts] if u.size > n_ts else du
    return ScenarioMetrics(
        iae_c_s=float(np.sum(err) * dt),
        worst_crossing_dip_c=max((s.inverse_dip_c for s in crossing), default=0.0),
        worst_crossing_overshoot_c=max((s.overshoot_c for s in crossing), default=0.0),
        total_variation_rpm=float(np.sum(np.abs(du))),
        max_abs_dn_rpm=float(np.max(np.abs(du_ts))) if du_ts.size else 0.0,
        max_rate_rpm_s=float(np.max(np.abs(du) / np.diff(t))) if du.size else 0.0,
        bound_violations=bound_v, rate_violations=rate_v, noise_band_c=float(noise_band),
        steps=tuple(steps))
