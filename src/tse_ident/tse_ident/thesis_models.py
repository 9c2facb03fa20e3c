"""The thesis's identified models and their experiments, for simulation studies and tests.

Coefficients are those printed in the thesis (eq. 4.13, 4.14, 5.4, 5.7 and Table 7.1; see
THESIS.md sec. 3 and 5). Each case also holds the excitation of its experiment: RBS values,
band and levels (sec. 4.5.3, 5.3; 60 s per value), the input transform, the sample time,
and the fit the thesis reports (used to set the simulated noise level).

Eq. 4.14's noise polynomial ``C = 1 - 1.265 q^-1 - 0.2911 q^-2`` has a root at 1.464,
outside the unit circle. Such a C is not identifiable: the prediction-error estimate
converges to its minimum-phase spectral factor (root mirrored to 1/1.464), with the
innovation variance scaled by 1.464^2. :attr:`ThesisCase.identifiable` gives that model.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .excitation_design import rbs
from .pem import ModelOrders, PolyModel
from .polynomials import poly_roots, reflect_into_unit_circle

__all__ = ['CASES', 'ThesisCase']


@dataclass(frozen=True, eq=False)
class ThesisCase:
    """One identified thesis model with its experiment.

    Attributes
    ----------
    name : str
        E.g. ``'eq4.13'``.
    model : PolyModel
        Thesis coefficients (ARMAX; ``C`` as printed).
    thesis_std : tuple of float
        Printed standard errors in parameter order (a, b, c).
    orders : ModelOrders
    fit_percent : float
        Fit the thesis reports for this model.
    n_values, band, levels, hold_s : int, (float, float), (float, float), float
        RBS design of the experiment (physical units of the input).
    exponent : float or None
        Input transform ``u = x**exponent - nominal**exponent``; None: ``u = x - nominal``.
    nominal : float
        Nominal physical input.
    """

    name: str
    model: PolyModel
    thesis_std: tuple[float, ...]
    fit_percent: float
    n_values: int
    band: tuple[float, float]
    levels: tuple[float, float]
    hold_s: float
    exponent: float | None
    nominal: float

    @property
    def orders(self) -> ModelOrders:
        return self.model.orders

    @property
    def ts(self) -> float:
        return self.model.ts

    @property
    def identifiable(self) -> tuple[PolyModel, float]:
        """Model with C replaced by its minimum-phase factor, and the variance factor."""
        r = poly_roots(self.model.C)
        outside = r[np.abs(r) > 1.0]
        scale = float(np.prod(np.abs(outside)) ** 2) if outside.size else 1.0
        c = reflect_into_unit_circle(self.model.C)
        return self.model.replace(C=c, C_std=np.zeros_like(c)), scale

    def physical_input(self, rng: np.random.Generator) -> np.ndarray:
        """One RBS experiment sampled at ``ts`` (physical units, e.g. rpm or kg/h)."""
        seq = rbs(self.n_values, self.band, self.levels, self.hold_s, rng=rng)
        return seq.sample(self.ts)

    def model_input(self, x) -> np.ndarray:
        """Model input deviation from the physical input (transform minus nominal)."""
        x = np.asarray(x, dtype=float)
        if self.exponent is None:
            return x - self.nominal
        return x ** self.exponent - self.nominal ** self.exponent


def _armax(ts, A, B, C) -> PolyModel:
    return PolyModel.from_polynomials('armax', ts, A=A, B=B, C=C)


CASES: dict[str, ThesisCase] = {
    'eq4.13': ThesisCase(
        'eq4.13', _armax(1.0, [1, -1.85, 0.853], [0, -4.372e-6, 8.409e-6], [1, -0.366, -0.088]),
        (0.011, 0.011, 1.3e-6, 1.4e-6, 0.02, 0.02), 89.0, 120, (0.0, 0.08), (120.0, 160.0),
        60.0, 1.8, 140.0),
    'eq4.14': ThesisCase(
        'eq4.14', _armax(1.0, [1, -2.59, 2.229, -0.636], [0, -153.2, 155.0],
                         [1, -1.265, -0.2911]),
        (0.026, 0.052, 0.025, 12.99, 13.11, 0.034, 0.033), 59.0, 120, (0.0, 0.08),
        (120.0, 160.0), 60.0, -0.2, 140.0),
    'eq5.4': ThesisCase(
        'eq5.4', _armax(1.0, [1, -1.796, 0.809], [0.0] * 25 + [0.0879, 0.488], [1, -0.15]),
        (0.009, 0.008, 0.058, 0.065, 0.009), 93.0, 150, (0.0, 0.06), (4.0, 8.0), 60.0, None,
        6.0),
    'eq5.7': ThesisCase(
        'eq5.7', _armax(2.0, [1, -1.581, 0.588], [0.0] * 29 + [1.37e-3, 1.63e-3], [1, -0.05]),
        (0.037, 0.036, 6.6e-4, 7.1e-4, 0.04), 71.0, 150, (0.0, 0.06), (4.0, 8.0), 60.0, None,
        6.0),
    'table7.1-r1': ThesisCase(
        'table7.1-r1', _armax(4.0, [1, -0.9204], [0, 0.01077], [1, -0.4906]),
        (0.004, 0.0005, 0.0046), 90.0, 120, (0.0, 0.08), (100.0, 120.0), 60.0, None, 110.0),
    'table7.1-r2': ThesisCase(
        'table7.1-r2', _armax(4.0, [1, -0.9179], [0, 0.01054], [1, -0.5535]),
        (0.004, 0.0005, 0.0047), 88.0, 120, (0.0, 0.08), (120.0, 140.0), 60.0, None, 130.0),
    'table7.1-r3': ThesisCase(
        'table7.1-r3', _armax(4.0, [1, -0.9309], [0, 0.00793], [1, -0.4241]),
        (0.005, 0.0005, 0.0049), 86.0, 120, (0.0, 0.08), (140.0, 160.0), 60.0, None, 150.0),
}
