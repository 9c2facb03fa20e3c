"""Inferential melt-index control: the outer loop that sets the blend from the soft-sensed MI.

The controlled variable is the melt index at the die as the soft sensor infers it from T_m and
P_m (THESIS.md sec. 7: "so the set-point can be the product quality itself"); the manipulated
variable is the blend command (HDPE1 mass fraction) of the feeders. The loop works on
``ln MI``, in which the controller's model (:class:`~tse_mpc.blend_model.BlendModel`) is linear.

Feedback: a PI in velocity form
    ``db(k) = K_c [e(k) - e(k-1)] + K_c t_s / tau_I e(k)``, ``e = ln MI_ref - ln MI_meas``,
tuned by SIMC on the model's FOPDT (half rule: ``theta = 47 s``, ``tau = 51 s``,
``K = ln(4.9/1.2) = 1.407`` at 6 kg/h): ``K_c = tau / (K (tau_c + theta))``,
``tau_I = min(tau, 4 (tau_c + theta))`` with SIMC's "tight" ``tau_c = theta`` by default, so
``K_c = 0.386`` (fraction per unit ln MI: 0.38 % of HDPE1 per 1 % of MI error) and
``tau_I = 51 s``. The dead time and the lags scale with ``F_0 / F`` (the model's assumption),
so does ``tau_c``: ``K_c`` is then independent of the feed and ``tau_I`` is scheduled with it.

Two degrees of freedom for a grade change: when the MI set-point moves by more than
``threshold`` (relative), the controller plays a feedforward blend trajectory (the optimised
plan of :func:`~tse_mpc.grade_transition.plan_transition`, or the naive step of
:func:`~tse_mpc.grade_transition.naive_transition` when planning is off) from the blend it
commands, in increments from the old set-point (so a steady model offset cancels), and the
PI acts on the difference between the soft-sensed MI and the plan's *predicted* die MI. With a
perfect model the feedback does nothing; with a wrong one it corrects only the error. At the
end of the plan the reference is the set-point again: plain feedback. A set-point change
during a running change re-plans it from the material on its way (the played feedforward is
the new plan's history). A change below ``threshold`` is a set-point step of the PI.

The command is ``u = u_ff + b``: the feedforward (the plan, or the level it left) plus the
realised feedback ``b``. ``b`` is clipped so that ``u`` stays inside the bounds, and after the
rate clamp it is set to ``u - u_ff`` (back-calculation): the feedback never holds more than it
has realised, so it cannot wind up at a bound and leaves it on the first sample the error
reverses. The price: while the plan itself rides a bound, the feedback cannot push beyond it.

Safety, as the 2x2 controllers of this package do it:

* **MANUAL / AUTO**, bumpless: in MANUAL the command tracks the measured blend (nothing is
  sent); AUTO starts from the measured blend, and its first command is that blend exactly.
* **Hold** on an invalid MI (NaN, stale: the node passes NaN, not positive, soft-sensor
  status not ``ok``): the feedback is held (a running plan goes on: it needs no
  measurement), WARN; longer than ``fault_timeout_s``: ERROR. On recovery the PI resumes
  without a proportional kick.
* **Tracking**: in AUTO the measured blend must follow the command (through the feeders' lag,
  within ``follow.tolerance``, :class:`~tse_mpc.actuator_supervision.ActuatorMonitor`); a
  discrepancy longer than ``follow.timeout_s`` (a stalled feeder) drops the loop to tracking:
  MANUAL, nothing sent, the command tracks the measured blend, ERROR until AUTO is asked for
  again. No integral is kept that could wind up against the stalled feeder.
* **Returning**: bounds tightened live below (above) the command are accepted; the command
  walks back inside at the rate limit.

Plain module: no ROS import; one step verb,
``step(t, mi_measured, mi_status_ok, blend_measured, feed_kg_h) -> QualityMove``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
import time

import numpy as np

from .actuator_supervision import ActuatorMonitor, FollowSettings
from .blend_model import BlendModel
from .control_move import Level, Mode
from .grade_transition import (naive_transition, plan_transition, TransitionInfeasible,
                               TransitionPlan)
from .pi_control import Fopdt

__all__ = ['QualityTuning', 'tune_simc', 'QualitySettings', 'QualityMove', 'QualityController',
           'BLEND_FOLLOW']

#: Following check of the blend: the feeders' lag 2 s (as the feed rate's, actuator_channel),
#: tolerance 0.05 (a ramp at 0.02 /s lags by 0.04 through 2 s), timeout 10 s. No offset is
#: learnt: the measured blend is a ratio of two weighed feeds, without the drive's offset.
BLEND_FOLLOW = FollowSettings(tolerance=0.05, timeout_s=10.0, lag_s=2.0,
                              offset_time_constant_s=0.0, max_offset=0.0)


def _finite(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f'{name}: expected a number, got {value!r}')
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f'{name}: must be finite, got {value!r}')
    return v


@dataclass(frozen=True)
class QualityTuning:
    """SIMC tuning of the MI loop at the model's nominal feed.

    Attributes
    ----------
    fopdt : Fopdt
        Half-rule FOPDT of blend -> ln MI (gain in ln MI per unit fraction).
    tau_c_s : float
        Closed-loop time constant, s.
    kc : float
        Gain, blend fraction per unit of ln MI error (feed-independent).
    tau_i_s : float
        Integral time at the nominal feed, s.
    nominal_feed_kg_h : float
    """

    fopdt: Fopdt
    tau_c_s: float
    kc: float
    tau_i_s: float
    nominal_feed_kg_h: float

    def tau_i_at(self, feed_kg_h: float) -> float:
        """Integral time at ``feed_kg_h``: ``tau_I F_0 / F`` (the RTD scales so), s."""
        return self.tau_i_s * self.nominal_feed_kg_h / feed_kg_h


def tune_simc(model: BlendModel, tau_c_s: float | None = None, *, kc: float | None = None,
              tau_i_s: float | None = None) -> QualityTuning:
    """SIMC PI gains on the model's FOPDT (module docstring); explicit values override.

    Parameters
    ----------
    model : BlendModel
    tau_c_s : float, optional
        Closed-loop time constant at the nominal feed, s (default: ``theta`` of the FOPDT).
    kc, tau_i_s : float, optional
        Explicit gain (fraction per unit ln MI) and integral time (s, at the nominal feed).
    """
    fit = model.fopdt()
    tc = fit.theta_s if tau_c_s is None else _finite('tau_c_s', tau_c_s)
    if tc <= 0.0:
        raise ValueError(f'tau_c_s: must be > 0, got {tc:g}')
    k = fit.tau_s / (fit.gain * (tc + fit.theta_s)) if kc is None else _finite('kc', kc)
    ti = min(fit.tau_s, 4.0 * (tc + fit.theta_s)) if tau_i_s is None else \
        _finite('tau_i_s', tau_i_s)
    if k == 0.0 or (k > 0.0) != (fit.gain > 0.0):
        raise ValueError(f'kc: must be non-zero with the sign of the model gain '
                         f'{fit.gain:.4g}, got {k:g}')
    if ti <= 0.0:
        raise ValueError(f'tau_i_s: must be > 0, got {ti:g}')
    return QualityTuning(fit, tc, k, ti, model.nominal_feed_kg_h)


@dataclass(frozen=True)
class QualitySettings:
    """Settings of the MI loop (units in the names).

    Parameters
    ----------
    ts_s : float
        Sample time, s (2 s: the soft sensor publishes at 1 Hz, the loop's dead time is 47 s).
    blend_min, blend_max : float
        Bounds of the blend command, HDPE1 mass fraction, 0 <= min < max <= 1.
    rate_per_s : float
        Largest ``|d blend / dt|`` of the command, fraction per s (assumption: 0.02, a change
        of 40 % of HDPE1 in 20 s: the two loss-in-weight feeders ramp in seconds).
    tau_c_s, kc, tau_i_s : float, optional
        SIMC closed-loop time constant at the nominal feed (default ``theta``), or explicit
        gains (:func:`tune_simc`).
    planned : bool
        A grade change plays the optimised plan (else the naive step).
    band : float
        Relative half-width of the on-spec band (0.05 = +-5 % of the grade's MI).
    band_margin : float
        Fraction of the band the plan keeps free for the model's error, [0, 1). Default 0.8
        (plan to +-1 % when the spec is +-5 %): it costs the nominal plan 2-4 s of off-spec
        (it is scored on the full band, and the full-rate ramps cross its edges at almost
        the same times), but keeps the planned die MI off the band's edges: against a
        line whose HDPE1 has MI 5.5 instead of 4.9 the closed loop's 30 -> 70 % change is
        off-spec 58 s with it and 124 s with margin 0 (the naive step: 98 s).
    threshold : float
        A set-point change larger than this (relative, of the MI) is a grade change.
    follow : FollowSettings
        Following check of the measured blend (:data:`BLEND_FOLLOW`).
    fault_timeout_s : float
        A hold (invalid MI) longer than this is an ERROR, s.
    monotone : bool
        Plans never move the blend back beyond the old grade (:func:`plan_transition`).
    """

    ts_s: float = 2.0
    blend_min: float = 0.0
    blend_max: float = 1.0
    rate_per_s: float = 0.02
    tau_c_s: float | None = None
    kc: float | None = None
    tau_i_s: float | None = None
    planned: bool = True
    band: float = 0.05
    band_margin: float = 0.8
    threshold: float = 0.05
    follow: FollowSettings = field(default_factory=lambda: BLEND_FOLLOW)
    fault_timeout_s: float = 30.0
    monotone: bool = True

    def __post_init__(self) -> None:
        ts = _finite('ts_s', self.ts_s)
        if ts <= 0.0:
            raise ValueError(f'ts_s: must be > 0, got {ts:g}')
        lo, hi = _finite('blend_min', self.blend_min), _finite('blend_max', self.blend_max)
        if not 0.0 <= lo < hi <= 1.0:
            raise ValueError(f'blend_min/blend_max: need 0 <= min < max <= 1, got '
                             f'[{lo:g}, {hi:g}]')
        if not _finite('rate_per_s', self.rate_per_s) > 0.0:
            raise ValueError(f'rate_per_s: must be > 0, got {self.rate_per_s:g}')
        if not 0.0 < _finite('band', self.band) < 0.5:
            raise ValueError(f'band: must be in (0, 0.5), got {self.band:g}')
        if not 0.0 <= _finite('band_margin', self.band_margin) < 1.0:
            raise ValueError(f'band_margin: must be in [0, 1), got {self.band_margin:g}')
        if not _finite('threshold', self.threshold) > 0.0:
            raise ValueError(f'threshold: must be > 0, got {self.threshold:g}')
        if not _finite('fault_timeout_s', self.fault_timeout_s) >= 0.0:
            raise ValueError(f'fault_timeout_s: must be >= 0, got {self.fault_timeout_s:g}')
        if not isinstance(self.follow, FollowSettings):
            raise ValueError('follow: expected FollowSettings')
        for name in ('planned', 'monotone'):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f'{name}: expected a bool, got {getattr(self, name)!r}')

    @property
    def step(self) -> float:
        """Largest command move per sample, fraction."""
        return self.rate_per_s * self.ts_s


@dataclass(frozen=True)
class QualityMove:
    """One step of the MI loop.

    Attributes
    ----------
    command : float
        Blend command (HDPE1 mass fraction): in AUTO inside the bounds and rate limit; in
        MANUAL the measured blend it tracks (NaN before any).
    send : bool
        True when ``command`` must be sent to the feeders (AUTO).
    mode : Mode
    level : Level
    status : str
        ``ok``, ``transition`` (a grade change plays), ``manual``, ``waiting`` (no measured
        blend yet), ``hold_measurement``, ``tracking``, ``returning``, ``degraded``.
    message : str
    time_s : float
    setpoint_mi : float
        The operator's MI set-point, g/10 min.
    reference_mi : float
        The PI's reference, g/10 min: the plan's predicted die MI during a grade change, else
        the set-point.
    feedforward, feedback : float
        The two parts of the command (fraction).
    error_ln : float
        ``ln MI_ref - ln MI_meas`` (NaN when the MI is invalid).
    progress : float
        Normalised material transition of the running plan (0..1, NaN without a plan).
    step_time_s : float
        Wall time of the step (a planning step included), s.
    """

    command: float
    send: bool
    mode: Mode
    level: Level
    status: str
    message: str = ''
    time_s: float = 0.0
    setpoint_mi: float = math.nan
    reference_mi: float = math.nan
    feedforward: float = math.nan
    feedback: float = 0.0
    error_ln: float = math.nan
    progress: float = math.nan
    step_time_s: float = 0.0


def _finite_or_none(value: float | None) -> float | None:
    """``value`` as a finite float, or None (None, a bool, not a number, NaN, inf)."""
    if value is None or isinstance(value, bool):
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _valid_blend(value: float | None) -> float | None:
    v = _finite_or_none(value)
    return v if v is not None and 0.0 <= v <= 1.0 else None


def _valid_feed(value: float | None) -> float | None:
    v = _finite_or_none(value)
    return v if v is not None and v > 0.0 else None


class QualityController:
    """The MI loop (module docstring): PI on ln MI, bumpless, plans for grade changes.

    Parameters
    ----------
    model : BlendModel, optional
        The controller's material model (default: the thesis materials, module defaults).
    settings : QualitySettings, optional
    setpoint_mi : float, optional
        Initial MI set-point, g/10 min (default: the 30 % grade's MI, 1.83).
    """

    def __init__(self, model: BlendModel | None = None, settings: QualitySettings | None = None,
                 setpoint_mi: float | None = None) -> None:
        self.model = model or BlendModel()
        if not isinstance(self.model, BlendModel):
            raise ValueError(f'model: expected a BlendModel, got {type(model).__name__}')
        self.settings = settings or QualitySettings()
        if not isinstance(self.settings, QualitySettings):
            raise ValueError('settings: expected QualitySettings')
        s = self.settings
        self.tuning = tune_simc(self.model, s.tau_c_s, kc=s.kc, tau_i_s=s.tau_i_s)
        self.monitor = ActuatorMonitor('blend', '(HDPE1 fraction)', s.follow)
        self.mode = Mode.MANUAL
        self.setpoint = self.checked_setpoint(
            self.model.mi(0.3) if setpoint_mi is None else setpoint_mi)
        self.plan: TransitionPlan | None = None       # the running plan
        self.last_plan: TransitionPlan | None = None  # the last grade change's plan ...
        self.last_naive: TransitionPlan | None = None  # ... and its naive step (for figures)
        self.plan_message = ''
        self._plan_t0 = 0.0
        self._plan_k = -1                    # the plan sample in force (played last)
        self._plan_history = np.zeros(0)     # the blend fed before the running plan
        self._pending: tuple[float, float] | None = None     # (mi_from, mi_to)
        self._ff = math.nan
        self._b = 0.0
        self._cmd: float | None = None
        self._measured: float | None = None
        self._feed: float | None = None
        self._e_prev: float | None = None
        self._first = False
        self._t_sent: float | None = None     # when the command in force was sent, s
        self._tracking: str | None = None
        self._hold_since: float | None = None
        self._reference = self.setpoint

    # -- settings -------------------------------------------------------------------------
    def update_settings(self, settings: QualitySettings) -> None:
        """Apply new settings (re-tuning) keeping the mode, command, plan and error memory.

        Raises
        ------
        ValueError
            Invalid settings (then nothing changes).
        """
        if not isinstance(settings, QualitySettings):
            raise ValueError('settings: expected QualitySettings')
        tuning = tune_simc(self.model, settings.tau_c_s, kc=settings.kc,
                           tau_i_s=settings.tau_i_s)
        self.settings, self.tuning = settings, tuning
        self.monitor.follow = settings.follow

    def reach(self) -> tuple[float, float]:
        """``(lowest, highest)`` MI the model reaches inside the blend bounds, g/10 min."""
        s = self.settings
        a, b = self.model.mi(s.blend_min), self.model.mi(s.blend_max)
        return min(a, b), max(a, b)

    def checked_setpoint(self, mi: float) -> float:
        """``mi`` if it is a usable MI set-point, else ValueError with the reason."""
        if isinstance(mi, bool) or not isinstance(mi, (int, float)):
            raise ValueError(f'melt-index set-point: expected a number, got {mi!r}')
        v = float(mi)
        if not math.isfinite(v) or v <= 0.0:
            raise ValueError(f'melt-index set-point: must be a finite positive number, '
                             f'got {mi!r}')
        lo, hi = self.reach()
        if not lo * (1.0 - 1e-9) <= v <= hi * (1.0 + 1e-9):
            s = self.settings
            raise ValueError(
                f'melt-index set-point {v:g} g/10 min is outside what the blend can reach: '
                f'{lo:.4g}..{hi:.4g} g/10 min with the blend in [{s.blend_min:g}, '
                f'{s.blend_max:g}] (HDPE1 {self.model.mi1_g_10min:g}, HDPE2 '
                f'{self.model.mi2_g_10min:g} g/10 min)')
        return v

    def set_setpoint(self, mi: float) -> None:
        """New MI set-point, g/10 min.

        In AUTO a change beyond ``threshold`` of the old set-point plans a grade change (at
        the next step); during a grade change any change re-plans it from the material on its
        way (:func:`plan_transition` with a history). A smaller change is a set-point step
        of the PI.

        Raises
        ------
        ValueError
            Not finite, not positive or outside the model's reach (:meth:`reach`).
        """
        v = self.checked_setpoint(mi)
        old, self.setpoint = self.setpoint, v
        self._pending = None
        if self.mode is not Mode.AUTO:
            return
        if self.plan is not None or abs(math.log(v / old)) > math.log1p(
                self.settings.threshold):
            self._pending = (old, v)

    # -- mode -----------------------------------------------------------------------------
    def set_auto(self, auto: bool, blend_measured: float | None = None) -> tuple[bool, str]:
        """AUTO (bumpless from the measured blend) or MANUAL; ``(ok, message)``.

        AUTO is refused without a valid measured blend or with one outside the bounds.
        """
        b = _valid_blend(blend_measured)
        if b is not None:
            self._measured = b
        if not auto:
            self.mode = Mode.MANUAL
            self._tracking = None
            self.plan, self._pending = None, None
            self.monitor.restart()
            return True, 'MANUAL'
        if self.mode is Mode.AUTO:
            return True, 'already in auto'
        if b is None:
            return False, (f'no valid measured blend ({blend_measured!r}): staying in '
                           'MANUAL')
        s = self.settings
        if not s.blend_min <= b <= s.blend_max:
            return False, (f'measured blend {b:.4g} outside the bounds [{s.blend_min:g}, '
                           f'{s.blend_max:g}]: bring it inside in manual first')
        self._cmd, self._ff, self._b = b, b, 0.0
        self._first, self._e_prev, self._hold_since = True, None, None
        self._tracking = None
        self.plan, self._pending = None, None
        self._reference = self.setpoint
        self.monitor.restart()
        self.mode = Mode.AUTO
        return True, f'AUTO from the measured blend {b:.6g}'

    def reset(self) -> None:
        """Forget the error memory (the next step has no proportional kick) and the
        following check's timer."""
        self._e_prev = None
        self.monitor.restart()

    @property
    def last_command(self) -> float | None:
        """Last command (AUTO) or None."""
        return self._cmd if self.mode is Mode.AUTO else None

    @property
    def feed_kg_h(self) -> float:
        """Feed rate in use: the last valid measurement, else the model's nominal, kg/h."""
        return self._feed or self.model.nominal_feed_kg_h

    @property
    def tracking_reason(self) -> str | None:
        """Why the loop dropped to tracking (until AUTO is asked for again), or None."""
        return self._tracking

    # -- step -----------------------------------------------------------------------------
    def step(self, t: float, mi_measured: float, mi_status_ok: bool, blend_measured: float,
             feed_kg_h: float, *, mi_reason: str = '') -> QualityMove:
        """One sample: the blend command from the soft-sensed MI.

        Parameters
        ----------
        t : float
            Time, s (ROS time).
        mi_measured : float
            Soft-sensed MI at the die, g/10 min (NaN when missing or stale).
        mi_status_ok : bool
            The soft sensor's status is ``ok``.
        blend_measured : float
            Measured blend fed (HDPE1 mass fraction; NaN when missing or stale).
        feed_kg_h : float
            Measured feed rate, kg/h (NaN: the last valid one, else the nominal).
        mi_reason : str
            Why the MI is invalid, for the message (the node's staleness or status text).
        """
        t0 = time.perf_counter()
        t = float(t)
        s = self.settings
        b_meas = _valid_blend(blend_measured)
        if b_meas is not None:
            self._measured = b_meas
        feed = _valid_feed(feed_kg_h)
        if feed is not None:
            self._feed = feed
        try:
            mi = float(mi_measured)
        except (TypeError, ValueError):
            mi = math.nan
        mi_ok = bool(mi_status_ok) and math.isfinite(mi) and mi > 0.0
        why_invalid = ''
        if not mi_ok:
            why_invalid = mi_reason or ('soft-sensor status not ok' if not mi_status_ok
                                        else f'melt index {mi_measured!r} not usable')

        def move(cmd, send, level, status, message='', ff=math.nan, e=math.nan,
                 progress=math.nan):
            return QualityMove(float(cmd) if cmd is not None else math.nan, send, self.mode,
                               level, status, message, t, self.setpoint, self._reference,
                               ff, self._b if send else 0.0, e, progress,
                               time.perf_counter() - t0)

        # MANUAL (and tracking): follow the measured blend, remember the error
        if self.mode is Mode.MANUAL:
            self._cmd = self._measured
            self._ff, self._b = (self._measured if self._measured is not None else math.nan,
                                 0.0)
            self._reference = self.setpoint
            e = math.log(self.setpoint / mi) if mi_ok else math.nan
            if self._tracking:
                return move(self._cmd, False, Level.ERROR, 'tracking',
                            f'tracking the measured blend: {self._tracking}; AUTO again to '
                            'resume', e=e)
            if self._cmd is None:
                return move(None, False, Level.WARN, 'waiting', 'no valid measured blend yet',
                            e=e)
            return move(self._cmd, False, Level.OK, 'manual', e=e)

        # AUTO: the feeders must follow the command in force
        why = self.monitor.check_following(t, self._cmd, b_meas)
        if why:
            self._tracking = why
            self.mode = Mode.MANUAL
            self.plan, self._pending = None, None
            self.monitor.restart()
            self._cmd = self._measured
            self._ff, self._b = self._cmd if self._cmd is not None else math.nan, 0.0
            return move(self._cmd, False, Level.ERROR, 'tracking',
                        f'AUTO -> tracking (no command sent): {why}; AUTO again to resume')

        if self._first:                 # bumpless: the first command is the measured blend
            self._first = False
            self._t_sent = t
            e = math.log(self._reference / mi) if mi_ok else math.nan
            self._e_prev = e if mi_ok else None
            return move(self._cmd, True, Level.OK, 'ok', 'AUTO: first command = measured '
                        'blend', ff=self._ff, e=e)

        notes: list[str] = []
        level = Level.OK
        if self._pending is not None:
            self._start_plan(t, *self._pending)
            self._pending = None
            if self.plan is None:
                level = Level.WARN
            notes.append(self.plan_message)

        # feedforward and reference
        progress = math.nan
        if self.plan is not None:
            k = int(math.floor((t - self._plan_t0) / s.ts_s + 0.5))
            if k >= self.plan.times_s.size:
                self._ff = self.plan.w_to
                self._reference = self.setpoint
                notes.append(f'grade change to {self.plan.mi_to:.4g} g/10 min done '
                             f'after {t - self._plan_t0:.0f} s')
                self.plan = None
            else:
                k = max(k, 0)
                self._plan_k = k
                self._ff = float(self.plan.blend[k])
                self._reference = float(self.plan.predicted_mi[k])
                progress = float(self.plan.progress[k])
        else:
            self._reference = self.setpoint

        # feedback (held on an invalid MI)
        e = math.nan
        db = 0.0
        tuning = self.tuning
        f = self._feed or self.model.nominal_feed_kg_h
        if mi_ok:
            e = math.log(self._reference / mi)
            if self._e_prev is None:
                self._e_prev = e
            ki = tuning.kc * s.ts_s / tuning.tau_i_at(f)
            db = tuning.kc * (e - self._e_prev) + ki * e
            self._e_prev = e
            self._hold_since = None
        else:
            self._e_prev = None          # resume without a proportional kick
            if self._hold_since is None:
                self._hold_since = t
        lo, hi = s.blend_min, s.blend_max
        b_new = min(max(self._b + db, lo - self._ff), hi - self._ff)
        raw = self._ff + b_new
        prev = self._cmd
        # one rate step per sample, less when this sample comes early after a late one (a
        # node starved of CPU): the feeders never see a move faster than rate_per_s
        since = s.ts_s if self._t_sent is None else min(max(t - self._t_sent, 0.0), s.ts_s)
        d = s.rate_per_s * since
        self._t_sent = t
        lo_i = min(max(lo, prev - d), prev + d)
        hi_i = min(max(hi, prev - d), prev + d)
        cmd = min(max(raw, lo_i), hi_i)
        self._cmd = cmd
        self._b = cmd - self._ff

        status = 'transition' if self.plan is not None else 'ok'
        if not mi_ok:
            held = t - self._hold_since
            level = max(level, Level.ERROR if held > s.fault_timeout_s else Level.WARN)
            status = 'hold_measurement'
            notes.insert(0, f'feedback held ({held:.0f} s): {why_invalid}' +
                         ('; the grade change plays on' if self.plan is not None else ''))
        elif not lo <= prev <= hi:
            level = max(level, Level.WARN)
            status = 'returning'
            notes.insert(0, f'command {prev:.4g} outside the bounds [{lo:g}, {hi:g}]: '
                         'returning at the rate limit')
        elif b_meas is None:
            level = max(level, Level.WARN)
            status = 'degraded'
            notes.insert(0, 'measured blend missing: following not checked')
        if feed is None and self._feed is None:
            notes.append(f'feed rate unknown: nominal {self.model.nominal_feed_kg_h:g} kg/h '
                         'assumed')
        return move(cmd, True, level, status, '; '.join(n for n in notes if n),
                    ff=self._ff, e=e, progress=progress)

    def _start_plan(self, t: float, mi_from: float, mi_to: float) -> None:
        """Plan the grade change (``self.plan`` None on a refusal; ``plan_message`` why).

        From the command in force, in increments from ``mi_from`` (the old set-point); during
        a running plan from the material on its way: the new plan continues the old one's
        feedforward (its history), in the old plan's coordinates, and the feedback part
        carries on.
        """
        s = self.settings
        feed = self._feed or self.model.nominal_feed_kg_h
        kw = dict(bounds=(s.blend_min, s.blend_max), rate_per_s=s.rate_per_s, ts_s=s.ts_s,
                  feed_kg_h=feed, band=s.band)
        old = self.plan
        if old is not None:
            history = np.r_[self._plan_history, old.blend[:self._plan_k + 1]]
            w_from, kw['mi_from'], kw['history'] = old.w_from, old.mi_from, history
            what = f'grade change re-planned to {mi_to:.4g} g/10 min'
        else:
            history = np.zeros(0)
            w_from = min(max(self._cmd, s.blend_min), s.blend_max)
            kw['mi_from'] = mi_from
            what = f'grade change {mi_from:.4g} -> {mi_to:.4g} g/10 min'
        try:
            naive = naive_transition(self.model, w_from, mi_to=mi_to, **kw)
            plan = plan_transition(self.model, w_from, mi_to=mi_to,
                                   band_margin=s.band_margin, monotone=s.monotone,
                                   **kw) if s.planned else naive
        except TransitionInfeasible as exc:
            if old is not None:           # the feedforward stays where the old plan was
                self._ff = float(old.blend[max(self._plan_k, 0)])
            self.plan = None
            self.plan_message = f'{what} not planned ({exc}): plain feedback'
            return
        self.plan, self.last_plan, self.last_naive = plan, plan, naive
        self._plan_t0, self._plan_k, self._plan_history = t, -1, history
        if old is None:     # the plan starts from the command: the feedback so far is in it
            self._ff, self._b = w_from, self._cmd - w_from
        o, n = plan.off_spec, naive.off_spec
        self.plan_message = (f'{what} ({plan.method}, {plan.solve_time_s * 1e3:.0f} ms): '
                             f'predicted off-spec {o.duration_s:.0f} s / '
                             f'{o.mass_kg * 1e3:.0f} g (naive step {n.duration_s:.0f} s / '
                             f'{n.mass_kg * 1e3:.0f} g), in the new band after '
                             f'{o.literal_s:.0f} s')
