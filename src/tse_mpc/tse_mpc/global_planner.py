"""Move planner of the global-model n-MPC: nonlinear least squares on eq. 7.3 over move blocks.

The ``global`` variant of :class:`tse_mpc.nmpc_control.MultimodelMpc` predicts T_m with the
fuzzy global model itself (:meth:`tse_mpc.multimodel.GlobalModel.predict`: every local model
runs on the planned N path and the weights h_i(N) move with it along the horizon), instead of
one local model per regime. With the centre temperatures of Table 7.2 that model has, between
110 and 130 rpm, an immediate response to N of about -0.1 degC/rpm (the weights shift) and a
static one of only +0.025 degC/rpm (a right-half-plane zero near 1/214 s): a planner needs a
horizon of several local time constants to see that a move pays off, and the moves a T_m step
needs are 5-10x what a local gain suggests.

Cost (MATLAB-style weights w, squared), over P samples and M move blocks:

.. math:: J = \\sum_{j=1}^{P} w_y^2 (r - d - y_m(k+j))^2 + \\sum_{b=0}^{M-1} w_{\\Delta u}^2
            (v_b - v_{b-1})^2 + \\sum_{b=0}^{M-1} L_b w_u^2 (v_b - N_{ss})^2,

v_b the screw speed held over block b (v_{-1} the applied command), block lengths L_b = 1, 2,
4, ... samples with the last stretched to P, d the output disturbance estimate, N_ss the
steady-state target (the static map's inverse at r - d). Bounds: N within the limits, the first
move within the rate limit. The cost is not convex (the inverse response), so it may be solved
from two starts, the previous plan shifted by one sample and the flat path at N_ss, and the
better result is kept. The flat start is solved from when there is no previous plan, when N_ss
moved more than :data:`RESTART_TARGET_MOVE_RPM` since the previous solve (a set-point change),
or when its own cost is already below the shifted plan's solution; otherwise one evaluation
decides it is not needed. On the pure speed_range (1724 solves) the two starts reached the same
minimum to 5e-12 relative in 90 % of the solves and differed by more than 0.1 % in three, two
of them at set-point changes: the rule halves the evaluations (10.0 -> 5.9 a step). scipy's bounded trust-region least squares (``trf``) does the solving
with the exact Jacobian of :meth:`tse_mpc.multimodel.GlobalModel.predict_with_sensitivity`:
M is small (6) and the residuals are cheap, so a general NLP solver buys nothing.

``solver='gauss_newton'`` (opt-in) solves the same problem with :func:`bounded_gauss_newton`,
a box-bounded Levenberg-Marquardt written here: for 6 variables scipy's ``trf`` spends about
2 ms per solve on its own set-up and bookkeeping (an SVD per iteration, the reflective
scaling) beside about 0.6 ms per residual-and-Jacobian evaluation, and the step time budget of
the node is what this trades against.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from tse_mpc.multimodel import GlobalModel
from tse_mpc.npi_control import SpeedLimits

__all__ = ['move_blocks', 'GlobalPlan', 'GlobalPlanner', 'SOLVERS', 'BoundedSolution',
           'bounded_gauss_newton']

#: Solvers of :class:`GlobalPlanner`: scipy's ``least_squares(method='trf')`` or
#: :func:`bounded_gauss_newton`.
SOLVERS = ('trf', 'gauss_newton')

#: A steady-state target (rpm) that moved more than this since the previous solve (a set-point
#: change, a jump of the disturbance estimate) makes the planner solve from the flat start too.
RESTART_TARGET_MOVE_RPM = 1.0


def move_blocks(horizon: int, n_blocks: int) -> tuple[int, ...]:
    """Block lengths (samples) 1, 2, 4, ... with the last stretched so they sum to ``horizon``.

    Fewer blocks come out when the doubling reaches the horizon first (e.g. P = 3, M = 6 gives
    (1, 2)).
    """
    if not (isinstance(horizon, int) and horizon >= 1):
        raise ValueError(f'horizon must be an integer >= 1, got {horizon!r}')
    if not (isinstance(n_blocks, int) and n_blocks >= 1):
        raise ValueError(f'n_blocks must be an integer >= 1, got {n_blocks!r}')
    blocks: list[int] = []
    used = 0
    for b in range(n_blocks):
        length = 2 ** b
        if used + length >= horizon or b == n_blocks - 1:
            blocks.append(horizon - used)
            break
        blocks.append(length)
        used += length
    return tuple(blocks)


@dataclass(frozen=True)
class BoundedSolution:
    """What :func:`bounded_gauss_newton` found: ``x``, ``cost`` = 0.5 |r|^2, residual
    evaluations ``nfev``, ``status`` (> 0 converged, 0 iteration limit; as scipy's)."""

    x: NDArray[np.float64]
    cost: float
    nfev: int
    status: int


def bounded_gauss_newton(fun, jac, x0: NDArray[np.float64], lb: NDArray[np.float64],
                         ub: NDArray[np.float64], *, max_iter: int = 50, ftol: float = 1e-8,
                         xtol: float = 1e-8, gtol: float = 1e-10) -> BoundedSolution:
    """Minimise 0.5 |fun(x)|^2 over lb <= x <= ub: Levenberg-Marquardt with an active set.

    Each iteration takes the Gauss-Newton step (J^T J + mu diag(J^T J)) dx = -J^T r on the free
    variables (those not at a bound with the gradient pushing out of the box), projects
    x + dx onto the box and accepts it when the cost drops (then mu / 3), else grows the
    damping (mu x 4). Stops when the cost drops by less than ``ftol`` relatively, the step is
    below ``xtol`` relatively, the projected gradient is below ``gtol``, or after
    ``max_iter`` accepted steps.
    """
    lb = np.asarray(lb, dtype=float)
    ub = np.asarray(ub, dtype=float)
    x = np.clip(np.asarray(x0, dtype=float), lb, ub)
    r = np.asarray(fun(x), dtype=float)
    cost, nfev, mu = 0.5 * float(r @ r), 1, 1e-3
    J = np.asarray(jac(x), dtype=float)
    for _ in range(max_iter):
        g = J.T @ r
        pinned = ((x <= lb) & (g > 0.0)) | ((x >= ub) & (g < 0.0))
        free = ~pinned
        if not free.any() or np.max(np.abs(g[free])) <= gtol:
            return BoundedSolution(x, cost, nfev, 1)
        Jf, gf = J[:, free], g[free]
        H = Jf.T @ Jf
        scale = np.maximum(np.diag(H), 1e-12)
        while True:
            dx = np.zeros_like(x)
            try:
                dx[free] = np.linalg.solve(H + mu * np.diag(scale), -gf)
            except np.linalg.LinAlgError:
                mu *= 4.0
                if mu > 1e10:
                    return BoundedSolution(x, cost, nfev, 2)
                continue
            x_new = np.clip(x + dx, lb, ub)
            r_new = np.asarray(fun(x_new), dtype=float)
            nfev += 1
            cost_new = 0.5 * float(r_new @ r_new)
            if math.isfinite(cost_new) and cost_new < cost:
                break
            mu *= 4.0
            if mu > 1e10:                 # no descent left: a (local) minimum
                return BoundedSolution(x, cost, nfev, 2)
        done = (cost - cost_new <= ftol * cost
                or np.linalg.norm(x_new - x) <= xtol * (xtol + np.linalg.norm(x)))
        x, r, cost, mu = x_new, r_new, cost_new, max(mu / 3.0, 1e-12)
        if done:
            return BoundedSolution(x, cost, nfev, 2)
        J = np.asarray(jac(x), dtype=float)
    return BoundedSolution(x, cost, nfev, 0)


@dataclass(frozen=True)
class GlobalPlan:
    """Result of one solve: block values (rpm), the N path and the T_m prediction (degC)."""

    blocks: NDArray[np.float64]
    path: NDArray[np.float64]
    predicted: NDArray[np.float64]
    cost: float
    status: str
    evaluations: int
    target_rpm: float


class GlobalPlanner:
    """Plans the screw-speed path on the global model (see the module docstring).

    Parameters
    ----------
    model : GlobalModel
        The controller's copy of eq. 7.3, kept current by the caller (its state is read, not
        changed).
    horizon, n_blocks : int
        P (samples) and the number of move blocks M.
    output_weight, move_weight, input_weight : float
        w_y (1/degC), w_du and w_u (1/rpm).
    limits : SpeedLimits
        Bounds and rate limit.
    ts_s : float
        Sample time (s), for the rate limit of the first move.
    solver : str
        One of :data:`SOLVERS` (module docstring).
    """

    def __init__(self, model: GlobalModel, horizon: int, n_blocks: int, output_weight: float,
                 move_weight: float, input_weight: float, limits: SpeedLimits, ts_s: float,
                 solver: str = 'trf') -> None:
        if solver not in SOLVERS:
            raise ValueError(f'solver {solver!r} is not one of {list(SOLVERS)}')
        self.solver = solver
        self.model = model
        self.horizon = horizon
        self.blocks = move_blocks(horizon, n_blocks)
        self.wy, self.wdu, self.wu = output_weight, move_weight, input_weight
        self.limits = limits
        self.ts_s = ts_s
        self._sqrt_len = np.sqrt(np.asarray(self.blocks, dtype=float))
        n_b = len(self.blocks)
        # constant parts of the Jacobian: the moves and the input weight
        self._move_jac = move_weight * (np.eye(n_b) - np.eye(n_b, k=-1))
        self._input_jac = input_weight * np.diag(self._sqrt_len)
        self._last: NDArray[np.float64] | None = None
        self._last_target: float | None = None
        self.last_status = 'none'
        self.last_iterations = 0

    def reset(self) -> None:
        """Forget the previous plan (warm start)."""
        self._last = None
        self._last_target = None

    def path(self, blocks: NDArray[np.float64]) -> NDArray[np.float64]:
        """N over the P samples (rpm) from the block values."""
        return np.repeat(blocks, self.blocks)

    def solve(self, setpoint_c: float, disturbance_c: float, u_prev: float,
              speed_offset_rpm: float = 0.0) -> GlobalPlan | None:
        """Best block values (commands, rpm) from ``u_prev`` for set-point ``setpoint_c``.

        The model runs on command + ``speed_offset_rpm`` (the speed the screw really turns);
        bounds and rates apply to the command. Returns None when the solver fails on both
        starts or returns non-finite values.
        """
        lim = self.limits
        lo0, hi0 = lim.move_bounds(u_prev, self.ts_s)
        n_b = len(self.blocks)
        lb = np.full(n_b, lim.u_min_rpm)
        ub = np.full(n_b, lim.u_max_rpm)
        lb[0], ub[0] = u_prev + lo0, u_prev + hi0
        if lo0 == hi0:
            # outside the bounds: the first move is forced; least_squares wants lb < ub
            ub[0] = lb[0] + 1e-9
        lb = np.minimum(lb, ub - 1e-9)
        off = float(speed_offset_rpm)
        target = self.model.inverse_steady_state(setpoint_c - disturbance_c,
                                                 lim.u_min_rpm + off, lim.u_max_rpm + off) - off
        r_eff = setpoint_c - disturbance_c

        # Both solvers ask for the Jacobian at points whose residuals they have just had, and
        # the block prediction gives both at once: keep the last one.
        last: dict[bytes, tuple[NDArray[np.float64], NDArray[np.float64]]] = {}

        def predicted(v: NDArray[np.float64]) -> tuple[NDArray[np.float64],
                                                       NDArray[np.float64]]:
            key = np.asarray(v, dtype=float).tobytes()
            if key not in last:
                last.clear()
                last[key] = self.model.predict_blocks(np.asarray(v, dtype=float) + off,
                                                      self.blocks)
            return last[key]

        def residuals(v: NDArray[np.float64]) -> NDArray[np.float64]:
            y = predicted(v)[0]
            dv = np.diff(np.r_[u_prev, v])
            return np.r_[self.wy * (r_eff - y), self.wdu * dv,
                         self.wu * self._sqrt_len * (v - target)]

        def jacobian(v: NDArray[np.float64]) -> NDArray[np.float64]:
            return np.vstack([-self.wy * predicted(v)[1], self._move_jac, self._input_jac])

        flat = np.full(n_b, target)
        starts = [flat]
        if self._last is not None and self._last.size == n_b:
            starts.insert(0, np.r_[self._last[1:], self._last[-1]])
        retarget = (self._last_target is None
                    or abs(target - self._last_target) > RESTART_TARGET_MOVE_RPM)
        self._last_target = target
        best = None
        evaluations = 0
        error = ''
        for i, s0 in enumerate(starts):
            x0 = np.clip(s0, lb, ub)
            if i == 1 and best is not None and not retarget:
                # The flat start runs only where it can pay (see the module docstring).
                r0 = residuals(x0)
                evaluations += 1
                if 0.5 * float(r0 @ r0) >= best.cost:
                    continue
            try:
                if self.solver == 'trf':
                    sol = least_squares(residuals, x0, jac=jacobian, bounds=(lb, ub),
                                        method='trf', x_scale=10.0, max_nfev=100)
                else:
                    sol = bounded_gauss_newton(residuals, jacobian, x0, lb, ub)
            except (ValueError, np.linalg.LinAlgError) as exc:
                error = f'error: {exc}'
                continue
            evaluations += int(sol.nfev)
            if not (np.all(np.isfinite(sol.x)) and math.isfinite(sol.cost)):
                continue
            if best is None or sol.cost < best.cost:
                best = sol
        self.last_iterations = evaluations
        if best is None:
            self.last_status = error or 'failed'
            return None
        self.last_status = 'solved' if best.status > 0 else f'max_nfev ({best.status})'
        v = np.clip(np.asarray(best.x, dtype=float), lb, ub)
        self._last = v
        path = self.path(v)
        return GlobalPlan(blocks=v, path=path, predicted=predicted(v)[0] + disturbance_c, cost=float(best.cost), status=self.last_status,
                          evaluations=evaluations, target_rpm=target)
