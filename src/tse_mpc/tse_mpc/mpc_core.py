"""Offset-free linear MPC of thesis ch. 6 (eq. 6.12) with an OSQP quadratic program.

Per sample (thesis ch. 6, steps 4-8): validate and deviate the measurement, correct the
offset-free estimator (:mod:`tse_mpc.estimator`), solve

.. math::

    \\min_{\\Delta u} \\sum_{j=1}^{P} \\lVert r(k+j) - \\hat y(k+j) \\rVert_Q^2
    + \\sum_{j=0}^{M-1} \\lVert \\Delta u(k+j) \\rVert_R^2
    + \\rho \\lVert \\epsilon \\rVert^2 + \\rho_1 \\mathbf{1}^T \\epsilon

subject to the hard input bounds and rate limits (engineering units mapped through the input
transform, :mod:`tse_mpc.limits`) and optional soft output bounds
``y_min - eps <= y(k+j) <= y_max + eps`` (eq. 6.2) with slack ``eps >= 0``, so the QP is
always feasible. Inputs are held constant after the control horizon. The first move is
clamped in engineering units, applied, and fed to the estimator's time update.

The prediction matrices and the QP (OSQP, upper-triangular CSC Hessian) are built once;
each step only updates ``q``, ``l`` and ``u`` and warm-starts. Decision variables are
scaled by each input's largest move per sample and the cost by the Hessian's largest entry,
so the solver sees numbers of order one although ``u1 = N^1.8`` spans thousands.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
import time

import numpy as np
import osqp
import scipy.linalg as sla
from scipy.optimize import nnls
import scipy.sparse as sps

from .control_move import ControlMove, Level, Mode
from .estimator import EstimatorSettings, OffsetFreeEstimator
from .limits import InputLimits
from .lti_model import DiscreteModel, discretise
from .measurement_guard import (GuardResult, GuardSettings, MeasurementGuard, checked_setpoint,
                                usable_measured_inputs)
from .model_file import ModelSpec, load_model_file

__all__ = ['MpcSettings', 'MpcController', 'PredictionMatrices', 'prediction_matrices',
           'polish_qp', 'active_set_qp']

_OK_STATUS = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
# statuses whose iterate is worth polishing: a polished point that passes the KKT check is the
# optimum even when ADMM stopped on its iteration limit
_USABLE_STATUS = _OK_STATUS + (osqp.SolverStatus.OSQP_MAX_ITER_REACHED,)


def _floats(name: str, values, *, allow_inf: bool = False) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except TypeError:
        raise ValueError(f'{name}: expected a sequence of numbers, got {values!r}') from None
    bad = [v for v in out if math.isnan(v) or (not allow_inf and math.isinf(v))]
    if not out or bad:
        raise ValueError(f'{name}: expected {"" if allow_inf else "finite "}numbers, '
                         f'got {values!r}')
    return out


def _first_order_pole(tau_s, ts: float) -> np.ndarray:
    """``exp(-ts/tau)`` per entry of ``tau_s`` (s), 0 where tau is 0 (no filter)."""
    tau = np.asarray(tau_s, dtype=float)
    return np.where(tau > 0, np.exp(-ts / np.where(tau > 0, tau, 1.0)), 0.0)


@dataclass(frozen=True)
class MpcSettings:
    """MPC tuning; defaults are the thesis's (ch. 6, eq. 6.12 and 6.14).

    Parameters
    ----------
    ts : float
        Sample time, s (1 s).
    prediction_horizon : int
        P, samples (70; longer than both dead times 24 s and 56 s).
    control_horizon : int
        M, samples (1).
    output_weights : tuple of float
        Diagonal of Q per output, 1/(output unit)^2 ([T_m, P_m]: 3, 1).
    move_weights : tuple of float
        Diagonal of R per input in *model* units ([u1 = N^1.8, F]: 0.01, 0.1).
    limits : InputLimits
        Hard bounds and rate limits in engineering units (N 110-170 rpm, 5 rpm/s;
        F 2-10 kg/h, 0.1 kg/h/s).
    output_min, output_max : tuple of float or None
        Soft output bounds, engineering units (+-inf for none); None for no soft bounds.
    soft_weight, soft_linear_weight : float
        Quadratic and linear penalty on the slack (per output unit); the linear term makes
        the penalty exact for small violations.
    reference_time_constant_s : tuple of float
        First-order reference trajectory per output: ``r(k+j) = sp - a^j (sp - y(k))`` with
        ``a = exp(-ts/tau)``; 0 gives a step to the set-point. It starts from the measured
        output, so it slows the rejection of a disturbance as much as a set-point change.
    setpoint_time_constant_s : tuple of float
        First-order filter per output on the set-point itself (s; 0 = none, and the empty
        default none on every output): the controller
        aims at ``w(k) = sp + a (w(k-1) - sp)``, ``a = exp(-ts/tau)``, and in MANUAL ``w``
        follows the measured output. It shapes the response to a set-point change only (a
        two-degree-of-freedom design): a disturbance is rejected as fast as without it.
    estimator : EstimatorSettings
        Noise ratios of the offset-free Kalman filter.
    guard : GuardSettings
        Plausibility bands and fault timeout of the controlled variables.
    solver_eps : float
        OSQP ``eps_abs`` and ``eps_rel`` (1e-6; the active-set polish then makes the move
        exact, see :func:`polish_qp`).
    solver_max_iter : int
        OSQP iteration limit (1000; an iterate stopped there is still used when the polish
        certifies it optimal).
    solver_time_limit_s : float
        OSQP time limit (0 = none).
    """

    ts: float = 1.0
    prediction_horizon: int = 70
    control_horizon: int = 1
    output_weights: tuple[float, ...] = (3.0, 1.0)
    move_weights: tuple[float, ...] = (0.01, 0.1)
    limits: InputLimits = field(default_factory=InputLimits)
    output_min: tuple[float, ...] | None = None
    output_max: tuple[float, ...] | None = None
    soft_weight: float = 1.0e3
    soft_linear_weight: float = 1.0e3
    reference_time_constant_s: tuple[float, ...] = (0.0, 0.0)
    setpoint_time_constant_s: tuple[float, ...] = ()
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    guard: GuardSettings = field(default_factory=GuardSettings)
    solver_eps: float = 1.0e-6
    solver_max_iter: int = 1000
    solver_time_limit_s: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.ts, (int, float)) and math.isfinite(self.ts) and self.ts > 0):
            raise ValueError(f'ts: must be a positive number, got {self.ts!r}')
        for name in ('prediction_horizon', 'control_horizon'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f'{name}: must be an integer >= 1, got {value!r}')
        if self.control_horizon > self.prediction_horizon:
            raise ValueError('control_horizon: must not exceed prediction_horizon '
                             f'({self.control_horizon} > {self.prediction_horizon})')
        q = _floats('output_weights', self.output_weights)
        r = _floats('move_weights', self.move_weights)
        if any(v < 0 for v in q) or not any(v > 0 for v in q):
            raise ValueError(f'output_weights: must be >= 0 and not all zero, got {q}')
        if any(v <= 0 for v in r):
            raise ValueError(f'move_weights: must be > 0 (R positive definite), got {r}')
        object.__setattr__(self, 'output_weights', q)
        object.__setattr__(self, 'move_weights', r)
        if not isinstance(self.limits, InputLimits):
            raise ValueError('limits: expected an InputLimits')
        for name in ('output_min', 'output_max'):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, _floats(name, value, allow_inf=True))
        if self.output_min is not None and self.output_max is not None:
            if len(self.output_min) != len(self.output_max):
                raise ValueError('output_min/output_max: must have the same length')
            if any(a >= b for a, b in zip(self.output_min, self.output_max)):
                raise ValueError('output_min/output_max: need output_min < output_max')
        for name in ('soft_weight', 'soft_linear_weight'):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'{name}: must be > 0, got {value}')
        tau = _floats('reference_time_constant_s', self.reference_time_constant_s)
        if any(v < 0 for v in tau):
            raise ValueError(f'reference_time_constant_s: must be >= 0, got {tau}')
        object.__setattr__(self, 'reference_time_constant_s', tau)
        tau_sp = (_floats('setpoint_time_constant_s', self.setpoint_time_constant_s)
                  if len(self.setpoint_time_constant_s) else ())
        if any(v < 0 for v in tau_sp):
            raise ValueError(f'setpoint_time_constant_s: must be >= 0, got {tau_sp}')
        object.__setattr__(self, 'setpoint_time_constant_s', tau_sp)
        if not isinstance(self.estimator, EstimatorSettings):
            raise ValueError('estimator: expected an EstimatorSettings')
        if not isinstance(self.guard, GuardSettings):
            raise ValueError('guard: expected a GuardSettings')
        if not (math.isfinite(self.solver_eps) and 0 < self.solver_eps < 1e-2):
            raise ValueError(f'solver_eps: must be in (0, 1e-2), got {self.solver_eps}')
        if int(self.solver_max_iter) < 10:
            raise ValueError(f'solver_max_iter: must be >= 10, got {self.solver_max_iter}')
        if not (math.isfinite(self.solver_time_limit_s) and self.solver_time_limit_s >= 0):
            raise ValueError('solver_time_limit_s: must be >= 0')

    def check_dimensions(self, n_outputs: int, n_inputs: int) -> None:
        """Raise ValueError when a per-output or per-input tuple has the wrong length."""
        if len(self.setpoint_time_constant_s) not in (0, n_outputs):
            raise ValueError(f'setpoint_time_constant_s: {len(self.setpoint_time_constant_s)} '
                             f'entries for a model with {n_outputs}')
        for name, n in (('output_weights', n_outputs), ('reference_time_constant_s', n_outputs),
                        ('move_weights', n_inputs)):
            if len(getattr(self, name)) != n:
                raise ValueError(f'{name}: {len(getattr(self, name))} entries for a model '
                                 f'with {n}')
        for name in ('output_min', 'output_max'):
            value = getattr(self, name)
            if value is not None and len(value) != n_outputs:
                raise ValueError(f'{name}: {len(value)} entries for {n_outputs} outputs')
        if self.limits.n != n_inputs:
            raise ValueError(f'limits: {self.limits.n} entries for {n_inputs} inputs')
        if len(self.guard.plausible_min) != n_outputs:
            raise ValueError(f'guard.plausible_min: {len(self.guard.plausible_min)} entries '
                             f'for {n_outputs} outputs')


@dataclass(frozen=True)
class PredictionMatrices:
    """``Y = Phi [x; d] + Psi u(k-1) + Theta dU`` over ``j = 1..P`` (stacked, time-major)."""

    Phi: np.ndarray     # (P*ny, n+ny)
    Psi: np.ndarray     # (P*ny, nu)
    Theta: np.ndarray   # (P*ny, M*nu)


def prediction_matrices(model: DiscreteModel, P: int, M: int) -> PredictionMatrices:
    """Prediction matrices of the disturbance-augmented model (inputs held after M moves)."""
    n, nu, ny = model.n_states, model.n_inputs, model.n_outputs
    A, B, C = model.A, model.B, model.C
    phi = np.zeros((P * ny, n + ny))
    steps = np.zeros((P + 1, ny, nu))       # steps[j] = sum_{i<j} C A^i B
    ca = C.copy()
    for j in range(1, P + 1):
        steps[j] = steps[j - 1] + ca @ B
        ca = ca @ A
        phi[(j - 1) * ny:j * ny, :n] = ca
        phi[(j - 1) * ny:j * ny, n:] = np.eye(ny)
    psi = np.vstack([steps[j] for j in range(1, P + 1)])
    theta = np.zeros((P * ny, M * nu))
    for j in range(1, P + 1):
        for m in range(min(M, j)):
            theta[(j - 1) * ny:j * ny, m * nu:(m + 1) * nu] = steps[j - m]
    return PredictionMatrices(phi, psi, theta)


def _equality_qp(P: np.ndarray, q: np.ndarray, Aa: np.ndarray, b: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """``min 1/2 x'Px + q'x`` s.t. ``Aa x = b`` on a linearly independent subset of the rows
    (QR with column pivoting of ``Aa'``); returns ``(x, multipliers, subset)`` or None."""
    nz = P.shape[0]
    if Aa.shape[0]:
        _, r, piv = sla.qr(Aa.T, mode='economic', pivoting=True)
        diag = np.abs(np.diag(r))
        rank = int(np.sum(diag > 1e-10 * max(diag[0], 1e-300))) if diag.size else 0
        rows = piv[:rank]
    else:
        rows = np.zeros(0, dtype=int)
    k = rows.size
    kkt = np.block([[P, Aa[rows].T], [Aa[rows], np.zeros((k, k))]])
    try:
        sol = np.linalg.solve(kkt, np.concatenate([-q, b[rows]]))
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(sol)):
        return None
    return sol[:nz], sol[nz:], rows


def active_set_qp(P: np.ndarray, q: np.ndarray, A: np.ndarray, l: np.ndarray, u: np.ndarray,
                  x0: np.ndarray, max_iter: int = 200, tol: float = 1e-10
                  ) -> tuple[np.ndarray, bool]:
    """Primal active-set method (Nocedal & Wright, Algorithm 16.3) from a feasible ``x0``.

    The fallback of :func:`polish_qp` for the few steps where ADMM's active set is wrong:
    the MPC's QPs have at most ~20 variables and a known feasible point (no move, slack at
    the current violation), where this textbook method is exact and short. Each blocking
    row enters the working set only when it is not in the span of the others, so the
    equality-constrained subproblems stay regular.

    Returns ``(x, certified)``: certified when the KKT conditions hold (``x`` optimal).
    """
    x = np.asarray(x0, dtype=float).copy()
    nz = len(x)
    ax = A @ x
    work: list[int] = []
    side: dict[int, int] = {}
    for _ in range(max_iter):
        g = P @ x + q
        aw = A[work]
        k = len(work)
        kkt = np.block([[P, aw.T], [aw, np.zeros((k, k))]])
        try:
            sol = np.linalg.solve(kkt, np.concatenate([-g, np.zeros(k)]))
        except np.linalg.LinAlgError:
            return x, False
        p, lam = sol[:nz], sol[nz:]
        if np.linalg.norm(p) <= tol * (1.0 + np.linalg.norm(x)):
            signed = lam * np.array([side[i] for i in work]) if k else lam
            if not k or np.all(signed >= -tol * max(1.0, np.linalg.norm(g))):
                return x, True
            work.pop(int(np.argmin(signed)))
            continue
        ap = A @ p
        with np.errstate(divide='ignore', invalid='ignore'):
            t_up = np.where(ap > 1e-14, (u - ax) / ap, np.inf)
            t_lo = np.where(ap < -1e-14, (l - ax) / ap, np.inf)
        t_up[work], t_lo[work] = np.inf, np.inf
        t = np.maximum(np.minimum(t_up, t_lo), 0.0)
        j = int(np.argmin(t))
        alpha = min(1.0, float(t[j]))
        x = x + alpha * p
        ax = A @ x
        if alpha < 1.0:
            work.append(j)
            side[j] = 1 if t_up[j] <= t_lo[j] else -1
    return x, False


def polish_qp(P: np.ndarray, q: np.ndarray, A: np.ndarray, l: np.ndarray, u: np.ndarray,
              x: np.ndarray, y: np.ndarray, x_feasible: np.ndarray | None = None,
              tol: float = 1e-9) -> tuple[np.ndarray, bool]:
    """Exact solution of ``min 1/2 x'Px + q'x, l <= Ax <= u`` from an approximate
    primal-dual point ``(x, y)`` (OSQP sign convention: ``y < 0`` lower bound active).

    OSQP's own ``polishing`` guesses the active set (rule ``Ax - l < -y``) and solves the
    equality-constrained QP on it; that is done here because OSQP 1.1 prints a line to stdout
    on every polished solve. Degenerate active sets (a soft output bound tight over many
    horizon steps) are handled by solving on an independent subset of the rows and checking
    the multiplier signs of *all* active rows by non-negative least squares. When the guess
    is wrong (ADMM stops at ~1e-6, where weakly active rows are ambiguous) and a feasible
    point is given, :func:`active_set_qp` finishes the job exactly.

    Returns
    -------
    x : ndarray
        The polished point, or the input ``x`` when polishing failed.
    certified : bool
        True when the returned point satisfies the KKT conditions (primal feasibility,
        stationarity, dual sign feasibility, complementarity) to ``tol``: it is then *the*
        optimum of the convex QP, whatever the ADMM status was.
    """
    ax0 = A @ x
    tol_y = tol * max(1.0, float(np.max(np.abs(y)))) if y.size else tol
    lower = (ax0 - l < -y) & (y < -tol_y)
    upper = (u - ax0 < y) & (y > tol_y)
    act = np.flatnonzero(lower | upper)
    b = np.where(lower[act], l[act], u[act])
    eqp = _equality_qp(P, q, A[act], b)
    if eqp is not None:
        xp = eqp[0]
        ax = A @ xp
        span = np.maximum(1.0, np.abs(ax))
        if np.all(ax >= l - tol * span) and np.all(ax <= u + tol * span):
            if not act.size:
                return xp, True
            # multipliers: A_act' lam = -(P xp + q), lam <= 0 (lower rows), >= 0 (upper rows)
            sgn = np.where(lower[act], -1.0, 1.0)
            _, resid = nnls(A[act].T * sgn, -(P @ xp + q))
            if resid <= 1e-7 * max(1.0, float(np.linalg.norm(q)),
                                   float(np.linalg.norm(P @ xp))):
                return xp, True
    if x_feasible is not None:
        xa, ok = active_set_qp(P, q, A, l, u, x_feasible)
        if ok:
            return xa, True
    return x, False


class MpcController:
    """Offset-free MPC with manual/auto, bumpless transfer and measurement-fault hold.

    Parameters
    ----------
    model : ModelSpec, DiscreteModel, str or Path
        The model (a model file path or shipped name, a spec, or a discretised model with its
        ``spec``).
    settings : MpcSettings, optional
        Defaults are the thesis's.
    minimal : str
        Passed to :func:`~tse_mpc.lti_model.discretise` (``'check'`` raises on a
        non-minimal realisation).

    Notes
    -----
    The controller starts in MANUAL. Call :meth:`step` every ``ts`` seconds with the measured
    outputs (engineering units; NaN for a missing/stale one) and, in manual, the measured
    inputs. :meth:`set_auto` switches to AUTO (bumpless: the first move starts from the last
    measured inputs, within the rate limits).
    """

    def __init__(self, model: ModelSpec | DiscreteModel | str | Path,
                 settings: MpcSettings | None = None, *, minimal: str = 'check') -> None:
        self.settings = settings or MpcSettings()
        if isinstance(model, (str, Path)):
            model = load_model_file(model)
        if isinstance(model, ModelSpec):
            model = discretise(model, self.settings.ts, minimal=minimal)
        if not isinstance(model, DiscreteModel) or model.spec is None:
            raise ValueError('model: expected a ModelSpec, a model file or a DiscreteModel '
                             'with its spec')
        if abs(model.ts - self.settings.ts) > 1e-9 * self.settings.ts:
            raise ValueError(f'model: sampled at {model.ts} s but settings.ts is '
                             f'{self.settings.ts} s')
        self.model = model
        self.spec = model.spec
        self.ny, self.nu = model.n_outputs, model.n_inputs
        self._y_nom = self.spec.output_nominal()
        self.setpoint = self._y_nom.copy()
        self._sp_active: np.ndarray | None = None     # the filtered set-point (eng. units)
        self.mode = Mode.MANUAL
        self._prev_cmd: np.ndarray | None = None
        self._t_cmd_s: float | None = None     # time of the last AUTO command (s)
        self._last_measured: np.ndarray | None = None
        self._last_guard: GuardResult | None = None
        self._estimator: OffsetFreeEstimator | None = None
        self._build()

    # ----------------------------------------------------------------- construction
    def _build(self) -> None:
        s = self.settings
        s.check_dimensions(self.ny, self.nu)
        s.limits.validate_for(self.spec, s.ts)
        P, M, ny, nu = s.prediction_horizon, s.control_horizon, self.ny, self.nu
        old = self._estimator
        self._estimator = OffsetFreeEstimator(self.model, s.estimator)
        if old is not None and old.initialised:
            self._estimator.x = old.x.copy()
            self._estimator.initialised = True
        old_guard = getattr(self, '_guard', None)
        if old_guard is None or old_guard.settings != s.guard:
            # a new guard forgets its latches: only when its own settings changed
            self._guard = MeasurementGuard(s.guard, self.spec.output_names,
                                           units=tuple(o.unit for o in self.spec.outputs))
        self.pred = prediction_matrices(self.model, P, M)
        self._u_lo, self._u_hi = s.limits.model_amplitude(self.spec)
        # z = dU / scale with scale = the largest move per sample near the nominal point, so
        # every decision variable (and, with the cost scaling below, the duals) is O(1)
        slope = np.array([abs(float(i.transform.derivative(i.nominal))) for i in self.spec.inputs])
        self._scale = np.tile(slope * s.limits.step_limit(s.ts), M)
        qbar = np.tile(np.asarray(s.output_weights), P)
        rbar = np.tile(np.asarray(s.move_weights), M)
        theta_s = self.pred.Theta * self._scale
        hess = 2.0 * (theta_s.T @ (qbar[:, None] * theta_s) + np.diag(rbar * self._scale ** 2))
        self._cost_scale = 1.0 / np.max(np.abs(np.diag(hess)))
        # q = G (Rref - Yfree) for the move variables
        self._G = -2.0 * self._cost_scale * theta_s.T * qbar
        self._theta_s = theta_s
        lo = s.output_min if s.output_min is not None else (-np.inf,) * ny
        hi = s.output_max if s.output_max is not None else (np.inf,) * ny
        self._soft_lo = np.asarray(lo) - self._y_nom
        self._soft_hi = np.asarray(hi) - self._y_nom
        soft = [i for i in range(ny) if np.isfinite(lo[i]) or np.isfinite(hi[i])]
        self._soft = soft
        n_eps = len(soft)
        nz = M * nu + n_eps
        p_full = np.zeros((nz, nz))
        p_full[:M * nu, :M * nu] = hess * self._cost_scale
        for e in range(n_eps):
            p_full[M * nu + e, M * nu + e] = 2.0 * s.soft_weight * self._cost_scale
        rows = [np.hstack([np.eye(M * nu), np.zeros((M * nu, n_eps))])]
        if M > 1:
            # cumulative moves i = 1..M-1 in scaled units (all rows of order one, so OSQP's
            # relative tolerance stays meaningful): sum_{m<=i} z_m within the amplitude
            cum = np.kron(np.tril(np.ones((M - 1, M)), 1), np.eye(nu))
            rows.append(np.hstack([cum, np.zeros(((M - 1) * nu, n_eps))]))
        self._soft_rows = []
        self._soft_row0 = (2 * M - 1) * nu        # box rows + cumulative rows come first
        for e, i in enumerate(soft):
            sel = theta_s[i::ny]                                          # (P, M*nu)
            for sign, bound in ((1.0, self._soft_lo[i]), (-1.0, self._soft_hi[i])):
                if not np.isfinite(bound):
                    continue
                eps_col = np.zeros((P, n_eps))
                eps_col[:, e] = sign
                rows.append(np.hstack([sel, eps_col]))
                self._soft_rows.append((i, sign, bound))
        if n_eps:
            rows.append(np.hstack([np.zeros((n_eps, M * nu)), np.eye(n_eps)]))
        a_full = np.vstack(rows)
        self._P_dense, self._A_dense = p_full, a_full
        self._nz, self._n_eps, self._m = nz, n_eps, a_full.shape[0]
        self._q = np.zeros(nz)
        self._q[M * nu:] = s.soft_linear_weight * self._cost_scale
        self._l = np.zeros(self._m)
        self._u = np.zeros(self._m)
        options = dict(verbose=False, polishing=False, warm_starting=True, eps_abs=s.solver_eps,
                       eps_rel=s.solver_eps, max_iter=int(s.solver_max_iter),
                       check_termination=5)
        if s.solver_time_limit_s > 0:
            options['time_limit'] = float(s.solver_time_limit_s)
        self._solver = osqp.OSQP()
        self._solver.setup(sps.triu(sps.csc_matrix(p_full), format='csc'), self._q,
                           sps.csc_matrix(a_full), self._l, self._u, **options)
        a = _first_order_pole(s.reference_time_constant_s, s.ts)
        self._ref_pow = a[None, :] ** np.arange(1, P + 1)[:, None]          # (P, ny)
        self._sp_pole = _first_order_pole(s.setpoint_time_constant_s or (0.0,) * self.ny, s.ts)
        self._last_dU = np.zeros(M * nu)

    def update_settings(self, settings: MpcSettings) -> None:
        """Apply new settings (weights, bounds, horizons...) keeping mode and estimate.

        New bounds that exclude the current AUTO command are accepted: the command returns
        inside at the rate limit (status ``returning``), then the optimisation resumes.

        Raises
        ------
        ValueError
            Invalid settings for this model (the change is then not applied).
        """
        if abs(settings.ts - self.model.ts) > 1e-9 * settings.ts:
            raise ValueError('ts: cannot change the sample time of a built controller')
        old = self.settings
        self.settings = settings
        try:
            self._build()
        except Exception:
            self.settings = old
            self._build()
            raise

    # ----------------------------------------------------------------- commands
    @property
    def estimator(self) -> OffsetFreeEstimator:
        """The offset-free estimator (read access for diagnostics and tests)."""
        return self._estimator

    @property
    def last_command(self) -> np.ndarray | None:
        """Last command sent in AUTO (engineering units) or None."""
        return None if self._prev_cmd is None else self._prev_cmd.copy()

    def set_setpoint(self, setpoint: np.ndarray) -> None:
        """Set-points of the outputs, engineering units.

        Raises
        ------
        ValueError
            Wrong shape, not finite, or outside the plausibility band.
        """
        self.setpoint = checked_setpoint(setpoint, self.ny, self.settings.guard)

    def _valid_inputs(self, measured) -> np.ndarray | None:
        return usable_measured_inputs(measured, self.spec.inputs)

    def set_auto(self, auto: bool, measured_inputs: np.ndarray | None = None, *,
                 start_from: np.ndarray | None = None) -> tuple[bool, str]:
        """Switch AUTO (True) or MANUAL (False); returns ``(accepted, reason)``.

        AUTO is refused while the estimator has no valid measurement yet, no valid measured
        inputs are known, a measurement fault is active, or the start lies outside the bounds
        (the first command would have to jump). The start is ``start_from``, the commands the
        actuators hold (engineering units; the nodes pass the read-back set-points or the
        last commands sent), else the measured inputs (the plain core's behaviour).
        """
        u = self._valid_inputs(measured_inputs)
        if u is not None:
            self._last_measured = u
        if not auto:
            self.mode = Mode.MANUAL
            return True, ''
        if self.mode is Mode.AUTO:
            return True, 'already in auto'
        if self._last_measured is None:
            return False, 'no valid measured inputs yet'
        if not self._estimator.initialised:
            return False, 'estimator not initialised: no valid measurement yet'
        if self._last_guard is not None and self._last_guard.fault:
            return False, 'measurement fault: ' + '; '.join(self._last_guard.reasons)
        start = self._last_measured if start_from is None else \
            self._valid_inputs(start_from)
        if start is None:
            return False, f'actuator set-points {np.asarray(start_from).tolist()} not usable'
        inside = self.settings.limits.contains(start)
        if not np.all(inside):
            names = [n for n, ok in zip(self.spec.input_names, inside) if not ok]
            what = 'measured inputs' if start_from is None else 'actuator set-points'
            return False, (f'{what} {start.tolist()} outside the bounds for {names}; bring '
                           'them inside in manual first')
        self._prev_cmd = start.copy()
        self._t_cmd_s = None       # the first AUTO move is worth one full sample
        self.mode = Mode.AUTO
        return True, ''

    def reset(self) -> None:
        """Reset the estimator (re-initialised from the next valid measurement)."""
        self._estimator.reset()
        self._guard.reset()
        self._last_dU = np.zeros_like(self._last_dU)

    # ----------------------------------------------------------------- step
    @property
    def active_setpoint(self) -> np.ndarray:
        """The set-point the controller aims at now (engineering units): :attr:`setpoint`
        through the set-point filter (``setpoint_time_constant_s``)."""
        return self.setpoint.copy() if self._sp_active is None else self._sp_active.copy()

    def _advance_setpoint_filter(self, y: np.ndarray, valid: np.ndarray, auto: bool) -> None:
        """One sample of the set-point filter: towards the set-point in AUTO, on the valid
        measured outputs in MANUAL (so AUTO starts from where the process is)."""
        a, sp = self._sp_pole, self.setpoint
        w = sp if self._sp_active is None else self._sp_active
        if auto:
            w = sp + a * (w - sp)                      # a = 0: the set-point itself
        else:
            w = np.where(a > 0, np.where(valid, y, w), sp)
        self._sp_active = np.asarray(w, dtype=float)

    def _reference(self, y_dev_now: np.ndarray) -> np.ndarray:
        sp = self.active_setpoint - self._y_nom
        return (sp[None, :] + self._ref_pow * (y_dev_now - sp)[None, :]).reshape(-1)

    def step(self, measurement: np.ndarray, time_s: float,
             measured_inputs: np.ndarray | None = None) -> ControlMove:
        """One sample: estimate, optimise, clamp, apply.

        Parameters
        ----------
        measurement : ndarray, shape (ny,)
            Measured (filtered) outputs, engineering units; NaN for missing/stale.
        time_s : float
            Time of the sample, s (drives the fault timeout).
        measured_inputs : ndarray, shape (nu,), optional
            Measured inputs (rpm, kg/h). In MANUAL they are the inputs the estimator assumes
            applied; in AUTO the controller's own last command is used.

        Returns
        -------
        ControlMove
        """
        t0 = time.perf_counter()
        y = np.asarray(measurement, dtype=float).reshape(-1)
        if y.shape != (self.ny,):
            raise ValueError(f'measurement: expected {self.ny} values, got {y.shape}')
        u_meas = self._valid_inputs(measured_inputs)
        if u_meas is not None:
            self._last_measured = u_meas
        guard = self._guard.check(y, float(time_s))
        self._last_guard = guard
        y_dev = np.where(guard.valid, y - self._y_nom, np.nan)
        auto = self.mode is Mode.AUTO
        self._advance_setpoint_filter(y, guard.valid, auto)
        applied = self._prev_cmd if auto else self._last_measured
        est = self._estimator
        if not est.initialised:
            if applied is None or not np.all(guard.valid):
                why = 'no valid measured inputs' if applied is None else \
                    'waiting for valid outputs: ' + '; '.join(guard.reasons)
                cmd = applied.copy() if applied is not None else np.full(self.nu, np.nan)
                return ControlMove(cmd, auto and applied is not None, self.mode,
                                   Level.ERROR if auto else Level.WARN, 'waiting', why,
                                   float(time_s), valid_outputs=guard.valid,
                                   step_time_s=time.perf_counter() - t0)
            est.initialise(y_dev, self.spec.inputs_to_model(applied))
        est.correct(y_dev, guard.valid)
        u_prev = self.spec.inputs_to_model(applied)
        s = self.settings
        interval = s.limits.move_interval(s.ts, float(time_s), self._t_cmd_s)
        level, status, message = Level.OK, 'ok', ''
        solver_status, iters, solve_time = 'none', 0, 0.0
        dU = np.zeros(s.control_horizon * self.nu)
        clamped = False
        yfree = self.pred.Phi @ est.x + self.pred.Psi @ u_prev
        if not auto:
            status = 'manual'
            cmd = applied.copy()
        elif guard.fault:
            level, status = Level.ERROR, 'hold_measurement'
            message = 'holding inputs: ' + '; '.join(guard.reasons)
            cmd = self._prev_cmd.copy()
        elif not np.all(s.limits.contains(self._prev_cmd)):
            # bounds tightened live below the command: back inside at the rate limit first
            # (the QP's first-move box would be a single point and its later rows infeasible)
            level, status = Level.WARN, 'returning'
            message = (f'command {np.round(self._prev_cmd, 4).tolist()} outside the bounds '
                       f'{list(s.limits.minimum)}..{list(s.limits.maximum)}: returning at the '
                       'rate limit')
            inside = np.clip(self._prev_cmd, s.limits.minimum, s.limits.maximum)
            cmd = s.limits.clamp(self._prev_cmd, inside, interval)
            self._prev_cmd = cmd
        else:
            y_now = np.where(guard.valid, y_dev, (self.model.C @ est.x_plant) + est.disturbance)
            ok, dU, solver_status, iters, solve_time = self._solve(yfree, u_prev, y_now)
            if not ok:
                level, status = Level.ERROR, 'hold_solver'
                message = f'QP failed ({solver_status}): holding inputs'
                dU = np.zeros_like(dU)
                cmd = self._prev_cmd.copy()
            else:
                # inside the amplitude already (QP); the clip only guards the inverse
                raw = self.spec.inputs_from_model(
                    np.clip(u_prev + dU[:self.nu], self._u_lo, self._u_hi))
                cmd = s.limits.clamp(self._prev_cmd, raw, interval)
                clamped = bool(np.any(np.abs(cmd - raw) > 1e-9 * np.maximum(1, np.abs(raw))))
                if solver_status != 'solved' and not solver_status.endswith('(polished)'):
                    level, status = Level.WARN, 'degraded'
                    message = f'solver: {solver_status}'
                if not np.all(guard.valid):
                    level, status = Level.WARN, 'degraded'
                    message = 'predicting without: ' + '; '.join(guard.reasons)
            self._prev_cmd = cmd
        u_applied = self.spec.inputs_to_model(cmd)
        if auto:
            dU[:self.nu] = u_applied - u_prev
            self._t_cmd_s = float(time_s)
        pred = (yfree + self.pred.Theta @ dU).reshape(s.prediction_horizon, self.ny) \
            + self._y_nom
        if auto:
            planned = self.spec.inputs_from_model(
                u_prev + np.cumsum(dU.reshape(s.control_horizon, self.nu), axis=0))
        else:
            planned = np.tile(cmd, (s.control_horizon, 1))
        disturbance = est.disturbance.copy()
        est.predict(u_applied)
        return ControlMove(cmd, auto, self.mode, level, status, message, float(time_s),
                           solver_status, solve_time, iters, pred, planned, guard.valid,
                           clamped, disturbance, step_time_s=time.perf_counter() - t0)

    def _solve(self, yfree: np.ndarray, u_prev: np.ndarray, y_now: np.ndarray
               ) -> tuple[bool, np.ndarray, str, int, float]:
        s = self.settings
        M, nu = s.control_horizon, self.nu
        err = self._reference(y_now) - yfree
        q = self._q.copy()
        q[:M * nu] = self._G @ err
        l, u = self._l, self._u
        prev = self._prev_cmd
        lo0, hi0 = s.limits.model_first_move(self.spec, prev, s.ts)
        l[:nu], u[:nu] = lo0 - u_prev, hi0 - u_prev
        for m in range(1, M):
            lo, hi = s.limits.model_later_rate(self.spec, prev, s.ts, m)
            l[m * nu:(m + 1) * nu], u[m * nu:(m + 1) * nu] = lo, hi
        l[:M * nu] /= self._scale
        u[:M * nu] /= self._scale
        row = M * nu
        if M > 1:
            l[row:row + (M - 1) * nu] = np.tile((self._u_lo - u_prev) / self._scale[:nu], M - 1)
            u[row:row + (M - 1) * nu] = np.tile((self._u_hi - u_prev) / self._scale[:nu], M - 1)
            row += (M - 1) * nu
        P = s.prediction_horizon
        for i, sign, bound in self._soft_rows:
            free = yfree[i::self.ny]
            if sign > 0:
                l[row:row + P], u[row:row + P] = bound - free, np.inf
            else:
                l[row:row + P], u[row:row + P] = -np.inf, bound - free
            row += P
        if self._n_eps:
            l[row:], u[row:] = 0.0, np.inf
        self._solver.update(q=q, l=l, u=u)
        t0 = time.perf_counter()
        res = self._solver.solve(raise_error=False)
        status_val = res.info.status_val
        x = res.x
        usable = status_val in _USABLE_STATUS and x is not None and np.all(np.isfinite(x))
        polished = False
        if usable:
            x, polished = self._polish(x, res.y, q, l, u)
        ok = usable and (polished or status_val in _OK_STATUS)
        status = str(res.info.status) + (' (polished)' if polished else '')
        solve_time = time.perf_counter() - t0
        dU = x[:M * nu] * self._scale if ok else np.zeros(M * nu)
        return ok, dU, status, int(res.info.iter), solve_time

    def _polish(self, x, y, q, l, u) -> tuple[np.ndarray, bool]:
        # a feasible point: no move (the previous command is inside bounds and rates), each
        # slack at its output's current worst violation
        feasible = np.zeros(self._nz)
        row = self._soft_row0
        P = self.settings.prediction_horizon
        for i, sign, _ in self._soft_rows:
            e = self._soft.index(i)
            need = l[row:row + P] if sign > 0 else -u[row:row + P]
            feasible[self._nz - self._n_eps + e] = max(feasible[self._nz - self._n_eps + e],
                                                       float(np.max(need)), 0.0)
            row += P
        return polish_qp(self._P_dense, q, self._A_dense, l, u, x, y, x_feasible=feasible)
