"""Draws of the ch. 7 local models from Table 7.1's standard errors."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tse_mpc.local_model_draws import (LocalModelDraw, draw_local_models,
                                       load_local_uncertainty)


def test_the_shipped_file_gives_table_7_1_with_its_standard_errors() -> None:
    u = load_local_uncertainty()
    assert u.names == ('regime1', 'regime2', 'regime3') and u.ts_s == 4.0
    assert u.beta == (-0.9204, -0.9179, -0.9309) and u.gamma == (0.01077, 0.01054, 0.00793)
    assert u.beta_std == (0.004, 0.004, 0.005) and u.gamma_std == (0.0005,) * 3
    nominal = LocalModelDraw(-1, u.beta, u.gamma)
    np.testing.assert_allclose(nominal.gains(), (0.1353, 0.1284, 0.1147), atol=5e-4)
    np.testing.assert_allclose(nominal.time_constants_s(4.0), (48.2, 46.7, 55.9), atol=0.1)


def test_draws_scatter_around_the_fit_with_its_standard_errors() -> None:
    u = load_local_uncertainty()
    draws = draw_local_models(u, 4000, np.random.default_rng(3))
    assert len(draws) == 4000 and all(not d.rejected for d in draws)
    beta = np.array([d.beta for d in draws])
    gamma = np.array([d.gamma for d in draws])
    np.testing.assert_allclose(beta.mean(0), u.beta, atol=3e-4)
    np.testing.assert_allclose(beta.std(0), u.beta_std, rtol=0.05)
    np.testing.assert_allclose(gamma.std(0), u.gamma_std, rtol=0.05)
    # independent draws: the static gain spreads wider than gamma alone
    gains = np.array([d.gains() for d in draws])
    assert np.all(gains.std(0) / gains.mean(0) > np.array(u.gamma_std) / np.array(u.gamma))
    # the same seed gives the same plants
    again = draw_local_models(u, 5, np.random.default_rng(3))
    assert [d.beta for d in again] == [d.beta for d in draws[:5]]


def test_unstable_and_sign_changed_draws_are_rejected_with_the_reason(tmp_path) -> None:
    u = load_local_uncertainty()
    wide = type(u)(u.names, u.beta, u.gamma, (0.2, 0.2, 0.2), (0.02, 0.02, 0.02), u.ts_s)
    draws = draw_local_models(wide, 300, np.random.default_rng(0))
    rejected = [d for d in draws if d.rejected]
    assert rejected and len(rejected) < len(draws)
    assert any('outside (-1, 0)' in d.rejected for d in rejected)
    assert any('changed sign' in d.rejected for d in rejected)
    assert all(math.isnan(g) for d in rejected for g in d.gains())
    for d in draws:
        if not d.rejected:
            assert all(-1.0 < b < 0.0 for b in d.beta)
    with pytest.raises(ValueError, match='n must be'):
        draw_local_models(u, 0, np.random.default_rng(0))


@pytest.mark.parametrize('text, message', [
    ('regimes: [{name: r1, armax: {beta: -0.9, gamma: 0.01}}]', 'r1: std.beta'),
    ('regimes: [{name: r1, armax: {beta: -0.9, gamma: 0.01}, std: {beta: -1, gamma: 0}}]',
     'r1: std.beta must be a number >= 0'),
    ('regimes: [{name: r1, armax: {beta: .nan, gamma: 0.01}, std: {beta: 0, gamma: 0}}]',
     'r1: armax.beta'),
    ('regimes: []', 'no regimes'),
    ('[1, 2', 'cannot read'),
    ('just text', 'not a tse-multimodel/1 mapping'),
])
def test_a_broken_file_is_refused_naming_the_file_and_the_field(tmp_path, text: str,
                                                                message: str) -> None:
    path = tmp_path / 'local.yaml'
    path.write_text(text, encoding='utf-8')
    with pytest.raises(ValueError, match=message) as err:
        load_local_uncertainty(path)
    assert str(path) in str(err.value)
