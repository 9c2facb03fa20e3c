"""Decentralised PI baseline (T_m by N, P_m by F) tuned from the MPC's own model.

Tuning rule (documented here, reported by :func:`tune_pi`):

1. Each paired channel's step response (the discretised model, so its dead time, ZOH delay
   and inverse response are included) is fitted with a first order plus dead time model
   ``K exp(-theta s) / (tau s + 1)`` by least squares (``scipy.optimize.least_squares``).
2. SIMC rules (Skogestad 2003, the IMC-derived PI rules):
   ``Kc = tau / (K (tau_c + theta))``, ``tau_I = min(tau, 4 (tau_c + theta))``, with the
   closed-loop time constant ``tau_c = max(theta, 2/3 tau)`` by default: SIMC's "tight"
   ``tau_c = theta`` where the dead time dominates (P_m/F), the thesis's ch. 7 closed-loop
   speed ``2/3 tau_p`` where the lag dominates (T_m/N; ``tau_c = theta`` there gives
   ~22 rpm/degC, which turns 0.1 degC of T_m noise into 2 rpm moves). The thesis's
   direct synthesis ``Kc = 1.5/K`` itself ignores dead time and would be unstable on the
   24 s dead time of P_m/F, hence SIMC.

The controller is the velocity form of eq. 7.6,
``du(k) = Kc [e(k) - e(k-1)] + Kc t_s / tau_I e(k)``, in *model* input units (``u1 = N^1.8``
for the screw speed, as the model is linear there). The new input is clamped to the same
bounds and rate limits as the MPC (:class:`~tse_mpc.limits.InputLimits`) and the clamped
value is what the next step starts from: the velocity form keeps no integral state, so it
cannot wind up. Bumpless transfer: in MANUAL the controller tracks the measured inputs and
the current error, so the first AUTO move has no proportional kick.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
import time

import numpy as np
from scipy.optimize import least_squares

from .control_move import ControlMove, Level, Mode
from .limits import InputLimits
from .lti_model import DiscreteModel, discretise
from .measurement_guard import (GuardSettings, MeasurementGuard, checked_setpoint,
                                usable_measured_inputs)
from .model_file import ModelSpec, load_model_file

__all__ = ['Fopdt', 'fit_fopdt', 'PiTuning', 'tune_pi', 'PiSettings', 'PiController']


@dataclass(frozen=True)
class Fopdt:
    """First order plus dead time fit: gain (output per model input unit), tau and theta (s).

    ``rms_error`` is the RMS residual of the fit relative to ``|K|``.
    """

    gain: float
    tau_s: float
    theta_s: float
    rms_error: float

    def step(self, t: np.ndarray) -> np.ndarray:
        """Unit-step response at times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        return np.where(t > self.theta_s,
                        self.gain * (1.0 - np.exp(-(t - self.theta_s) / self.tau_s)), 0.0)


def fit_fopdt(model: DiscreteModel, output: int, input: int,  # noqa: A002
              horizon_s: float | None = None) -> Fopdt:
    """Least-squares FOPDT fit to the model's step response from ``input`` to ``output``.

    Parameters
    ----------
    model : DiscreteModel
    output, input : int
        Indices into the model outputs and inputs.
    horizon_s : float, optional
        Fit window, s (default: until the response is within 0.1 % of its final value,
        at least 10 samples and at most 5000).
    """
    gain = float(model.dc_gain()[output, input])
    if not (math.isfinite(gain) and gain != 0.0):
        raise ValueError(f'input {input} -> output {output}: zero or infinite gain')
    n_max = 5000
    u = np.zeros((n_max, model.n_inputs))
    u[:, input] = 1.0
    y = model.simulate(u)[:, output]
    if horizon_s is None:
        outside = np.flatnonzero(np.abs(y - gain) > 1e-3 * abs(gain))
        n = int(min(n_max, max(10, 1.5 * (outside[-1] + 1 if outside.size else 10))))
    else:
        n = int(min(n_max, max(10, round(horizon_s / model.ts))))
    t = np.arange(n) * model.ts
    y = y[:n]
    reached = np.flatnonzero(np.abs(y) >= 0.632 * abs(gain))
    t63 = t[reached[0]] if reached.size else t[-1] / 2
    started = np.flatnonzero(np.abs(y) >= 0.05 * abs(gain))
    theta0 = max(t[started[0]] - model.ts, 0.0) if started.size else 0.0
    tau0 = max(t63 - theta0, model.ts)

    def resid(p):
        return (Fopdt(gain, p[0], p[1], 0.0).step(t) - y) / abs(gain)

    sol = least_squares(resid, [tau0, theta0], bounds=([1e-3 * model.ts, 0.0],
                                                        [np.inf, t[-1]]))
    rms = float(np.sqrt(np.mean(sol.fun ** 2)))
    return Fopdt(gain, float(sol.x[0]), float(sol.x[1]), rms)


@dataclass(frozen=True)
class PiTuning:
    """One loop's tuning: pairing, FOPDT fit, closed-loop time constant and PI gains.

    ``kc`` is in model-input units per output unit (e.g. (unit of N^1.8)/degC), ``tau_i_s``
    in s. ``kc_engineering`` is the gain in engineering input units per output unit at the
    nominal input (e.g. rpm/degC), for reporting.
    """

    output: str
    input: str
    fopdt: Fopdt
    tau_c_s: float
    kc: float
    tau_i_s: float
    kc_engineering: float


def tune_pi(spec: ModelSpec, pairing: tuple[tuple[str, str], ...], ts: float,
            tau_c_s: tuple[float | None, ...] | None = None) -> tuple[PiTuning, ...]:
    """SIMC PI tuning of each ``(output, input)`` pair from the model (module docstring)."""
    model = discretise(spec, ts)
    out = []
    tau_c_s = tau_c_s or (None,) * len(pairing)
    if len(tau_c_s) != len(pairing):
        raise ValueError('tau_c_s: one entry per loop needed')
    for (o, i), tc in zip(pairing, tau_c_s):
        oi, ii = spec.output_names.index(o), spec.input_names.index(i)
        fit = fit_fopdt(model, oi, ii)
        tc = max(fit.theta_s, 2.0 * fit.tau_s / 3.0, ts) if tc is None else float(tc)
        if not (math.isfinite(tc) and tc > 0):
            raise ValueError(f'tau_c_s: must be > 0 for loop {o}<-{i}, got {tc}')
        kc = fit.tau_s / (fit.gain * (tc + fit.theta_s))
        tau_i = min(fit.tau_s, 4.0 * (tc + fit.theta_s))
        nominal = spec.inputs[ii]
        kc_eng = kc / float(nominal.transform.derivative(nominal.nominal))
        out.append(PiTuning(o, i, fit, tc, kc, tau_i, kc_eng))
    return tuple(out)


@dataclass(frozen=True)
class PiLoop:
    """Explicit PI gains of one loop (model-input units per output unit; s)."""

    output: str
    input: str
    kc: float
    tau_i_s: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.kc) and self.kc != 0.0):
            raise ValueError(f'kc: must be finite and non-zero, got {self.kc}')
        if not (math.isfinite(self.tau_i_s) and self.tau_i_s > 0.0):
            raise ValueError(f'tau_i_s: must be > 0, got {self.tau_i_s}')


@dataclass(frozen=True)
class PiSettings:
    """PI baseline settings; defaults: thesis pairing, SIMC from the model, MPC's limits.

    Parameters
    ----------
    ts : float
        Sample time, s.
    pairing : tuple of (output, input)
        Loops (T_m by N, P_m by F).
    tau_c_s : tuple of float or None
        SIMC closed-loop time constant per loop, s (None = ``max(theta, 2/3 tau)`` of the
        fit).
    loops : tuple of PiLoop, optional
        Explicit gains, overriding the tuning.
    limits : InputLimits
    guard : GuardSettings
    """

    ts: float = 1.0
    pairing: tuple[tuple[str, str], ...] = (('melt_temperature', 'screw_speed'),
                                            ('melt_pressure', 'feed_rate'))
    tau_c_s: tuple[float | None, ...] = (None, None)
    loops: tuple[PiLoop, ...] | None = None
    limits: InputLimits = field(default_factory=InputLimits)
    guard: GuardSettings = field(default_factory=GuardSettings)

    def __post_init__(self) -> None:
        if not (isinstance(self.ts, (int, float)) and math.isfinite(self.ts) and self.ts > 0):
            raise ValueError(f'ts: must be a positive number, got {self.ts!r}')
        if not self.pairing:
            raise ValueError('pairing: at least one loop needed')
        outs = [p[0] for p in self.pairing]
        ins = [p[1] for p in self.pairing]
        if len(set(outs)) != len(outs) or len(set(ins)) != len(ins):
            raise ValueError(f'pairing: each output and input at most once, got {self.pairing}')
        if len(self.tau_c_s) != len(self.pairing):
            raise ValueError('tau_c_s: one entry per loop needed')
        if self.loops is not None and [(lp.output, lp.input) for lp in self.loops] != \
                [tuple(p) for p in self.pairing]:
            raise ValueError('loops: must follow the pairing order')


class PiController:
    """Decentralised velocity-form PI loops with limits, anti-windup and bumpless transfer.

    Same verbs as :class:`~tse_mpc.mpc_core.MpcController`: :meth:`step`,
    :meth:`set_auto`, :meth:`set_setpoint`, :meth:`reset`.
    """

    def __init__(self, model: ModelSpec | str | Path, settings: PiSettings | None = None
                 ) -> None:
        self.settings = s = settings or PiSettings()
        self.spec = load_model_file(model) if isinstance(model, (str, Path)) else model
        if not isinstance(self.spec, ModelSpec):
            raise ValueError('model: expected a ModelSpec or a model file')
        for o, i in s.pairing:
            if o not in self.spec.output_names or i not in self.spec.input_names:
                raise ValueError(f'pairing: ({o!r}, {i!r}) not in the model')
        s.limits.validate_for(self.spec, s.ts)
        self.tuning = tune_pi(self.spec, s.pairing, s.ts, s.tau_c_s)
        loops = s.loops or tuple(PiLoop(t.output, t.input, t.kc, t.tau_i_s)
                                 for t in self.tuning)
        self.loops = loops
        self._out_idx = np.array([self.spec.output_names.index(lp.output) for lp in loops])
        self._in_idx = np.array([self.spec.input_names.index(lp.input) for lp in loops])
        self._kc = np.array([lp.kc for lp in loops])
        self._ki = self._kc * s.ts / np.array([lp.tau_i_s for lp in loops])
        self.ny, self.nu = self.spec.n_outputs, self.spec.n_inputs
        self._guard = MeasurementGuard(s.guard, self.spec.output_names,
                                       units=tuple(o.unit for o in self.spec.outputs))
        self.setpoint = self.spec.output_nominal()
        self.mode = Mode.MANUAL
        self._prev_cmd: np.ndarray | None = None
        self._t_cmd_s: float | None = None     # time of the last AUTO command (s)
        self._last_measured: np.ndarray | None = None
        self._e_prev: np.ndarray | None = None
        self._fault = False

    def update_settings(self, settings: PiSettings) -> None:
        """Apply new settings (re-tuning from the model) keeping mode, command and errors.

        New bounds that exclude the current AUTO command are accepted: the command returns
        inside at the rate limit (status ``returning``).

        Raises
        ------
        ValueError
            Invalid settings (the change is then not applied).
        """
        fresh = PiController(self.spec, settings)
        fresh.setpoint = self.setpoint
        fresh.mode, fresh._prev_cmd = self.mode, self._prev_cmd
        fresh._last_measured, fresh._e_prev = self._last_measured, self._e_prev
        if settings.guard == self.settings.guard:
            fresh._guard = self._guard       # keep its latches and timers
        self.__dict__.update(fresh.__dict__)

    @property
    def last_command(self) -> np.ndarray | None:
        """Last command sent in AUTO (engineering units) or None."""
        return None if self._prev_cmd is None else self._prev_cmd.copy()

    def set_setpoint(self, setpoint: np.ndarray) -> None:
        """Set-points in engineering units (finite, inside the plausibility band)."""
        self.setpoint = checked_setpoint(setpoint, self.ny, self.settings.guard)

    def _valid_inputs(self, measured) -> np.ndarray | None:
        return usable_measured_inputs(measured, self.spec.inputs)

    def set_auto(self, auto: bool, measured_inputs: np.ndarray | None = None, *,
                 start_from: np.ndarray | None = None) -> tuple[bool, str]:
        """Switch AUTO/MANUAL; refused when inputs are unknown/outside bounds or a fault.

        ``start_from`` is the command the actuators hold (engineering units): the first AUTO
        move is rate-limited from it. Without it the measured inputs are used (the plain
        core's behaviour; the nodes always pass it).
        """
        u = self._valid_inputs(measured_inputs)
        if u is not None:
            self._last_measured = u
        if not auto:
            self.mode = Mode.MANUAL
            return True, ''
        if self.mode is Mode.AUTO:
            return True, 'already in auto'
        start = self._last_measured if start_from is None else \
            self._valid_inputs(start_from)
        if start is None:
            return False, 'no valid measured inputs yet' if start_from is None else \
                f'actuator set-points {np.asarray(start_from).tolist()} not usable'
        if self._last_measured is None:
            return False, 'no valid measured inputs yet'
        if self._fault:
            return False, 'measurement fault active'
        if not np.all(self.settings.limits.contains(start)):
            what = 'measured inputs' if start_from is None else 'actuator set-points'
            return False, (f'{what} {start.tolist()} outside the bounds; bring them inside '
                           'in manual first')
        self._prev_cmd = start.copy()
        self._t_cmd_s = None       # the first AUTO move is worth one full sample
        self._e_prev = None        # first auto step: no proportional kick (bumpless)
        self.mode = Mode.AUTO
        return True, ''

    def reset(self) -> None:
        """Forget the error history (next step starts without proportional kick)."""
        self._e_prev = None
        self._guard.reset()

    def step(self, measurement: np.ndarray, time_s: float,
             measured_inputs: np.ndarray | None = None) -> ControlMove:
        """One sample of every loop; same contract as ``MpcController.step``."""
        t0 = time.perf_counter()
        s = self.settings
        y = np.asarray(measurement, dtype=float).reshape(-1)
        if y.shape != (self.ny,):
            raise ValueError(f'measurement: expected {self.ny} values, got {y.shape}')
        u_meas = self._valid_inputs(measured_inputs)
        if u_meas is not None:
            self._last_measured = u_meas
        guard = self._guard.check(y, float(time_s))
        self._fault = guard.fault
        auto = self.mode is Mode.AUTO
        e = (self.setpoint - y)[self._out_idx]
        loop_ok = guard.valid[self._out_idx]
        applied = self._prev_cmd if auto else self._last_measured
        if applied is None:
            return ControlMove(np.full(self.nu, np.nan), False, self.mode, Level.WARN,
                               'waiting', 'no valid measured inputs', float(time_s),
                               valid_outputs=guard.valid, step_time_s=time.perf_counter() - t0)
        level, status, message = Level.OK, 'ok', ''
        if self._e_prev is None:
            self._e_prev = np.where(loop_ok, e, 0.0)
        if not auto:
            status, cmd = 'manual', applied.copy()
        elif guard.fault:
            level, status = Level.ERROR, 'hold_measurement'
            message = 'holding inputs: ' + '; '.join(guard.reasons)
            cmd = self._prev_cmd.copy()
        else:
            u_prev = self.spec.inputs_to_model(applied)
            du = np.zeros(self.nu)
            # a loop whose output is invalid (shorter than the timeout) holds its input
            du_loop = self._kc * (e - self._e_prev) + self._ki * e
            du[self._in_idx] = np.where(loop_ok, du_loop, 0.0)
            lo, hi = s.limits.model_amplitude(self.spec)
            raw = self.spec.inputs_from_model(np.clip(u_prev + du, lo, hi))
            raw = np.where(du == 0.0, self._prev_cmd, raw)     # held exactly, no round-off
            cmd = s.limits.clamp(self._prev_cmd, raw,
                                 s.limits.move_interval(s.ts, float(time_s), self._t_cmd_s))
            outside = ~s.limits.contains(self._prev_cmd)
            if np.any(outside):
                level, status = Level.WARN, 'returning'
                message = (f'command {np.round(self._prev_cmd, 4).tolist()} outside the bounds '
                           f'{list(s.limits.minimum)}..{list(s.limits.maximum)}: returning at '
                           'the rate limit')
            elif not np.all(guard.valid):
                level, status = Level.WARN, 'degraded'
                message = 'loops holding: ' + '; '.join(guard.reasons)
            self._prev_cmd = cmd
        if auto:
            self._t_cmd_s = float(time_s)
        # error memory: keep the last valid error of each loop (no kick on recovery)
        self._e_prev = np.where(loop_ok, e, self._e_prev)
        return ControlMove(cmd, auto, self.mode, level, status, message, float(time_s),
                           planned_inputs=cmd[None, :].copy(), valid_outputs=guard.valid,
                           step_time_s=time.perf_counter() - t0)
