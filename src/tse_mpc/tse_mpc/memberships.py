"""Fuzzy membership functions of the operating regimes and their normalised weights.

The operating range of the scheduling variable z (screw speed N, rpm, in the thesis) is split
into M regimes with centres c_1 < ... < c_M. Each regime has a grade of membership mu_i(z);
the relative grades (eq. 7.4)

.. math:: h_i(z) = \\mu_i(z) / \\sum_j \\mu_j(z)

lie in [0, 1] and sum to 1 for every z, also outside the outermost centres (the outer
memberships are shoulders: mu_1 = 1 below c_1, mu_M = 1 above c_M).

Shapes
------
``triangular``
    The thesis's shape (Fig. 7.9): peaks at the centres, linear between neighbours; h is
    continuous but its slope jumps at the centres.
``trapezoidal``
    A plateau h_i = 1 of width ``plateau_fraction`` x spacing around each centre, linear
    ramps between the plateaus (triangular when ``plateau_fraction`` = 0).
``cosine``
    Like trapezoidal but with raised-cosine ramps: h is continuously differentiable.
``gaussian``
    Gaussian grades with standard deviation ``width_fraction`` x mean centre spacing,
    one-sided (shoulder) outer grades; smooth everywhere, overlapping all regimes.

The smoother shapes are the thesis's own proposal against the kicks of the n-PI at regime
changes (section 7.5.2).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['SHAPES', 'MembershipError', 'MembershipSettings', 'RegimeMemberships',
           'thesis_ch7_memberships']

SHAPES = ('triangular', 'trapezoidal', 'cosine', 'gaussian')


class MembershipError(ValueError):
    """A scheduling value is not finite, or membership settings are inconsistent."""


@dataclass(frozen=True)
class MembershipSettings:
    """Regimes and membership shape.

    Parameters
    ----------
    centres : tuple of float
        Regime centres of the scheduling variable (rpm for screw speed), strictly increasing.
    names : tuple of str
        Regime labels, one per centre, unique, non-empty, no commas or slashes (they are used
        in topic names and in the ``Float64MultiArray`` layout label).
    shape : str
        One of :data:`SHAPES`.
    plateau_fraction : float, optional
        ``trapezoidal`` and ``cosine``: fraction in [0, 1) of each gap between neighbouring
        centres where one weight is 1 (half of it on each side of a centre). Default (None):
        0.5 for ``trapezoidal``, 0.0 for ``cosine``; ignored by the other shapes.
    width_fraction : float
        ``gaussian``: standard deviation as a fraction (> 0) of the mean centre spacing.
    """

    centres: tuple[float, ...] = (110.0, 130.0, 150.0)
    names: tuple[str, ...] = ('regime1', 'regime2', 'regime3')
    shape: str = 'triangular'
    plateau_fraction: float | None = None
    width_fraction: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, 'centres', tuple(float(c) for c in self.centres))
        object.__setattr__(self, 'names', tuple(str(n) for n in self.names))
        c = np.asarray(self.centres, dtype=float)
        if c.size < 1:
            raise MembershipError('centres: need at least one regime centre')
        if not np.all(np.isfinite(c)):
            raise MembershipError(f'centres must be finite, got {self.centres}')
        if np.any(np.diff(c) <= 0.0):
            raise MembershipError(f'centres must be strictly increasing, got {self.centres}')
        if len(self.names) != c.size:
            raise MembershipError(
                f'names: {len(self.names)} names for {c.size} centres ({self.names})')
        if len(set(self.names)) != len(self.names):
            raise MembershipError(f'names must be unique, got {self.names}')
        for name in self.names:
            if not name or any(ch in name for ch in ',/ ') or not name[0].isalpha():
                raise MembershipError(
                    f'names: {name!r} must start with a letter and hold no comma, slash '
                    'or space')
        if self.shape not in SHAPES:
            raise MembershipError(f'shape {self.shape!r} is not one of {list(SHAPES)}')
        if self.plateau_fraction is None:
            object.__setattr__(self, 'plateau_fraction',
                               0.5 if self.shape == 'trapezoidal' else 0.0)
        object.__setattr__(self, 'plateau_fraction', float(self.plateau_fraction))
        if not (math.isfinite(self.plateau_fraction) and 0.0 <= self.plateau_fraction < 1.0):
            raise MembershipError(
                f'plateau_fraction must be in [0, 1), got {self.plateau_fraction}')
        if not (math.isfinite(self.width_fraction) and self.width_fraction > 0.0):
            raise MembershipError(f'width_fraction must be > 0, got {self.width_fraction}')


class RegimeMemberships:
    """Normalised regime weights h_i(z) (eq. 7.4) for a :class:`MembershipSettings`.

    Parameters
    ----------
    settings : MembershipSettings
        Centres, names and shape.
    """

    def __init__(self, settings: MembershipSettings | None = None) -> None:
        self.settings = settings if settings is not None else MembershipSettings()
        self._c = np.asarray(self.settings.centres, dtype=float)
        self._unit = np.eye(self._c.size)        # h_i at the centres (triangular shape)

    @property
    def names(self) -> tuple[str, ...]:
        """Regime labels, in weight order."""
        return self.settings.names

    @property
    def centres(self) -> NDArray[np.float64]:
        """Regime centres (unit of the scheduling variable), shape (M,)."""
        return self._c.copy()

    @property
    def n_regimes(self) -> int:
        """Number of regimes M."""
        return int(self._c.size)

    def weights(self, z: ArrayLike) -> NDArray[np.float64]:
        """Normalised weights h_i(z) (eq. 7.4).

        Parameters
        ----------
        z : float or array_like, shape (...)
            Scheduling variable (rpm for screw speed).

        Returns
        -------
        ndarray, shape (..., M)
            Weights in [0, 1], summing to 1 along the last axis.

        Raises
        ------
        MembershipError
            If any ``z`` is NaN or infinite.
        """
        z = np.asarray(z, dtype=float)
        if not np.all(np.isfinite(z)):
            raise MembershipError(f'scheduling variable must be finite, got {z}')
        if self.n_regimes == 1:
            return np.ones(z.shape + (1,))
        shape = self.settings.shape
        if shape == 'gaussian':
            return self._gaussian(z)
        if shape == 'triangular':
            return self._triangular(z)
        plateau = self.settings.plateau_fraction
        return self._piecewise(z, plateau, smooth=(shape == 'cosine'))

    def grades(self, z: ArrayLike) -> NDArray[np.float64]:
        """Grades of membership mu_i(z) before normalisation, shape (..., M).

        For the piecewise shapes the grades already sum to 1 and equal :meth:`weights`.
        """
        z = np.asarray(z, dtype=float)
        if self.settings.shape == 'gaussian' and self.n_regimes > 1:
            if not np.all(np.isfinite(z)):
                raise MembershipError(f'scheduling variable must be finite, got {z}')
            return np.exp(self._log_gaussian(z))
        return self.weights(z)

    def dominant(self, z: float) -> int:
        """Index of the regime with the largest weight at ``z``."""
        return int(np.argmax(self.weights(z)))

    # -- shapes ---------------------------------------------------------------------------
    def _triangular(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        """Triangles with shoulders: h_i is the linear interpolation of the i-th unit vector
        over the centres, held beyond the outer ones, which is what ``np.interp`` computes
        (the same numbers as :meth:`_piecewise` with no plateau, to rounding, at a fraction of
        its cost: the global n-MPC evaluates it on whole horizons several times a step)."""
        flat = z.reshape(-1)
        out = np.empty((flat.size, self._c.size))
        for i in range(self._c.size):
            out[:, i] = np.interp(flat, self._c, self._unit[i])
        return out.reshape(z.shape + (self._c.size,))

    def _piecewise(self, z: NDArray[np.float64], plateau: float,
                   smooth: bool) -> NDArray[np.float64]:
        """Shoulder/ramp partition of unity: in each gap the right weight rises from 0 to 1."""
        c = self._c
        out = np.zeros(z.shape + (c.size,))
        flat = z.reshape(-1)
        res = out.reshape(-1, c.size)
        gaps = np.diff(c)
        # index of the gap holding z (0 .. M-2), clamped outside the outer centres
        k = np.clip(np.searchsorted(c, flat, side='right') - 1, 0, c.size - 2)
        lo = c[k] + 0.5 * plateau * gaps[k]
        hi = c[k + 1] - 0.5 * plateau * gaps[k]
        t = np.clip((flat - lo) / (hi - lo), 0.0, 1.0)
        if smooth:
            t = 0.5 - 0.5 * np.cos(np.pi * t)
        rows = np.arange(flat.size)
        res[rows, k] = 1.0 - t
        res[rows, k + 1] += t
        return out

    def _log_gaussian(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        c = self._c
        sigma = self.settings.width_fraction * float(np.mean(np.diff(c)))
        d = (z[..., None] - c) / sigma
        # shoulders: the outer grades stay at 1 beyond the outer centres
        d[..., 0] = np.maximum(d[..., 0], 0.0)
        d[..., -1] = np.minimum(d[..., -1], 0.0)
        return -0.5 * d * d

    def _gaussian(self, z: NDArray[np.float64]) -> NDArray[np.float64]:
        logmu = self._log_gaussian(z)
        logmu -= np.max(logmu, axis=-1, keepdims=True)  # normalise in log space: no underflow
        mu = np.exp(logmu)
        return mu / np.sum(mu, axis=-1, keepdims=True)


def thesis_ch7_memberships(shape: str = 'triangular', names: Sequence[str] | None = None,
                           **kwargs: float) -> RegimeMemberships:
    """The thesis's three regimes on screw speed: centres 110, 130, 150 rpm (section 7.3)."""
    settings = MembershipSettings(
        centres=(110.0, 130.0, 150.0),
        names=tuple(names) if names is not None else ('regime1', 'regime2', 'regime3'),
        shape=shape, **kwargs)
    return RegimeMemberships(settings)
