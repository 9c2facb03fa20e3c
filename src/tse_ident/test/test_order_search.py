"""Delay and order search: the true orders win on AIC/FPE; failures are listed, not fatal."""

import numpy as np
import pytest
from scipy.signal import lfilter

from tse_ident.errors import IdentificationError
from tse_ident.order_search import delay_search, order_grid, order_search
from tse_ident.pem import ModelOrders


def _arx_record(seed, n=3000, nk=3):
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.choice([-1.0, 1.0], n), rng.integers(1, 4, n))[:n]
    b = np.r_[np.zeros(nk), 1.0, 0.5]
    a = [1.0, -1.5, 0.7]
    return lfilter(b, a, u) + lfilter([1.0], a, 0.3 * rng.standard_normal(n)), u


def test_true_arx_orders_and_delay_win():
    y, u = _arx_record(0)
    grid = order_grid('arx', na=range(1, 4), nb=range(1, 4), nk=range(1, 5))
    res = order_search(y, u, grid)
    assert len(res.candidates) == 36
    for crit in ('aic', 'fpe'):
        best = res.best(crit).orders
        assert (best.na, best.nb, best.nk) == (2, 2, 3), crit
    ranked = res.ranked('fit')
    assert ranked[0].fit_percent >= ranked[-1].fit_percent
    row = res.best().row()
    assert row['model'] == 'arx(2,2,3)' and row['n_params'] == 4


def test_delay_search_finds_the_delay():
    y, u = _arx_record(1, nk=5)
    nk, losses = delay_search(y, u, range(0, 10))
    assert nk == 5
    assert losses[5] < 0.5 * min(v for k, v in losses.items() if k != 5)


def test_armax_grid_prefers_the_noise_model_it_needs():
    rng = np.random.default_rng(2)
    n = 4000
    u = np.repeat(rng.choice([-1.0, 1.0], n), rng.integers(1, 4, n))[:n]
    a, b, c = [1.0, -0.9], [0.0, 0.5], [1.0, -0.7]
    y = lfilter(b, a, u) + lfilter(c, a, 0.3 * rng.standard_normal(n))
    res = order_search(y, u, order_grid('armax', na=[1, 2], nb=[1], nc=[0, 1, 2], nk=[1]))
    best = res.best('aic').orders
    assert (best.na, best.nc) == (1, 1)


def test_failed_candidates_are_reported():
    y, u = _arx_record(3, n=200)
    grid = [ModelOrders('arx', na=1, nb=1, nk=1), ModelOrders('arx', na=15, nb=15, nk=1)]
    res = order_search(y, u, grid)
    failed = [c for c in res.candidates if c.model is None]
    assert len(failed) == 1 and 'RecordTooShortError' in failed[0].error
    assert res.best().orders.na == 1
    with pytest.raises(IdentificationError, match='no candidate'):
        order_search(y, u, grid[1:]).best()
