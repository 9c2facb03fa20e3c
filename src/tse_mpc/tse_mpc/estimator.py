"""Offset-free state estimator: plant model + integrated-white-noise output disturbances.

This is the default estimator of MATLAB's ``mpcmove`` (thesis ch. 6, step 8): the plant
model is augmented with one integrator per measured output,

.. math::

    x(k+1) = A x(k) + B u(k) + B w_u(k), \\quad d(k+1) = d(k) + w_d(k), \\quad
    y(k) = C x(k) + d(k) + v(k),

and a steady-state Kalman filter estimates ``[x; d]``. With ``v`` of unit variance the
tuning is the ratio of the noise standard deviations: ``disturbance_noise_ratio`` (w_d / v,
per output; MATLAB's default 1) and ``input_noise_ratio`` (w_u / v, per input, model units;
default 0, i.e. the plant states run open loop and every model error lands in ``d``, which
is what makes the controller offset-free under model mismatch and slow drifts).

The filter is used in its *current* form (MATLAB's default): the measurement ``y(k)``
corrects the prior before the move ``u(k)`` is computed; then :meth:`predict` propagates
with the applied ``u(k)``. A step with some outputs invalid corrects with the valid ones only
(one-step optimal gain for that subset from the steady-state prior covariance).
"""
from __future__ import annotations

from dataclasses import dataclass
import itertools
import math

import control as ct
import numpy as np

from .lti_model import DiscreteModel, RealisationError

__all__ = ['EstimatorSettings', 'OffsetFreeEstimator']


def _ratios(name: str, values, n: int) -> np.ndarray:
    arr = np.broadcast_to(np.asarray(values, dtype=float), (n,)).copy() \
        if np.ndim(values) == 0 else np.asarray(values, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)) or np.any(arr < 0.0):
        raise ValueError(f'{name}: expected {n} finite values >= 0, got {values!r}')
    return arr


@dataclass(frozen=True)
class EstimatorSettings:
    """Noise ratios of the Kalman design (see module docstring).

    Parameters
    ----------
    disturbance_noise_ratio : float or tuple of float
        Std of the output-disturbance increments over the measurement-noise std, per output
        (> 0 for every output, else that output's offset is never removed).
    input_noise_ratio : float or tuple of float
        Std of unmeasured input disturbances (model units) over the measurement-noise std.
    """

    disturbance_noise_ratio: float | tuple[float, ...] = 1.0
    input_noise_ratio: float | tuple[float, ...] = 0.0

    def __post_init__(self) -> None:
        for name in ('disturbance_noise_ratio', 'input_noise_ratio'):
            value = getattr(self, name)
            values = (value,) if np.ndim(value) == 0 else tuple(value)
            if not values or not all(math.isfinite(float(v)) and float(v) >= 0.0
                                     for v in values):
                raise ValueError(f'{name}: expected finite values >= 0, got {value!r}')
        dist = self.disturbance_noise_ratio
        if any(float(v) == 0.0 for v in ((dist,) if np.ndim(dist) == 0 else dist)):
            raise ValueError('disturbance_noise_ratio: must be > 0 for every output '
                             '(offset-free estimation)')


class OffsetFreeEstimator:
    """Steady-state Kalman filter on the disturbance-augmented model.

    Parameters
    ----------
    model : DiscreteModel
    settings : EstimatorSettings

    Raises
    ------
    RealisationError
        The augmented model is not detectable (the plant has a pole at z = 1, so an output
        disturbance cannot be told from the plant's own integrator) or the Riccati equation
        has no stabilising solution.
    """

    def __init__(self, model: DiscreteModel, settings: EstimatorSettings | None = None
                 ) -> None:
        self.model = model
        self.settings = settings or EstimatorSettings()
        n, nu, ny = model.n_states, model.n_inputs, model.n_outputs
        self.n, self.nu, self.ny = n, nu, ny
        smin = np.linalg.svd(np.eye(n) - model.A, compute_uv=False)[-1]
        if smin < 1e-9:
            raise RealisationError('estimator: the plant has a pole at z = 1 (integrator); '
                                   'output disturbances are then not observable')
        self.A = np.block([[model.A, np.zeros((n, ny))], [np.zeros((ny, n)), np.eye(ny)]])
        self.B = np.vstack([model.B, np.zeros((ny, nu))])
        self.C = np.hstack([model.C, np.eye(ny)])
        dist = _ratios('disturbance_noise_ratio', self.settings.disturbance_noise_ratio, ny)
        inp = _ratios('input_noise_ratio', self.settings.input_noise_ratio, nu)
        G = np.block([[model.B * inp, np.zeros((n, ny))], [np.zeros((ny, nu)), np.diag(dist)]])
        QN = np.eye(nu + ny)
        RN = np.eye(ny)
        try:
            _, P, _ = ct.dlqe(self.A, G, self.C, QN, RN)
        except Exception as exc:  # python-control raises several types from its DARE
            raise RealisationError(f'estimator: Kalman design failed: {exc}') from None
        P = np.asarray(P)
        self.P = 0.5 * (P + P.T)
        self._gains: dict[tuple[int, ...], np.ndarray] = {}
        for k in range(1, ny + 1):
            for subset in itertools.combinations(range(ny), k):
                cs = self.C[list(subset)]
                S = cs @ self.P @ cs.T + RN[np.ix_(subset, subset)]
                self._gains[subset] = np.linalg.solve(S, cs @ self.P).T
        self.gain = self._gains[tuple(range(ny))]
        self.x = np.zeros(n + ny)
        self.initialised = False
        self.innovation = np.zeros(ny)

    @property
    def x_plant(self) -> np.ndarray:
        """Plant-state estimate, shape (n,)."""
        return self.x[:self.n]

    @property
    def disturbance(self) -> np.ndarray:
        """Output-disturbance estimate (model output units), shape (ny,)."""
        return self.x[self.n:]

    def reset(self) -> None:
        """Forget the state; the next :meth:`initialise` starts afresh."""
        self.x = np.zeros(self.n + self.ny)
        self.initialised = False
        self.innovation = np.zeros(self.ny)

    def initialise(self, y: np.ndarray, u: np.ndarray) -> None:
        """Start at rest under input ``u`` with the disturbance explaining ``y``.

        ``x = (I - A)^-1 B u`` and ``d = y - C x`` (0 for NaN entries), so the first
        innovation is zero and no move is kicked by the start (bumpless).
        """
        xs = self.model.steady_state(np.asarray(u, dtype=float))
        d = np.asarray(y, dtype=float) - self.model.C @ xs
        self.x = np.concatenate([xs, np.where(np.isfinite(d), d, 0.0)])
        self.initialised = True
        self.innovation = np.zeros(self.ny)

    def correct(self, y: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
        """Measurement update with ``y(k)`` (model units); returns the posterior ``[x; d]``.

        Outputs with ``valid`` False (or non-finite) are skipped.
        """
        y = np.asarray(y, dtype=float)
        ok = np.isfinite(y) if valid is None else (np.asarray(valid, bool) & np.isfinite(y))
        self.innovation = np.where(ok, y - self.C @ self.x, 0.0)
        subset = tuple(int(i) for i in np.flatnonzero(ok))
        if subset:
            self.x = self.x + self._gains[subset] @ self.innovation[list(subset)]
        return self.x

    def predict(self, u: np.ndarray) -> None:
        """Time update with the input ``u(k)`` applied over the coming sample."""
        self.x = self.A @ self.x + self.B @ np.asarray(u, dtype=float)
