"""Scenario ``speed_range``: a T_m set-point staircase over the three ch. 7 regimes, metrics.

The staircase (like thesis Fig. 7.11-7.12) starts at the ``thesis_ch7`` plant's rest point
(N = 140 rpm, T_m = 210.32 degC), climbs into regime 3 (N about 155 rpm), comes back through
regime 2 to the regime 1/2 boundary and deep into regime 1 (N about 106 rpm), then returns.
Set-points come from the plant's static map T_m(N) of eq. 7.3 (slope only about 0.014
degC/rpm between 110 and 130 rpm, because the centre temperatures of Table 7.2 rise less
than the local gains predict).

:func:`speed_range_metrics` computes, from a closed-loop record (pure Python or a bag):
IAE, the worst inverse-response dip and overshoot at set-point steps that cross regimes (some
weight h_i changes by more than ``crossing_threshold``, default 0.25, during the tread: N
passes a regime centre or boundary), the worst kick (the overshoot within
:data:`KICK_WINDOW_S` of such a step), total variation
of N, the largest |dN| over one controller sample, and constraint violations, counted on what
the plant received (its applied N when the record has it, and the measured N against the
bounds widened by :data:`tse_mpc.loop_metrics.MEASURED_TOL`), not on the limiter's output.
No ROS and no plant import here: the runner hands in arrays.

For the full node graph, :func:`scenario_actions` turns the staircase into scenario-runner
actions and :func:`speed_range_report` is the runner's report function (reads the bag).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from tse_mpc.loop_metrics import (
    MEASURED_TOL, CommandLimits, command_checks, measured_bound_checks)
from tse_mpc.memberships import RegimeMemberships
from tse_mpc.npi_control import SpeedLimits

__all__ = ['SetpointStep', 'Staircase', 'speed_range_staircase', 'scenario_actions',
           'ClosedLoopRecord', 'KICK_WINDOW_S',
           'StepMetrics', 'ScenarioMetrics', 'speed_range_metrics', 'moving_average',
           'noise_band_c', 'plot_speed_range', 'speed_range_report']

# The kick of a set-point step is its overshoot within the first 300 s, a third of a 900 s
# tread. The n-PI's kicks peak 68-83 s after the step and the n-MPC's step responses are over
# within about 270 s; later excursions beyond the set-point are the plant's hour-scale
# wander (the worst whole-tread overshoot of the global n-MPC came 518 / 894 / 883 s after
# the step on seeds 0-2 of the pure bench), which the fast-noise band does not contain.
KICK_WINDOW_S = 300.0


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


def scenario_actions(staircase: Staircase | None = None, node: str = '{controller}',
                     enable_at_s: float = 5.0) -> list[dict]:
    """The staircase as scenario-runner actions (``tse_bringup.scenario`` YAML format).

    Enables the controller node at ``enable_at_s`` (``~/enable``, SetBool), sets its first
    set-point at the same time and every later one at its start time (parameter
    ``setpoint.melt_temperature``).
    """
    st = staircase or speed_range_staircase()
    acts: list[dict] = [
        {'t': float(enable_at_s), 'set': {'node': node, 'param': 'setpoint.melt_temperature',
                                          'value': float(st.steps[0].setpoint_c)}},
        {'t': float(enable_at_s), 'call': {'service': f'{node}/enable', 'type': 'SetBool',
                                           'data': True}}]
    for step in st.steps[1:]:
        acts.append({'t': float(step.start_s), 'set': {
            'node': node, 'param': 'setpoint.melt_temperature',
            'value': float(step.setpoint_c)}})
    return acts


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
    applied_rpm : ndarray or None
        The screw-speed command the plant applied over each step (after its own rejection and
        clamping; :func:`tse_mpc.closed_loop.run_closed_loop` records it); None: not known,
        violations are then counted on ``command_rpm``.
    """

    time_s: NDArray[np.float64]
    melt_temperature_c: NDArray[np.float64]
    setpoint_c: NDArray[np.float64]
    screw_speed_rpm: NDArray[np.float64]
    command_rpm: NDArray[np.float64]
    weights: NDArray[np.float64]
    applied_rpm: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        n = np.asarray(self.time_s).size
        for f in ('time_s', 'melt_temperature_c', 'setpoint_c', 'screw_speed_rpm',
                  'command_rpm', 'applied_rpm'):
            if f == 'applied_rpm' and self.applied_rpm is None:
                continue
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
    weight_change: float        # largest |h_i(t) - h_i(start)| during the tread
    inverse_dip_c: float        # largest move against the set-point direction (degC)
    overshoot_c: float          # largest excursion beyond the new set-point (degC)
    iae_c_s: float
    overshoot_at_s: float = 0.0     # when the largest excursion was, after the step (s)
    kick_c: float = 0.0             # largest excursion within the kick window (degC)


@dataclass(frozen=True)
class ScenarioMetrics:
    """The comparison figures of the ``speed_range`` scenario."""

    iae_c_s: float
    worst_crossing_dip_c: float
    worst_crossing_overshoot_c: float
    total_variation_rpm: float
    max_abs_dn_rpm: float            # largest command change over one controller sample
    max_rate_rpm_s: float            # largest |dN/dt| of the command between two records
    bound_violations: int            # of the applied N (the command when not recorded)
    rate_violations: int             # of the applied N, at the true spacing
    noise_band_c: float
    steps: tuple[StepMetrics, ...] = field(default=())
    measured_bound_violations: int = 0   # measured N outside the bounds +- its tolerance
    worst_crossing_kick_c: float = 0.0   # overshoot within KICK_WINDOW_S of a crossing step

    def row(self) -> dict[str, float]:
        """The table row (name -> value)."""
        return {'IAE degC*s': self.iae_c_s, 'worst dip degC': self.worst_crossing_dip_c,
                'worst overshoot degC': self.worst_crossing_overshoot_c,
                'worst kick degC': self.worst_crossing_kick_c,
                'TV(N) rpm': self.total_variation_rpm, 'max|dN| rpm': self.max_abs_dn_rpm,
                'max|dN/dt| rpm/s': self.max_rate_rpm_s,
                'violations': self.bound_violations + self.rate_violations
                + self.measured_bound_violations}


def speed_range_metrics(rec: ClosedLoopRecord, staircase: Staircase,
                        memberships: RegimeMemberships, limits: SpeedLimits,
                        noise_band: float, controller_ts_s: float = 4.0,
                        smooth_s: float = 10.0, crossing_threshold: float = 0.25,
                        measured_tol_rpm: float = MEASURED_TOL['N'],
                        kick_window_s: float = KICK_WINDOW_S) -> ScenarioMetrics:
    """Metrics of one run (see module docstring).

    Parameters
    ----------
    rec : ClosedLoopRecord
        Uniformly sampled run.
    staircase : Staircase
        The set-point schedule the run followed.
    memberships : RegimeMemberships
        To name the dominant regimes each tread visits (from the measured N).
    limits : SpeedLimits
        Bounds and rate limit to count violations on the plant's applied N
        (``rec.applied_rpm``, else the command): a bound beyond 1e-6 rpm, a move beyond
        ``rate * dt`` between two steps ``dt`` apart (the plant steps are exact: no stamp
        tolerance). The measured N counts against the bounds widened by
        ``measured_tol_rpm``.
    noise_band : float
        Reported with the metrics (degC), see :func:`noise_band_c`.
    controller_ts_s : float
        Controller sample time (s): max |dN| is the largest change of the command over one
        controller sample.
    smooth_s : float
        Dips and overshoots are measured on a causal moving average of T_m over this window
        (s), so white sensor noise does not count as a kick.
    crossing_threshold : float
        A tread crosses regimes when a weight of ``rec.weights`` changes by more than this.
    measured_tol_rpm : float
        Tolerance of the measured N against the bounds (rpm): the drive offset and sensor
        noise (:data:`tse_mpc.loop_metrics.MEASURED_TOL`).
    kick_window_s : float
        The kick of a step is its overshoot within this time after it (s); the overshoot
        over the whole tread is reported too (``overshoot_c``, ``overshoot_at_s``).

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
            dip = over = kick = over_at = 0.0
        else:
            dip = max(0.0, float(np.max(-direction * (ys - y0))))
            beyond = direction * (ys - st.setpoint_c)
            k = int(np.argmax(beyond))
            over, over_at = max(0.0, float(beyond[k])), float(t[sel][k] - start)
            early = t[sel] < start + kick_window_s
            kick = max(0.0, float(np.max(beyond[early])))
        visited = tuple(int(v) for v in np.unique(dom[sel]))
        w = rec.weights[sel]
        dw = float(np.max(np.abs(w - w[0]))) if w.size else 0.0
        steps.append(StepMetrics(label=st.label, start_s=start, setpoint_c=st.setpoint_c,
                                 direction=direction, regimes_crossed=visited,
                                 weight_change=dw, inverse_dip_c=dip, overshoot_c=over,
                                 iae_c_s=float(np.sum(err[sel]) * dt),
                                 overshoot_at_s=over_at, kick_c=kick))
        prev_sp = st.setpoint_c
    crossing = [s for s in steps if s.direction != 0 and s.weight_change > crossing_threshold]
    u = rec.command_rpm
    du = np.diff(u)
    env = CommandLimits(limits.u_min_rpm, limits.u_max_rpm, limits.rate_rpm_s, 1.0)
    applied = command_checks(t, rec.command_rpm if rec.applied_rpm is None
                             else rec.applied_rpm, env)
    measured = measured_bound_checks(t, rec.screw_speed_rpm, env, measured_tol_rpm)
    n_ts = max(1, int(round(controller_ts_s / dt)))
    du_ts = u[n_ts:] - u[:-n_ts] if u.size > n_ts else du
    return ScenarioMetrics(
        iae_c_s=float(np.sum(err) * dt),
        worst_crossing_dip_c=max((s.inverse_dip_c for s in crossing), default=0.0),
        worst_crossing_overshoot_c=max((s.overshoot_c for s in crossing), default=0.0),
        total_variation_rpm=float(np.sum(np.abs(du))),
        max_abs_dn_rpm=float(np.max(np.abs(du_ts))) if du_ts.size else 0.0,
        max_rate_rpm_s=float(np.max(np.abs(du) / np.diff(t))) if du.size else 0.0,
        bound_violations=applied['bound_violations'],
        rate_violations=applied['rate_violations'], noise_band_c=float(noise_band),
        steps=tuple(steps), measured_bound_violations=measured['bound_violations'],
        worst_crossing_kick_c=max((s.kick_c for s in crossing), default=0.0))


def plot_speed_range(rec: ClosedLoopRecord, band: float, path, names: tuple[str, ...],
                     title: str, centres: tuple[float, ...] = (110.0, 130.0, 150.0)):
    """Figure of one run: T_m with set-point and noise band, N (measured, command), h_i.

    Returns the path written (PNG).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(3, 1, figsize=(11, 8), sharex=True,
                           gridspec_kw={'height_ratios': [3, 2, 1.3]})
    tm = rec.time_s / 60.0
    ax[0].plot(tm, rec.melt_temperature_c, lw=0.5, color='tab:blue', label='T_m measured')
    ax[0].step(tm, rec.setpoint_c, where='post', color='k', lw=1.0, label='set-point')
    ax[0].fill_between(tm, rec.setpoint_c - band, rec.setpoint_c + band, step='post',
                       color='k', alpha=0.12, label=f'noise band +-{band:.2f} degC')
    ax[0].set_ylabel('T_m [degC]')
    ax[0].legend(loc='upper right', fontsize=8)
    ax[0].set_title(title)
    ax[1].plot(tm, rec.screw_speed_rpm, lw=0.5, color='tab:gray', label='N measured')
    ax[1].step(tm, rec.command_rpm, where='post', lw=1.0, color='tab:red', label='N command')
    for c in centres:
        ax[1].axhline(c, color='k', lw=0.4, ls=':')
    ax[1].set_ylabel('N [rpm]')
    ax[1].legend(loc='upper right', fontsize=8)
    for i, n in enumerate(names):
        ax[2].plot(tm, rec.weights[:, i], lw=0.8, label=f'h {n}')
    ax[2].set_ylabel('h_i')
    ax[2].set_ylim(-0.05, 1.05)
    ax[2].legend(loc='upper right', fontsize=8, ncol=max(1, len(names)))
    ax[2].set_xlabel('time [min]')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _zoh(t: NDArray[np.float64], y: NDArray[np.float64], grid: NDArray[np.float64]
         ) -> NDArray[np.float64]:
    """Last sample at or before each grid time (NaN before the first)."""
    idx = np.searchsorted(t, grid, side='right') - 1
    out = np.where(idx >= 0, y[np.clip(idx, 0, None)], np.nan)
    return out


def speed_range_report(run) -> dict:
    """Scenario-runner report of ``speed_range`` from the run's bag (full node graph).

    Needs ``die/melt_temperature``, ``drive/screw_speed``, ``drive/screw_speed/command`` and
    ``scheduler/weight/<regime>`` (regime1..3) in the bag; the set-point staircase is read
    from the actions done. Violations are counted on what the drive received and did
    (:func:`tse_mpc.loop_metrics.actuator_checks`): the command messages at their sim
    stamps, the held ``drive/screw_speed/setpoint`` when recorded and the measured N.
    The noise band is 2 sigma of T_m around its 10 s moving average
    before the first set-point change; ``no_kick_beyond_noise_band`` holds when the worst kick
    (overshoot within :data:`KICK_WINDOW_S` of a crossing step) stays inside it. ``compute``: p50 / p99 / max of the controller's
    ``<controller>/step_time`` (ms) when recorded, and the steps longer than the sample's
    wall time (``ts_s`` / real-time factor); ``compute_cpu`` the same of
    ``<controller>/step_cpu_time`` (the thread's CPU time over each step). A controller that
    left AUTO (tracking: the drive did not follow) sends no more commands: the metrics then
    take the measured N, and the target ``in_auto_to_the_end`` fails (``commands_end_s`` says when). Writes
    ``speed_range_<controller>.png``.
    """
    import re

    from tse_bringup.run_series import load_run_series
    from tse_mpc.loop_metrics import STAMP_QUANTUM_S, actuator_checks, percentiles_ms
    from tse_mpc.memberships import thesis_ch7_memberships

    names = ('regime1', 'regime2', 'regime3')
    ctrl = run.scenario.controller
    topics = ('die/melt_temperature', 'drive/screw_speed', 'drive/screw_speed/command',
              *(f'scheduler/weight/{n}' for n in names), 'drive/screw_speed/setpoint',
              f'{ctrl}/step_time', f'{ctrl}/step_cpu_time')
    s = load_run_series(run, topics)
    need = topics[:3]
    missing = [t for t in need if t not in s]
    if missing:
        raise RuntimeError(f'bag {run.bag_path} lacks {missing}')
    t_enable, changes = None, []
    for a in run.actions_done:
        if '/enable' in a['action'] and t_enable is None:
            t_enable = float(a['t_s'])
        m = re.match(r'set \S+\.setpoint\.melt_temperature=(\S+)', a['action'])
        if m:
            changes.append((float(a['t_s']), float(m.group(1))))
    if t_enable is None or not changes:
        raise RuntimeError('speed_range: no enable action or no set-point in the actions')
    # the run ends with the measurements; a controller that left AUTO (tracking) sent its
    # last command earlier, and from then on N is what the drive did
    t_end = min(s[t][0][-1] for t in need[:2])
    t_cmd_end = float(s['drive/screw_speed/command'][0][-1])
    grid = np.arange(t_enable, t_end, 0.1)
    y = _zoh(*s['die/melt_temperature'], grid)
    n = _zoh(*s['drive/screw_speed'], grid)
    u = _zoh(*s['drive/screw_speed/command'], grid)
    u[grid > t_cmd_end + 1.0] = np.nan
    u = np.where(np.isfinite(u), u, n)
    mem = thesis_ch7_memberships()
    if all(f'scheduler/weight/{k}' in s for k in names):
        w = np.column_stack([_zoh(*s[f'scheduler/weight/{k}'], grid) for k in names])
        bad = ~np.all(np.isfinite(w), axis=1)
        w[bad] = mem.weights(np.nan_to_num(n[bad], nan=130.0))
    else:
        w = mem.weights(np.nan_to_num(n, nan=130.0))
    starts = sorted({max(t - t_enable, 0.0): v for t, v in changes}.items())
    stair = Staircase(tuple(SetpointStep(t, v) for t, v in starts),
                      duration_s=float(grid[-1] - t_enable) + 0.1)
    rec = ClosedLoopRecord(grid - t_enable, y, stair.setpoint_at(grid - t_enable), n, u, w)
    first_change = starts[1][0] if len(starts) > 1 else stair.duration_s
    pre = rec.time_s < first_change
    resid = y[pre] - moving_average(y[pre], 100)
    band = float(2.0 * np.nanstd(resid[100:])) if pre.sum() > 200 else float('nan')
    limits = SpeedLimits()
    met = speed_range_metrics(rec, stair, mem, limits, band)
    # bounds and rate on the messages as sent, at their stamps (a resampled series would show
    # the gaps of a loaded recorder as jumps), on the held set-point and the measured N
    checks = actuator_checks(
        s['drive/screw_speed/command'],
        CommandLimits(limits.u_min_rpm, limits.u_max_rpm, limits.rate_rpm_s, 1.0),
        setpoint=s.get('drive/screw_speed/setpoint'), measured=s['drive/screw_speed'],
        measured_tol=MEASURED_TOL['N'], quantum_s=STAMP_QUANTUM_S, t_from_s=t_enable,
        command_from_s=t_enable - 1.0)
    checks['missing'] = [] if 'drive/screw_speed/setpoint' in s \
        else ['drive/screw_speed/setpoint']
    row = met.row()
    row['violations'] = checks['bound_violations'] + checks['rate_violations']
    row['max|dN/dt| rpm/s'] = checks['max_move_per_period']
    ts_s = getattr(run, 'controller_period_s', None) or 4.0
    compute = {}
    if f'{ctrl}/step_time' in s:
        # a step is late when it computes longer than its sample lasts in wall time
        compute = percentiles_ms(s[f'{ctrl}/step_time'][1],
                                 deadline_ms=1e3 * ts_s / run.scenario.real_time_factor)
    compute_cpu = {}
    if f'{ctrl}/step_cpu_time' in s:
        # the same steps on the thread's CPU clock: the wall time less the waits for a core
        compute_cpu = percentiles_ms(s[f'{ctrl}/step_cpu_time'][1],
                                     deadline_ms=1e3 * ts_s / run.scenario.real_time_factor)
    fig = plot_speed_range(rec, band, run.run_dir / f'speed_range_{ctrl}.png', names,
                           f'speed_range with {ctrl} (seed {run.seed})')
    run.figures.append(fig)
    commands_to_the_end = bool(t_cmd_end >= t_end - 2.0 * ts_s)
    return {'controller': ctrl, 'noise_band_c': band, **row, 'compute': compute,
            'compute_cpu': compute_cpu,
            'commands_end_s': t_cmd_end - t_enable,
            'command_checks': checks['command'], 'actuator_checks': checks,
            'steps': [{'setpoint_c': st.setpoint_c, 'dip_c': st.inverse_dip_c,
                       'overshoot_c': st.overshoot_c, 'overshoot_at_s': st.overshoot_at_s,
                       'kick_c': st.kick_c, 'regimes': list(st.regimes_crossed),
                       'weight_change': st.weight_change}
                      for st in met.steps],
            'targets_met': {'zero_violations': row['violations'] == 0,
                            'in_auto_to_the_end': commands_to_the_end,
                            'no_kick_beyond_noise_band':
                                bool(met.worst_crossing_kick_c <= band)}}
