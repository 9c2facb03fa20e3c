"""Polynomials in q^-1: roots, stability, reflection, z-coefficients."""

import numpy as np
import pytest
from scipy.signal import freqz

from tse_ident.polynomials import (as_poly, delay_of, is_stable, max_root_radius, poly_roots,
                                   reflect_into_unit_circle, z_coefficients)


def test_roots_ignore_delays_and_trailing_zeros():
    # B = -4.372e-6 q^-1 + 8.409e-6 q^-2 (eq. 4.13): one zero at 8.409/4.372
    np.testing.assert_allclose(poly_roots([0.0, -4.372e-6, 8.409e-6]), [8.409 / 4.372])
    np.testing.assert_allclose(np.sort(poly_roots([1.0, -0.5, 0.0]).real), [0.5])
    assert poly_roots([0.0, 0.0, 2.0]).size == 0
    assert delay_of([0, 0, 0.1, 0.4]) == 2


def test_stability_of_thesis_denominators():
    assert is_stable([1, -1.85, 0.853])        # eq. 4.13 A
    assert is_stable([1, -1.796, 0.809])       # eq. 5.4 F
    assert not is_stable([1, -1.265, -0.2911])  # eq. 4.14 C: root 1.464
    np.testing.assert_allclose(max_root_radius([1, -1.265, -0.2911]),
                               (1.265 + np.sqrt(1.265 ** 2 + 4 * 0.2911)) / 2)


def test_reflection_keeps_spectrum_shape_and_is_minimum_phase():
    c = np.array([1.0, -1.265, -0.2911])
    r = reflect_into_unit_circle(c)
    assert r[0] == 1.0 and is_stable(r)
    _, h1 = freqz(c, worN=64)
    _, h2 = freqz(r, worN=64)
    ratio = np.abs(h1) ** 2 / np.abs(h2) ** 2
    root = max_root_radius(c)
    np.testing.assert_allclose(ratio, root ** 2, rtol=1e-9)  # spectrum scaled by |r|^2


def test_reflection_leaves_stable_polynomial_alone():
    c = np.array([1.0, -0.366, -0.088])
    np.testing.assert_array_equal(reflect_into_unit_circle(c), c)


def test_z_coefficients_pad_to_equal_length():
    nz, dz = z_coefficients([0, 0.5], [1, -0.9, 0.2])
    np.testing.assert_array_equal(nz, [0, 0.5, 0])
    np.testing.assert_array_equal(dz, [1, -0.9, 0.2])


@pytest.mark.parametrize('bad,match', [([], 'non-empty'), ([1, np.nan], 'non-finite'),
                                       ([[1, 2]], 'non-empty 1-D')])
def test_as_poly_rejects_bad_input(bad, match):
    with pytest.raises(ValueError, match=match):
        as_poly(bad, 'A')


def test_as_poly_monic():
    with pytest.raises(ValueError, match='monic'):
        as_poly([2.0, 1.0], 'C', monic=True)
