"""Membership functions: partition of unity, continuity, shapes, bad input."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tse_mpc.memberships import (
    SHAPES, MembershipError, MembershipSettings, RegimeMemberships, thesis_ch7_memberships)

Z = np.linspace(60.0, 220.0, 16001)   # 0.01 rpm grid, well outside the outer centres


@pytest.mark.parametrize('shape', SHAPES)
def test_partition_of_unity_everywhere(shape: str) -> None:
    h = thesis_ch7_memberships(shape).weights(Z)
    assert h.shape == (Z.size, 3)
    assert np.all(h >= 0.0) and np.all(h <= 1.0)
    np.testing.assert_allclose(h.sum(axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize('shape', SHAPES)
def test_outer_regimes_take_over_outside_the_centres(shape: str) -> None:
    m = thesis_ch7_memberships(shape)
    np.testing.assert_allclose(m.weights(-1e6), [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(m.weights(1e6), [0.0, 0.0, 1.0], atol=1e-12)
    # monotone: the outer weight only grows beyond its centre
    below = m.weights(np.linspace(60.0, 110.0, 501))[:, 0]
    above = m.weights(np.linspace(150.0, 220.0, 701))[:, 2]
    assert np.all(np.diff(below) <= 1e-15) and np.all(np.diff(above) >= -1e-15)


@pytest.mark.parametrize('shape, lipschitz', [
    ('triangular', 1 / 20), ('trapezoidal', 1 / 10), ('cosine', np.pi / 40),
    ('gaussian', 0.1)])
def test_weights_are_continuous(shape: str, lipschitz: float) -> None:
    """|h(z + dz) - h(z)| <= L dz with the shape's analytic slope bound (no jumps)."""
    h = thesis_ch7_memberships(shape).weights(Z)
    dz = Z[1] - Z[0]
    assert np.max(np.abs(np.diff(h, axis=0))) <= lipschitz * dz * (1 + 1e-9)


def test_triangular_is_the_thesis_shape() -> None:
    """Peaks at 110/130/150 rpm, linear in between (Fig. 7.9), shoulders outside."""
    m = thesis_ch7_memberships('triangular')
    np.testing.assert_allclose(m.weights([100.0, 110.0, 115.0, 120.0, 137.0, 150.0, 165.0]),
                               [[1, 0, 0], [1, 0, 0], [0.75, 0.25, 0], [0.5, 0.5, 0],
                                [0, 0.65, 0.35], [0, 0, 1], [0, 0, 1]], atol=1e-12)


def test_trapezoidal_plateau_and_ramp() -> None:
    m = thesis_ch7_memberships('trapezoidal', plateau_fraction=0.5)   # plateaus +-5 rpm
    np.testing.assert_allclose(m.weights([114.9, 125.1, 134.0]), [[1, 0, 0], [0, 1, 0],
                                                                  [0, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(m.weights(117.5), [0.75, 0.25, 0.0], atol=1e-12)
    tri = thesis_ch7_memberships('triangular').weights(Z)
    np.testing.assert_allclose(
        thesis_ch7_memberships('trapezoidal', plateau_fraction=0.0).weights(Z), tri)


def test_cosine_is_smooth_and_symmetric() -> None:
    m = thesis_ch7_memberships('cosine')
    np.testing.assert_allclose(m.weights(115.0)[:2], [0.5 + 0.5 * np.cos(np.pi / 4),
                                                      0.5 - 0.5 * np.cos(np.pi / 4)])
    # derivative continuous: zero slope on both sides of every centre
    for c in (110.0, 130.0, 150.0):
        left = (m.weights(c) - m.weights(c - 1e-4)) / 1e-4
        right = (m.weights(c + 1e-4) - m.weights(c)) / 1e-4
        np.testing.assert_allclose(left, 0.0, atol=1e-3)
        np.testing.assert_allclose(right, 0.0, atol=1e-3)


def test_gaussian_is_normalised_gaussians() -> None:
    m = thesis_ch7_memberships('gaussian', width_fraction=0.5)   # sigma = 10 rpm
    mu = np.array([np.exp(-0.5 * 0.5 ** 2), np.exp(-0.5 * 1.5 ** 2), np.exp(-0.5 * 3.5 ** 2)])
    np.testing.assert_allclose(m.weights(115.0), mu / mu.sum(), rtol=1e-12)
    assert m.dominant(110.0) == 0 and m.dominant(130.0) == 1 and m.dominant(150.0) == 2


@pytest.mark.parametrize('shape', ['triangular', 'trapezoidal', 'cosine'])
def test_weight_is_one_at_each_centre(shape: str) -> None:
    np.testing.assert_allclose(thesis_ch7_memberships(shape).weights([110.0, 130.0, 150.0]),
                               np.eye(3), atol=1e-12)


@settings(max_examples=200, deadline=None)
@given(centres=st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=6, unique=True),
       z=st.floats(-1e4, 1e4), shape=st.sampled_from(SHAPES),
       frac=st.floats(0.05, 0.95))
def test_partition_of_unity_property(centres: list[float], z: float, shape: str,
                                     frac: float) -> None:
    c = sorted(centres)
    if len(c) > 1 and np.min(np.diff(c)) < 1e-3:
        return
    kw = {'plateau_fraction': frac} if shape in ('trapezoidal', 'cosine') else {}
    if shape == 'gaussian':
        kw = {'width_fraction': frac}
    m = RegimeMemberships(MembershipSettings(
        centres=tuple(c), names=tuple(f'r{i}' for i in range(len(c))), shape=shape, **kw))
    h = m.weights(z)
    assert np.all(h >= 0.0) and np.all(h <= 1.0)
    np.testing.assert_allclose(h.sum(), 1.0, atol=1e-12)


@pytest.mark.parametrize('z', [np.nan, np.inf, -np.inf])
def test_non_finite_scheduling_value_is_rejected(z: float) -> None:
    with pytest.raises(MembershipError, match='finite'):
        thesis_ch7_memberships().weights(z)


@pytest.mark.parametrize('kwargs, match', [
    ({'centres': (110.0, 110.0)}, 'strictly increasing'),
    ({'centres': (130.0, 110.0), 'names': ('a', 'b')}, 'strictly increasing'),
    ({'centres': (110.0, 130.0), 'names': ('a',)}, '1 names for 2 centres'),
    ({'centres': (110.0, 130.0), 'names': ('a', 'a')}, 'unique'),
    ({'centres': (110.0, 130.0), 'names': ('a,b', 'c')}, 'comma'),
    ({'centres': (110.0, 130.0), 'names': ('a', 'c'), 'shape': 'bell'}, 'shape'),
    ({'centres': (110.0, 130.0), 'names': ('a', 'c'), 'plateau_fraction': 1.0},
     'plateau_fraction'),
    ({'centres': (110.0, 130.0), 'names': ('a', 'c'), 'width_fraction': 0.0},
     'width_fraction'),
    ({'centres': (110.0, np.nan), 'names': ('a', 'c')}, 'finite'),
])
def test_bad_settings_name_the_field(kwargs: dict, match: str) -> None:
    with pytest.raises(MembershipError, match=match):
        MembershipSettings(**kwargs)
