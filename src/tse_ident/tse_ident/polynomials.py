"""Polynomials in the backward shift operator q^-1 (MATLAB's convention).

A polynomial ``p = [p0, p1, ..., pn]`` stands for ``p0 + p1 q^-1 + ... + pn q^-n``. ``B``
carries ``nk`` leading zeros for the input delay; monic polynomials (A, C, D, F) start with 1.

Roots are reported in the z-plane: ``p(z^-1) = z^-n (p0 z^n + ... + pn)``, so the finite roots
are those of the ordinary polynomial with the same coefficients (leading zeros of ``p`` are
pure delays, trailing zeros only lower the degree).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    'as_poly',
    'delay_of',
    'is_stable',
    'max_root_radius',
    'poly_roots',
    'reflect_into_unit_circle',
    'z_coefficients',
]


def as_poly(coefficients, name: str, *, monic: bool = False) -> np.ndarray:
    """Return ``coefficients`` as a finite, non-empty 1-D float array.

    Parameters
    ----------
    coefficients : array_like, shape (n + 1,)
        Coefficients of q^0, q^-1, ...
    name : str
        Name used in error messages.
    monic : bool
        Require the first coefficient to be 1.

    Raises
    ------
    ValueError
        If the array is empty, not 1-D, not finite or (``monic``) does not start with 1.
    """
    p = np.asarray(coefficients, dtype=float)
    if p.ndim != 1 or p.size == 0:
        raise ValueError(f'{name} must be a non-empty 1-D coefficient list, got shape {p.shape}')
    if not np.all(np.isfinite(p)):
        raise ValueError(f'{name} has non-finite coefficients: {p.tolist()}')
    if monic and p[0] != 1.0:
        raise ValueError(f'{name} must be monic (start with 1), got {p[0]!r}')
    return p


def delay_of(b) -> int:
    """Number of leading zeros of ``b`` (the delay nk in samples)."""
    b = np.asarray(b, dtype=float)
    nz = np.flatnonzero(b != 0.0)
    if nz.size == 0:
        raise ValueError('B is identically zero: it has no delay')
    return int(nz[0])


def poly_roots(p) -> np.ndarray:
    """Finite z-plane roots of ``p(q^-1)``; pure delays (leading zeros) are not roots."""
    p = np.asarray(p, dtype=float)
    nz = np.flatnonzero(p != 0.0)
    if nz.size == 0:
        return np.zeros(0, dtype=complex)
    core = p[nz[0]:nz[-1] + 1]
    if core.size < 2:
        return np.zeros(0, dtype=complex)
    return np.roots(core).astype(complex)


def max_root_radius(p) -> float:
    """Largest root modulus of ``p`` (0 for a constant)."""
    r = poly_roots(p)
    return float(np.max(np.abs(r))) if r.size else 0.0


def is_stable(p, margin: float = 0.0) -> bool:
    """True if every root of ``p`` lies strictly inside the circle of radius ``1 - margin``."""
    return max_root_radius(p) < 1.0 - margin


def reflect_into_unit_circle(p, radius: float = 0.999) -> np.ndarray:
    """Mirror roots outside the unit circle to ``1/conj(r)``; clamp roots on it to ``radius``.

    The leading coefficient is kept, so a monic polynomial stays monic. For a noise
    polynomial this gives the minimum-phase spectral factor (same spectrum shape); for a
    denominator it is the usual stabilising projection of prediction-error methods.

    Parameters
    ----------
    p : array_like
        Polynomial in q^-1 with ``p[0] != 0``.
    radius : float
        Roots whose modulus after mirroring is still >= ``radius`` are pulled in to it.
    """
    p = np.asarray(p, dtype=float)
    if p.size < 2:
        return p.copy()
    if p[0] == 0.0:
        raise ValueError('cannot reflect a polynomial with a leading zero')
    r = np.roots(p)
    mag = np.abs(r)
    if np.all(mag < radius):
        return p.copy()
    out = np.where(mag > 1.0, 1.0 / np.conj(r), r)
    mag = np.abs(out)
    out = np.where(mag >= radius, out / np.maximum(mag, 1e-300) * radius, out)
    q = np.real(np.poly(out)) * p[0]
    return q


def z_coefficients(num, den) -> tuple[np.ndarray, np.ndarray]:
    """Turn ``num(q^-1)/den(q^-1)`` into equal-length coefficient lists in powers of z.

    Multiplying numerator and denominator by ``z^n`` (``n`` the longer length minus one)
    gives polynomials in descending powers of z, as ``control.tf(num, den, dt)`` expects.
    """
    num = np.asarray(num, dtype=float)
    den = np.asarray(den, dtype=float)
    n = max(num.size, den.size)
    num_z = np.concatenate([num, np.zeros(n - num.size)])
    den_z = np.concatenate([den, np.zeros(n - den.size)])
    return num_z, den_z
