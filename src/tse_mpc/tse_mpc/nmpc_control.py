"""Fuzzy multimodel MPC (n-MPC) of T_m by the screw speed, thesis section 7.5.3.

Three variants share the local models, the estimator tuning and the safety behaviour:

``fused``
    The thesis's n-MPC: one MPC per regime on its local state-space model (eq. 7.9, Table
    7.4; deviations from the regime centre), each with its own offset-free estimator; the
    first moves are fused with the membership weights, ``du = sum_i h_i du_i``.
``blended``
    One MPC per step on a scheduled prediction model: the local free and step responses are
    blended with the current weights (eq. 7.3 with frozen h over the horizon) and a single
    output disturbance, estimated on the global model's residual, makes it offset-free.
``global``
    The project's n-MPC: predicts with the global model eq. 7.3 itself, the weights moving
    with the planned N along the horizon, over a long horizon (default of the graph
    ``closed_loop_nmpc_global``: P = 100 samples, 400 s) with M move blocks of 1, 2, 4, ...
    samples; its steady-state target is the inverse of the global static map. Nonlinear least
    squares, :mod:`tse_mpc.global_planner`. One output disturbance on the global residual.

Cost of every MPC (thesis ch. 7 tuning, MATLAB-style weights w, squared in the cost):

.. math:: J = \\sum_{j=1}^{P} w_y^2 (r - \\hat y(k+j))^2
            + \\sum_{j=0}^{M-1} w_{\\Delta u}^2 \\Delta u(k+j)^2
            + \\sum_{j=0}^{P-1} w_u^2 (u(k+j) - u_{target})^2,

t_s = 4 s, P = 10, M = 1, w_y = 1, w_du = 1, w_u = 0.01, u_target = the regime centre
(MATLAB's default MV target, the nominal input). Subject to the screw-speed bounds and rate
limit of :class:`tse_mpc.npi_control.SpeedLimits`. Every local MPC keeps estimating with the
command actually applied, whatever its weight, so a regime that takes over starts from a
current state (bumpless between regimes). Because each local move respects the same convex
interval of admissible moves, their convex combination does too.

Safety (as the 2x2 MPC of :mod:`tse_mpc.mpc_core`): a T_m that is NaN (stale: the node
hands in NaN) or outside its plausibility band skips the measurement update and the move is
computed on the prediction (WARN ``degraded``); invalid for longer than ``fault_timeout_s``
holds the command (ERROR ``hold_measurement``). An invalid weight vector holds too (WARN), so
does a failed QP (ERROR ``hold_solver``). The result is a
:class:`tse_mpc.control_move.ControlMove`.

Reused from the MPC core: the model file and its realisation
(:func:`tse_mpc.lti_model.discretise`), the offset-free Kalman estimator, the prediction
matrices (:func:`tse_mpc.mpc_core.prediction_matrices`), the measurement guard and
``ControlMove``. The QP is this module's own (:class:`MovePlanner`, OSQP) because
:class:`tse_mpc.mpc_core.MpcController` owns its last command (a fused move must be fed back
to every local estimator), has no input weight w_u, and builds its Hessian once (the blended
variant changes it every step).
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import control as ct
import numpy as np
import osqp
from numpy.typing import ArrayLike, NDArray
from scipy import sparse

from tse_mpc.control_move import ControlMove, Level, Mode
from tse_mpc.estimator import EstimatorSettings, OffsetFreeEstimator
from tse_mpc.ewma import EwmaFilter
from tse_mpc.lti_model import DiscreteModel, discretise
from tse_mpc.measurement_guard import MeasurementGuard, SignalChecks
from tse_mpc.model_file import model_from_dict
from tse_mpc.mpc_core import prediction_matrices
from tse_mpc.global_planner import SOLVERS, GlobalPlanner
from tse_mpc.memberships import SHAPES, RegimeMemberships
from tse_mpc.multimodel import GlobalModel, MultimodelSpec, Regime, local_tse_model
from tse_mpc.npi_control import ControllerInputError, SpeedLimits, check_weights

__all__ = ['VARIANTS', 'NmpcSettings', 'LocalPredictor', 'MovePlanner', 'MultimodelMpc',
           'linear_mpc']

VARIANTS = ('fused', 'blended', 'global')
SPEED_OFFSET_MAX_RPM = 10.0   # a larger measured-minus-command gap is a drive fault, not an offset
# largest |h_scheduler - h_own(N)| the global variant accepts before it warns: the scheduler
# samples N up to 0.1 s apart from the controller, 0.5 rpm at the rate limit = 0.025 in h
WEIGHT_MISMATCH_MAX = 0.05


@dataclass(frozen=True)
class NmpcSettings:
    """n-MPC settings (defaults: thesis section 7.5.4).

    Parameters
    ----------
    variant : str
        ``'fused'`` (local moves fused), ``'blended'`` (one scheduled model) or ``'global'``
        (nonlinear MPC on the global model eq. 7.3).
    ts_s : float
        Sample time (s), 4 s as the local models.
    horizon : int
        Prediction horizon P (samples).
    control_horizon : int
        Control horizon M (samples), 1 <= M <= P; for ``global`` the number of move blocks
        (lengths 1, 2, 4, ... samples, the last stretched to P).
    output_weight, move_weight, input_weight : float
        MATLAB-style weights w_y (per degC), w_du and w_u (per rpm); squared in the cost.
    limits : SpeedLimits
        Screw-speed bounds and rate limit.
    disturbance_noise_ratio : float
        Output-disturbance increment std over measurement-noise std of the Kalman design
        (MATLAB's default 1).
    plausible_range_c : tuple of float
        T_m values outside are invalid (degC).
    fault_timeout_s : float
        Invalid data for longer than this is an ERROR (s).
    tm_checks : SignalChecks
        Flat-line and rate-of-change checks of T_m (default off).
    membership_shape : str
        Membership shape the ``global`` variant predicts the weights with along the horizon
        (must be the scheduler's; the other variants use the weights they are given only).
    global_solver : str
        Solver of the ``global`` variant's planner (:data:`tse_mpc.global_planner.SOLVERS`).
    """

    variant: str = 'fused'
    ts_s: float = 4.0
    horizon: int = 10
    control_horizon: int = 1
    output_weight: float = 1.0
    move_weight: float = 1.0
    input_weight: float = 0.01
    limits: SpeedLimits = field(default_factory=SpeedLimits)
    disturbance_noise_ratio: float = 1.0
    plausible_range_c: tuple[float, float] = (100.0, 350.0)
    fault_timeout_s: float = 10.0
    membership_shape: str = 'triangular'
    tm_checks: SignalChecks = field(default_factory=SignalChecks)
    global_solver: str = 'trf'

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f'variant {self.variant!r} is not one of {list(VARIANTS)}')
        if self.global_solver not in SOLVERS:
            raise ValueError(f'global_solver {self.global_solver!r} is not one of '
                             f'{list(SOLVERS)}')
        if self.membership_shape not in SHAPES:
            raise ValueError(f'membership_shape {self.membership_shape!r} is not one of '
                             f'{list(SHAPES)}')
        for f in ('ts_s', 'output_weight', 'disturbance_noise_ratio'):
            v = getattr(self, f)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f'{f} must be > 0, got {v}')
        for f in ('move_weight', 'input_weight', 'fault_timeout_s'):
            v = getattr(self, f)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f'{f} must be >= 0, got {v}')
        if not (isinstance(self.horizon, int) and self.horizon >= 1):
            raise ValueError(f'horizon must be an integer >= 1, got {self.horizon!r}')
        if not (isinstance(self.control_horizon, int)
                and 1 <= self.control_horizon <= self.horizon):
            raise ValueError(f'control_horizon must be an integer in [1, horizon], got '
                             f'{self.control_horizon!r}')
        if self.move_weight == 0.0 and self.input_weight == 0.0 \
                and self.control_horizon > 1:
            raise ValueError('move_weight: must be > 0 when input_weight is 0 and M > 1 '
                             '(the QP would not be strictly convex)')
        lo, hi = (float(v) for v in self.plausible_range_c)
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f'plausible_range_c must be finite (low, high), got '
                             f'{self.plausible_range_c}')
        object.__setattr__(self, 'plausible_range_c', (lo, hi))


class LocalPredictor:
    """One regime's prediction model and offset-free estimator, in absolute units.

    The local model (eq. 7.5 as a ``tse-model/1`` 1x1 model, realised by
    :func:`tse_mpc.lti_model.discretise`) works on ``u = N - N_i`` and ``y = T_m - T_i``;
    this class adds and removes the centre values.

    Parameters
    ----------
    regime : Regime
        Local model and centre.
    settings : NmpcSettings
        Horizons, sample time, estimator tuning.
    """

    def __init__(self, regime: Regime, settings: NmpcSettings) -> None:
        self.regime = regime
        self.u0 = regime.model.centre_input
        self.y0 = regime.model.centre_output
        spec = model_from_dict(local_tse_model(regime, with_noise=False))
        self.model: DiscreteModel = discretise(spec, settings.ts_s)
        self.estimator = OffsetFreeEstimator(self.model, EstimatorSettings(
            disturbance_noise_ratio=settings.disturbance_noise_ratio))
        pred = prediction_matrices(self.model, settings.horizon, settings.control_horizon)
        n = self.model.n_states
        self.phi = pred.Phi[:, :n]             # free response of the plant states
        self.step_response = pred.Psi[:, 0]    # S_1..S_P (degC/rpm)
        self.dynamic_matrix = pred.Theta       # (P, M): response to the moves

    def initialise(self, y: float, u: float) -> None:
        """Start at rest under ``u`` (rpm) with the disturbance explaining ``y`` (degC)."""
        self.estimator.initialise(np.array([y - self.y0]), np.array([u - self.u0]))

    def correct(self, y: float) -> None:
        """Measurement update with T_m ``y`` (degC)."""
        self.estimator.correct(np.array([y - self.y0]))

    def predict(self, u: float) -> None:
        """Time update with the applied command ``u`` (rpm)."""
        self.estimator.predict(np.array([u - self.u0]))

    def model_output(self) -> float:
        """Model output without the disturbance, absolute (degC)."""
        return float(self.model.C[0] @ self.estimator.x_plant) + self.y0

    @property
    def disturbance(self) -> float:
        """Estimated output disturbance (degC)."""
        return float(self.estimator.disturbance[0])

    def free_response(self, u_prev: float, with_disturbance: bool = True
                      ) -> NDArray[np.float64]:
        """Predicted T_m (degC) at k+1..k+P with the input held at ``u_prev`` (rpm)."""
        f = self.phi @ self.estimator.x_plant + self.step_response * (u_prev - self.u0)
        return f + self.y0 + (self.disturbance if with_disturbance else 0.0)


class MovePlanner:
    """The QP of one MPC: moves du(k..k+M-1) given free and step responses (OSQP).

    Built once for a sparsity pattern; each solve updates ``P`` values (the step response
    may change with the schedule), ``q``, ``l``, ``u``, warm-started.

    Parameters
    ----------
    settings : NmpcSettings
        Horizons, weights, limits.
    """

    def __init__(self, settings: NmpcSettings) -> None:
        self.s = settings
        m = settings.control_horizon
        self.m = m
        self._cum = np.tril(np.ones((m, m)))
        a = sparse.csc_matrix(np.vstack([np.eye(m), self._cum]))
        h0 = sparse.csc_matrix(np.triu(np.ones((m, m))))
        # OSQP's Px is in CSC order (column by column), not the row order of np.triu_indices
        cols = np.repeat(np.arange(m), np.diff(h0.indptr))
        self._triu = (h0.indices.copy(), cols)
        self._solver = osqp.OSQP()
        self._solver.setup(P=h0, q=np.zeros(m), A=a, l=-np.ones(2 * m), u=np.ones(2 * m),
                           verbose=False, warm_starting=True, polishing=False,
                           eps_abs=1e-10, eps_rel=1e-10, max_iter=4000)
        self.last_status = 'none'
        self.last_iterations = 0

    def solve(self, free: NDArray[np.float64], dynamic: NDArray[np.float64], setpoint: float,
              u_prev: float, u_target: float) -> NDArray[np.float64] | None:
        """Optimal moves (rpm), shape (M,), or None when the solver fails.

        Parameters
        ----------
        free : ndarray, shape (P,)
            T_m predicted with the input held (degC).
        dynamic : ndarray, shape (P, M)
            Response of T_m to the moves (degC/rpm), ``Theta`` of
            :func:`tse_mpc.mpc_core.prediction_matrices`.
        setpoint : float
            r over the horizon (degC).
        u_prev : float
            Command applied over the last sample (rpm).
        u_target : float
            Target of the input weight (rpm).
        """
        s = self.s
        p, m = s.horizon, self.m
        wy, wdu, wu = s.output_weight ** 2, s.move_weight ** 2, s.input_weight ** 2
        dm = np.asarray(dynamic, dtype=float).reshape(p, m)
        # u(k+j) = u_prev + T du for j = 0..P-1 (held after M-1)
        t = np.vstack([self._cum, np.tile(self._cum[-1], (p - m, 1))])
        hess = wy * dm.T @ dm + wdu * np.eye(m) + wu * t.T @ t
        grad = -wy * dm.T @ (setpoint - free) + wu * t.T @ np.full(p, u_prev - u_target)
        lo0, hi0 = s.limits.move_bounds(u_prev, s.ts_s)
        d = s.limits.rate_rpm_s * s.ts_s
        l_rate = np.r_[lo0, np.full(m - 1, -d)]
        u_rate = np.r_[hi0, np.full(m - 1, d)]
        l_amp = np.full(m, s.limits.u_min_rpm - u_prev)
        u_amp = np.full(m, s.limits.u_max_rpm - u_prev)
        if lo0 == hi0:       # outside the bounds: forced back at the rate limit
            l_amp, u_amp = np.full(m, -np.inf), np.full(m, np.inf)
        self._solver.update(Px=hess[self._triu[0], self._triu[1]], q=grad,
                            l=np.r_[l_rate, l_amp], u=np.r_[u_rate, u_amp])
        res = self._solver.solve(raise_error=False)
        self.last_status = str(res.info.status)
        self.last_iterations = int(res.info.iter)
        if res.info.status_val not in (osqp.SolverStatus.OSQP_SOLVED,
                                       osqp.SolverStatus.OSQP_SOLVED_INACCURATE) \
                or res.x is None or not np.all(np.isfinite(res.x)):
            return None
        du = np.asarray(res.x, dtype=float)
        du[0] = min(max(du[0], lo0), hi0)   # solver tolerance: keep inside exactly
        return du


def _scalar_disturbance_gain(ratio: float) -> float:
    """Current-form Kalman gain of a random-walk output disturbance in white noise."""
    _, p, _ = ct.dlqe(np.eye(1), np.eye(1), np.eye(1), np.array([[ratio ** 2]]), np.eye(1))
    p = float(np.asarray(p)[0, 0])
    return p / (p + 1.0)


class MultimodelMpc:
    """n-MPC: ``step(measurement, setpoint, weights, time_s) -> ControlMove``.

    Parameters
    ----------
    spec : MultimodelSpec
        Regimes (local models). A single-regime spec gives a plain linear MPC.
    settings : NmpcSettings
        Variant, tuning, limits.
    """

    def __init__(self, spec: MultimodelSpec, settings: NmpcSettings | None = None) -> None:
        self.spec = spec
        self.settings = settings or NmpcSettings()
        variant = self.settings.variant
        # the global variant predicts with eq. 7.3 alone: no local predictors to keep current
        self.locals = [] if variant == 'global' else [LocalPredictor(r, self.settings)
                                                      for r in spec.regimes]
        n_planners = {'fused': len(self.locals), 'blended': 1}.get(variant, 0)
        self.planners = [MovePlanner(self.settings) for _ in range(n_planners)]
        self.global_model: GlobalModel | None = None
        self.global_planner: GlobalPlanner | None = None
        if variant == 'global':
            st = self.settings
            self.global_model = GlobalModel(
                spec, RegimeMemberships(spec.membership_settings(st.membership_shape)),
                dt_s=st.ts_s)
            self.global_planner = GlobalPlanner(
                self.global_model, st.horizon, st.control_horizon, st.output_weight,
                st.move_weight, st.input_weight, st.limits, st.ts_s, solver=st.global_solver)
        self.guard = self._make_guard()
        self._l_d = _scalar_disturbance_gain(self.settings.disturbance_noise_ratio)
        self._d_global = 0.0
        self._cpu0 = 0.0          # thread CPU time at the start of the current step (s)
        self._d_pending: tuple[float, NDArray[np.float64]] | None = None
        self._u: float | None = None
        # measured - commanded speed (rpm); primed with 0 (no offset until measured)
        self._speed_offset = EwmaFilter(0.1, valid_range=(-SPEED_OFFSET_MAX_RPM,
                                                          SPEED_OFFSET_MAX_RPM))
        self._speed_offset.step(0.0)
        self.mode = Mode.AUTO
        self.last_local_moves: tuple[float, ...] = ()
        self.last_weights: tuple[float, ...] = ()

    @property
    def n_regimes(self) -> int:
        """Number of local models."""
        return len(self.spec.regimes)

    @property
    def command(self) -> float | None:
        """Last applied command (rpm)."""
        return self._u

    @property
    def initialised(self) -> bool:
        """Whether the estimators have been started."""
        return self._u is not None

    def initialise(self, measurement: float, command: float) -> None:
        """Start every estimator at rest under ``command`` (rpm) explaining T_m (degC)."""
        y = float(measurement)
        u = float(command)
        if not (math.isfinite(y) and math.isfinite(u)):
            raise ControllerInputError(f'initialise: need finite T_m and command, got {y}, {u}')
        for lp in self.locals:
            lp.initialise(y, u)
        self._u = u
        # the blended disturbance starts where it explains y (like the local estimators); the
        # weights are known at the first correction only
        self._d_global = 0.0
        self._d_pending = (y, np.array([lp.model_output() for lp in self.locals]))
        if self.global_model is not None:
            assert self.global_planner is not None
            self._d_global = y - self.global_model.reset(u)
            self._d_pending = None
            self.global_planner.reset()
        self.guard.reset()

    def set_limits(self, limits: SpeedLimits) -> None:
        """Live change of the bounds and rate limit (used from the next step on)."""
        self.settings = dataclasses.replace(self.settings, limits=limits)
        for planner in self.planners:
            planner.s = self.settings
        if self.global_planner is not None:
            self.global_planner.limits = limits

    def _make_guard(self) -> MeasurementGuard:
        lo, hi = self.settings.plausible_range_c
        return MeasurementGuard(SignalChecks.settings(
            (lo,), (hi,), self.settings.fault_timeout_s, (self.settings.tm_checks,)),
            ('melt_temperature',), units=('degC',))

    def set_guard(self, plausible_range_c: tuple[float, float], fault_timeout_s: float,
                  tm_checks: SignalChecks | None = None) -> None:
        """Live change of the T_m plausibility band (degC), fault timeout (s) and checks."""
        self.settings = dataclasses.replace(
            self.settings, plausible_range_c=plausible_range_c, fault_timeout_s=fault_timeout_s,
            tm_checks=self.settings.tm_checks if tm_checks is None else tm_checks)
        self.guard = self._make_guard()

    def set_mode(self, mode: Mode) -> None:
        """MANUAL or AUTO; moves continue from the tracked command (bumpless)."""
        self.mode = Mode(mode)

    def _global_output(self, h: NDArray[np.float64]) -> float:
        if self.global_model is not None:
            return float(h @ self.global_model.local_outputs())
        return float(sum(hi * lp.model_output() for hi, lp in zip(h, self.locals)))

    def track(self, measurement: float, command: float, weights: ArrayLike,
              time_s: float = 0.0, speed_rpm: float = math.nan) -> ControlMove:
        """Manual mode: estimate with the applied ``command``; no move is sent.

        ``speed_rpm`` is the measured screw speed (NaN when unknown), see :meth:`step`.
        """
        u = float(command)
        if not math.isfinite(u):
            raise ControllerInputError(f'track: command must be finite, got {command!r}')
        if not self.initialised:
            if not math.isfinite(float(measurement)):
                return self._move(u, False, Mode.MANUAL, Level.WARN, 'waiting',
                                  'no valid T_m yet', time_s, valid=False)
            self.initialise(measurement, u)
        y = np.array([float(measurement)])
        ok = bool(self.guard.check(y, time_s).valid[0])
        h = self._weights_or_none(weights)
        self._update_speed_offset(speed_rpm, u)
        if ok:
            self._correct(y[0], h)
        self._u = u
        self._predict(u)
        return self._move(u, False, Mode.MANUAL, Level.OK, 'manual', '', time_s, valid=ok)

    def _weights_or_none(self, weights: ArrayLike) -> NDArray[np.float64] | None:
        try:
            return check_weights(weights, self.n_regimes)
        except (ControllerInputError, ValueError):
            return None

    def _correct(self, y: float, h: NDArray[np.float64] | None) -> None:
        for lp in self.locals:
            lp.correct(y)
        if h is not None:
            if self._d_pending is not None:
                y0, outputs0 = self._d_pending
                self._d_global = y0 - float(h @ outputs0)
                self._d_pending = None
            resid = y - self._global_output(h) - self._d_global
            self._d_global += self._l_d * resid

    def _predict(self, u: float) -> None:
        for lp in self.locals:
            lp.predict(u)
        if self.global_model is not None:
            self.global_model.step(u + self._speed_offset.value)

    def _update_speed_offset(self, speed_rpm: float, command: float) -> None:
        """EWMA (alpha 0.1 per sample) of measured speed - command; implausible (NaN or
        beyond +-SPEED_OFFSET_MAX_RPM) samples are skipped."""
        if self.global_model is not None:
            self._speed_offset.step(float(speed_rpm) - float(command))

    def _weight_mismatch(self, h: NDArray[np.float64], speed_rpm: float) -> str | None:
        """Reason when the scheduler's weights are not the global model's at the measured N.

        The global variant predicts the weights along the horizon with its own memberships
        (``membership_shape``); a scheduler with another shape or other centres makes that
        prediction wrong. None when they agree or N is unknown.
        """
        if self.global_model is None or not math.isfinite(float(speed_rpm)):
            return None
        own = self.global_model.memberships.weights(float(speed_rpm))
        worst = float(np.max(np.abs(own - h)))
        if worst <= WEIGHT_MISMATCH_MAX:
            return None
        return (f'scheduler weights {np.round(h, 3).tolist()} differ from the '
                f'{self.settings.membership_shape} memberships at {float(speed_rpm):.1f} rpm '
                f'{np.round(own, 3).tolist()} by {worst:.2f}: set membership_shape to the '
                "scheduler's shape")

    @property
    def speed_offset_rpm(self) -> float:
        """Estimated measured-minus-commanded screw speed (rpm; global variant, else 0)."""
        return self._speed_offset.value

    def step(self, measurement: float, setpoint: float, weights: ArrayLike,
             time_s: float = 0.0, speed_rpm: float = math.nan) -> ControlMove:
        """One controller sample.

        Parameters
        ----------
        measurement : float
            Die melt temperature T_m (degC); NaN when stale or missing.
        setpoint : float
            T_m set-point (degC).
        weights : array_like, shape (M,)
            Membership weights at the current screw speed.
        time_s : float
            Time of the sample (s).
        speed_rpm : float
            Measured screw speed (rpm; NaN when unknown). The ``global`` variant drives its
            model with the speed the screw turns, command plus an estimated offset (the ZSK-25
            drive turns about 1 rpm above its command, thesis ch. 3), because the weights
            follow the real speed; the other variants ignore it.

        Returns
        -------
        ControlMove
            ``commands[0]`` is the screw-speed command (rpm); ``send`` True when it must be
            sent (AUTO and initialised).

        Raises
        ------
        ControllerInputError
            A non-finite set-point, or no command to start from (call :meth:`initialise`).
        """
        t0 = time.perf_counter()
        self._cpu0 = time.thread_time()
        r = float(setpoint)
        if not math.isfinite(r):
            raise ControllerInputError(f'setpoint must be finite, got {setpoint!r}')
        if self.mode is Mode.MANUAL:
            raise RuntimeError('n-MPC is in manual mode: call track() instead of step()')
        if not self.initialised:
            raise ControllerInputError('n-MPC has no command to start from: call initialise()')
        assert self._u is not None
        u_prev = self._u
        y = np.array([float(measurement)])
        g = self.guard.check(y, time_s)
        h = self._weights_or_none(weights)
        if g.fault or h is None:
            reason = ('holding the command: ' + '; '.join(g.reasons)) if g.fault else \
                f'holding the command: invalid weights {np.asarray(weights).tolist()}'
            self._predict(u_prev)
            return self._move(u_prev, True, Mode.AUTO, Level.ERROR if g.fault else Level.WARN,
                              'hold_measurement', reason, time_s, t0, valid=bool(g.valid[0]))
        self._update_speed_offset(speed_rpm, u_prev)
        if g.valid[0]:
            self._correct(y[0], h)
        t_solve = time.perf_counter()
        if self.settings.variant == 'fused':
            moves, frees = [], []
            for lp, planner in zip(self.locals, self.planners):
                free = lp.free_response(u_prev)
                du = planner.solve(free, lp.dynamic_matrix, r, u_prev, lp.u0)
                if du is None:
                    self._predict(u_prev)
                    return self._move(u_prev, True, Mode.AUTO, Level.ERROR, 'hold_solver',
                                      f'QP of {lp.regime.name} failed '
                                      f'({planner.last_status}): holding the command',
                                      time_s, t0, solver=planner.last_status)
                moves.append(du)
                frees.append(free)
            plan = np.tensordot(h, np.asarray(moves), axes=1)          # fused moves, (M,)
            self.last_local_moves = tuple(float(m[0]) for m in moves)
            pred = sum(hi * (f + lp.dynamic_matrix @ plan)
                       for hi, f, lp in zip(h, frees, self.locals))
        elif self.global_planner is not None:
            gplan = self.global_planner.solve(r, self._d_global, u_prev,
                                              self._speed_offset.value)
            if gplan is None:
                self._predict(u_prev)
                return self._move(u_prev, True, Mode.AUTO, Level.ERROR, 'hold_solver',
                                  f'global-model plan failed ({self.global_planner.last_status})'
                                  ': holding the command', time_s, t0,
                                  solver=self.global_planner.last_status)
            plan = np.diff(np.r_[u_prev, gplan.path])
            self.last_local_moves = (float(plan[0]),)
            pred = gplan.predicted
        else:
            free = sum(hi * lp.free_response(u_prev, with_disturbance=False)
                       for hi, lp in zip(h, self.locals)) + self._d_global
            dynamic = sum(hi * lp.dynamic_matrix for hi, lp in zip(h, self.locals))
            u_target = float(h @ np.array([lp.u0 for lp in self.locals]))
            plan = self.planners[0].solve(free, dynamic, r, u_prev, u_target)
            if plan is None:
                self._predict(u_prev)
                return self._move(u_prev, True, Mode.AUTO, Level.ERROR, 'hold_solver',
                                  f'QP failed ({self.planners[0].last_status}): holding the '
                                  'command', time_s, t0, solver=self.planners[0].last_status)
            self.last_local_moves = (float(plan[0]),)
            pred = free + dynamic @ plan
        solve_time = time.perf_counter() - t_solve
        statuses = {p.last_status for p in self.planners}
        if self.global_planner is not None:
            statuses = {self.global_planner.last_status}
        solver = 'solved' if statuses == {'solved'} else ','.join(sorted(statuses))
        du0 = float(plan[0])
        u, limited = self.settings.limits.apply(u_prev, u_prev + du0, self.settings.ts_s)
        self.last_weights = tuple(float(v) for v in h)
        self._u = u
        self._predict(u)
        level, status, message = Level.OK, 'ok', ''
        mismatch = self._weight_mismatch(h, speed_rpm)
        if mismatch is not None:
            level, status, message = Level.WARN, 'degraded', mismatch
        if solver != 'solved':
            level, status, message = Level.WARN, 'degraded', f'solver: {solver}'
        if not g.valid[0]:
            level, status = Level.WARN, 'degraded'
            message = 'predicting without: ' + '; '.join(g.reasons)
        return self._move(u, True, Mode.AUTO, level, status, message, time_s, t0,
                          solver=solver, solve_time=solve_time,
                          iterations=sum(p.last_iterations for p in self.planners)
                          + (self.global_planner.last_iterations
                             if self.global_planner is not None else 0),
                          clamped=limited and abs(u - u_prev - du0) > 1e-9,
                          predicted=pred, plan=u_prev + np.cumsum(plan),
                          valid=bool(g.valid[0]))

    def _move(self, u: float, send: bool, mode: Mode, level: Level, status: str, message: str,
              time_s: float, t0: float | None = None, *, solver: str = 'none',
              solve_time: float = 0.0, iterations: int = 0, clamped: bool = False,
              predicted: NDArray[np.float64] | None = None,
              plan: NDArray[np.float64] | None = None, valid: bool = True) -> ControlMove:
        if self.settings.variant in ('blended', 'global'):
            d = self._d_global
        else:
            w = np.asarray(self.last_weights) if self.last_weights else \
                np.full(self.n_regimes, 1.0 / self.n_regimes)
            d = float(w @ np.array([lp.disturbance for lp in self.locals]))
        return ControlMove(
            commands=np.array([u]), send=send, mode=mode, level=level, status=status,
            message=message, time_s=float(time_s), solver_status=solver,
            solve_time_s=solve_time, iterations=iterations,
            predicted_outputs=(np.zeros((0, 1)) if predicted is None
                               else np.asarray(predicted, float).reshape(-1, 1)),
            planned_inputs=(np.array([[u]]) if plan is None
                            else np.asarray(plan, float).reshape(-1, 1)),
            valid_outputs=np.array([valid]), clamped=clamped, disturbance=np.array([d]),
            step_time_s=0.0 if t0 is None else time.perf_counter() - t0,
            step_cpu_time_s=0.0 if t0 is None else time.thread_time() - self._cpu0)


def linear_mpc(spec: MultimodelSpec, regime: str | int = 'regime2',
               settings: NmpcSettings | None = None) -> MultimodelMpc:
    """A single linear MPC on one local model (default the 130 rpm regime): the baseline.

    It takes weights of length 1 (always ``[1.0]``).
    """
    idx = regime if isinstance(regime, int) else spec.names.index(regime)
    single = MultimodelSpec(name=f'{spec.name}:{spec.names[idx]}',
                            regimes=(spec.regimes[idx],), description=spec.description,
                            scheduling_variable=spec.scheduling_variable, ts_s=spec.ts_s)
    return MultimodelMpc(single, settings)
