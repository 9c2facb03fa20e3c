"""Delay and order search over a grid, ranked by AIC, FPE and fit (thesis sec. 4.3).

Every candidate is estimated on the estimation samples and scored on the validation
samples (fit of eq. 4.8, infinite horizon, simulated from the record start). Candidates
whose estimation fails (too short, singular) are listed with the reason instead of a score.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from ._blas import single_threaded_blas
from .errors import DataError, IdentificationError
from .pem import ModelOrders, PemSettings, PolyModel, arx, estimate
from .validation import compare

__all__ = ['Candidate', 'SearchResult', 'delay_search', 'order_grid', 'order_search']

CRITERIA = ('aic', 'fpe', 'fit')


@dataclass(frozen=True, eq=False)
class Candidate:
    """One grid point: its orders, the model (None if it failed) and its scores."""

    orders: ModelOrders
    model: PolyModel | None
    aic: float
    fpe: float
    fit_percent: float
    fit_one_step_percent: float
    error: str = ''

    def row(self) -> dict:
        return {'model': self.orders.label, 'n_params': self.orders.n_params,
                'aic': self.aic, 'fpe': self.fpe, 'fit_percent': self.fit_percent,
                'fit_one_step_percent': self.fit_one_step_percent, 'error': self.error}


@dataclass(frozen=True, eq=False)
class SearchResult:
    """All candidates, and the ranking by one criterion."""

    candidates: tuple[Candidate, ...]

    def ranked(self, criterion: str = 'aic') -> list[Candidate]:
        """Successful candidates, best first (low AIC/FPE, high fit)."""
        if criterion not in CRITERIA:
            raise ValueError(f'criterion must be one of {CRITERIA}, got {criterion!r}')
        ok = [c for c in self.candidates if c.model is not None]
        if criterion == 'fit':
            return sorted(ok, key=lambda c: -c.fit_percent)
        return sorted(ok, key=lambda c: getattr(c, criterion))

    def best(self, criterion: str = 'aic') -> Candidate:
        r = self.ranked(criterion)
        if not r:
            raise IdentificationError('no candidate of the grid could be estimated: ' +
                                      '; '.join(f'{c.orders.label}: {c.error}'
                                                for c in self.candidates[:5]))
        return r[0]


def order_grid(structure: str, *, na: Iterable[int] = (0,), nb: Iterable[int] = (1,),
               nc: Iterable[int] = (0,), nd: Iterable[int] = (0,), nf: Iterable[int] = (0,),
               nk: Iterable[int] = (1,)) -> list[ModelOrders]:
    """Cartesian product of order ranges for one structure."""
    out = []
    for a, b, c, d, f, k in itertools.product(na, nb, nc, nd, nf, nk):
        out.append(ModelOrders(structure, a, b, c, d, f, k))
    return out


@single_threaded_blas
def order_search(y, u, grid: Sequence[ModelOrders], ts: float = 1.0, *,
                 estimation: slice | None = None, validation: slice | None = None,
                 settings: PemSettings = PemSettings()) -> SearchResult:
    """Estimate every grid point and score it.

    Parameters
    ----------
    y, u : array_like, shape (N,)
    grid : sequence of ModelOrders
    ts : float
        Sample time (s).
    estimation : slice, optional
        Estimation samples (default: first half, as in the thesis).
    validation : slice, optional
        Scored samples (default: the whole record).
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    n = y.size
    est = estimation if estimation is not None else slice(0, n // 2)
    val = validation if validation is not None else slice(0, n)
    v0, v1, _ = val.indices(n)
    cands = []
    for o in grid:
        try:
            m = estimate(y[est], u[est], o, ts, settings=settings)
            c = compare(m, y, u, start=v0, stop=v1)
            cands.append(Candidate(o, m, m.aic, m.fpe, c.fit_percent, c.fit_one_step_percent))
        except (DataError, IdentificationError, np.linalg.LinAlgError, ValueError) as exc:
            cands.append(Candidate(o, None, math.inf, math.inf, -math.inf, -math.inf,
                                   f'{type(exc).__name__}: {exc}'))
    return SearchResult(tuple(cands))


@single_threaded_blas
def delay_search(y, u, nk_range: Iterable[int], *, na: int = 2, nb: int = 2,
                 ts: float = 1.0) -> tuple[int, dict[int, float]]:
    """Delay with the lowest ARX(na, nb, nk) loss over ``nk_range`` (like MATLAB delayest).

    Returns
    -------
    nk : int
        Best delay (samples).
    losses : dict
        Loss per tried delay.

    Notes
    -----
    All delays are compared on the same cost samples (those after the longest lag of the
    largest delay), so the losses are comparable.
    """
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float)
    nks = sorted(set(int(k) for k in nk_range))
    if not nks or nks[0] < 0:
        raise ValueError(f'nk_range must hold non-negative delays, got {nks}')
    n0 = max(na, nks[-1] + nb - 1)
    losses = {}
    for k in nks:
        skip = n0 - max(na, k + nb - 1)
        m = arx(y[skip:], u[skip:], na, nb, k, ts)
        losses[k] = m.loss
    best = min(losses, key=losses.get)
    return best, losses
