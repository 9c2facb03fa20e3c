"""Linear building blocks of the plant: exact ZOH channels, dead times and scalar lags.

The thesis gives every channel of the extruder as a continuous transfer function with an
input dead time (eq. 6.5-6.8).  :class:`LtiChannel` turns one of them into the exact
zero-order-hold (ZOH) discrete state space at the simulator's internal step with
python-control's ``c2d`` once, at construction; each :meth:`LtiChannel.step` is then a few
float multiply-adds on plain Python lists (cheaper than numpy for 1-3 states, which matters at
1000 steps per second).  The dead time is an integer-sample FIFO, so a delay that is a
multiple of the step is reproduced exactly.

Timing convention used by every block here: ``step(u)`` holds ``u`` constant over
``[t_k, t_k + dt]`` and returns the output at ``t_k + dt``.  A step applied at the first call
therefore yields the continuous step response sampled at ``dt, 2 dt, ...`` with no extra lag.
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np

__all__ = ['DeadTime', 'FirstOrderLag', 'LtiChannel', 'delay_samples']


def delay_samples(delay_s: float, dt_s: float, name: str = 'delay_s') -> int:
    """Return a dead time as an exact number of samples.

    Parameters
    ----------
    delay_s : float
        Dead time in s, >= 0.
    dt_s : float
        Sample time in s, > 0.
    name : str
        Name used in the error message.

    Returns
    -------
    int
        ``delay_s / dt_s``.

    Raises
    ------
    ValueError
        If the dead time is negative, not finite, or not an integer multiple of ``dt_s``.
    """
    if not math.isfinite(delay_s) or delay_s < 0.0:
        raise ValueError(f'{name} must be finite and >= 0 s, got {delay_s!r}')
    if not math.isfinite(dt_s) or dt_s <= 0.0:
        raise ValueError(f'dt_s must be finite and > 0 s, got {dt_s!r}')
    n = round(delay_s / dt_s)
    if abs(n * dt_s - delay_s) > 1e-9 * max(1.0, delay_s):
        raise ValueError(
            f'{name} = {delay_s} s is not an integer multiple of the step {dt_s} s; '
            'dead times must be exact in samples')
    return int(n)


class DeadTime:
    """Pure input delay of an integer number of samples (a ring buffer).

    ``step(u)`` returns the input given ``n`` calls earlier, so that
    :math:`u_{out}(k) = u(k - n)`; ``n = 0`` passes the input through.

    Parameters
    ----------
    n_samples : int
        Delay in samples, >= 0.
    """

    def __init__(self, n_samples: int) -> None:
        if int(n_samples) != n_samples or n_samples < 0:
            raise ValueError(f'n_samples must be an integer >= 0, got {n_samples!r}')
        self.n_samples = int(n_samples)
        self._buf: list[float] = [0.0] * self.n_samples
        self._i = 0

    def reset(self, u0: float = 0.0) -> None:
        """Fill the line with ``u0`` (steady state)."""
        self._buf = [float(u0)] * self.n_samples
        self._i = 0

    def step(self, u: float) -> float:
        """Push ``u``, return the value pushed ``n_samples`` calls ago."""
        if self.n_samples == 0:
            return u
        i = self._i
        out = self._buf[i]
        self._buf[i] = u
        i += 1
        self._i = 0 if i == self.n_samples else i
        return out


class FirstOrderLag:
    """Unit-gain first-order lag :math:`1/(\\tau s + 1)`, exact under ZOH.

    Written by hand because a scalar exponential is exact and far cheaper than a
    python-control system: :math:`y_{k+1} = a y_k + (1 - a) u_k`, :math:`a = e^{-dt/\\tau}`.
    ``time_constant_s = 0`` passes the input through.

    Parameters
    ----------
    time_constant_s : float
        Time constant in s, >= 0.
    dt_s : float
        Step in s, > 0.
    """

    def __init__(self, time_constant_s: float, dt_s: float) -> None:
        if not math.isfinite(time_constant_s) or time_constant_s < 0.0:
            raise ValueError(f'time_constant_s must be finite and >= 0, got {time_constant_s!r}')
        if not math.isfinite(dt_s) or dt_s <= 0.0:
            raise ValueError(f'dt_s must be finite and > 0, got {dt_s!r}')
        self.a = math.exp(-dt_s / time_constant_s) if time_constant_s > 0.0 else 0.0
        self.y = 0.0

    def reset(self, y0: float = 0.0) -> None:
        """Set the output (and so the steady-state input) to ``y0``."""
        self.y = float(y0)

    def step(self, u: float) -> float:
        """Advance one step with input ``u``; return the new output."""
        self.y = self.a * self.y + (1.0 - self.a) * u
        return self.y


class LtiChannel:
    """One SISO channel: input dead time followed by a continuous transfer function.

    .. math:: y(s) = \\frac{b(s)}{a(s)} e^{-\\theta s} u(s)

    discretised exactly (ZOH) at ``dt_s``.  Used for g11, g, g12 and g22 of eq. 6.5-6.8 and
    for the local models of ch. 7.

    Parameters
    ----------
    num, den : sequence of float
        Numerator and denominator in descending powers of s; ``len(num) <= len(den)``.
    dt_s : float
        Internal step in s.
    delay_s : float
        Dead time in s; must be an integer multiple of ``dt_s``.
    name : str
        Used in error messages.

    Attributes
    ----------
    gain : float
        Steady-state gain b(0)/a(0) (output units per input unit).
    delay_samples : int
        Dead time in samples.
    A, B, C, D : numpy.ndarray
        The discrete state-space matrices (for tests and inspection).

    Raises
    ------
    ValueError
        On empty, non-finite or improper coefficients, a zero leading denominator coefficient,
        a pole at s = 0 (no steady state to reset to), or a dead time that is not a multiple of
        the step.
    """

    def __init__(self, num: Sequence[float], den: Sequence[float], dt_s: float,
                 delay_s: float = 0.0, name: str = 'channel') -> None:
        num_a = np.atleast_1d(np.asarray(num, dtype=float))
        den_a = np.atleast_1d(np.asarray(den, dtype=float))
        if num_a.size == 0 or den_a.size == 0:
            raise ValueError(f'{name}: num and den must not be empty')
        if not (np.all(np.isfinite(num_a)) and np.all(np.isfinite(den_a))):
            raise ValueError(f'{name}: num and den must be finite')
        if den_a[0] == 0.0:
            raise ValueError(f'{name}: leading coefficient of den must not be 0')
        if num_a.size > den_a.size:
            raise ValueError(f'{name}: improper transfer function (len(num) > len(den))')
        if den_a[-1] == 0.0:
            raise ValueError(f'{name}: den has a root at s = 0; no steady state exists')
        self.name = name
        self.dt_s = float(dt_s)
        self.delay_samples = delay_samples(delay_s, dt_s, f'{name}.delay_s')
        self.gain = float(num_a[-1] / den_a[-1])
        import control  # lazily: python-control pulls in matplotlib (~3 s per process)
        self.tf = control.tf(num_a, den_a)
        if den_a.size == 1:
            # Static gain: no states.
            self.A = np.zeros((0, 0))
            self.B = np.zeros((0, 1))
            self.C = np.zeros((1, 0))
            self.D = np.array([[num_a[0] / den_a[0]]])
        else:
            sysd = control.c2d(control.tf2ss(num_a, den_a), dt_s, method='zoh')
            self.A = np.asarray(sysd.A, dtype=float)
            self.B = np.asarray(sysd.B, dtype=float)
            self.C = np.asarray(sysd.C, dtype=float)
            self.D = np.asarray(sysd.D, dtype=float)
        n = self.A.shape[0]
        # Steady state per unit input: x = (I - A)^-1 B.
        self._xss = (np.linalg.solve(np.eye(n) - self.A, self.B).ravel().tolist()
                     if n else [])
        self._a = self.A.tolist()
        self._b = self.B.ravel().tolist()
        self._c = self.C.ravel().tolist()
        self._d = float(self.D[0, 0])
        self._n = n
        self._x = [0.0] * n
        self._fifo = DeadTime(self.delay_samples)
        self.y = 0.0

    def reset(self, u0: float = 0.0) -> float:
        """Put the channel at steady state for a constant input ``u0``; return the output."""
        u0 = float(u0)
        self._x = [v * u0 for v in self._xss]
        self._fifo.reset(u0)
        self.y = self.gain * u0
        return self.y

    def step(self, u: float) -> float:
        """Hold ``u`` over one step; return the output at the end of it."""
        ud = self._fifo.step(u)
        x = self._x
        n = self._n
        if n == 2:
            a, b, c = self._a, self._b, self._c
            x0 = a[0][0] * x[0] + a[0][1] * x[1] + b[0] * ud
            x1 = a[1][0] * x[0] + a[1][1] * x[1] + b[1] * ud
            x[0] = x0
            x[1] = x1
            self.y = c[0] * x0 + c[1] * x1 + self._d * ud
        elif n == 3:
            a, b, c = self._a, self._b, self._c
            r0, r1, r2 = a
            x0 = r0[0] * x[0] + r0[1] * x[1] + r0[2] * x[2] + b[0] * ud
            x1 = r1[0] * x[0] + r1[1] * x[1] + r1[2] * x[2] + b[1] * ud
            x2 = r2[0] * x[0] + r2[1] * x[1] + r2[2] * x[2] + b[2] * ud
            x[0] = x0
            x[1] = x1
            x[2] = x2
            self.y = c[0] * x0 + c[1] * x1 + c[2] * x2 + self._d * ud
        elif n == 1:
            x[0] = self._a[0][0] * x[0] + self._b[0] * ud
            self.y = self._c[0] * x[0] + self._d * ud
        else:
            new = [sum(aij * xj for aij, xj in zip(row, x)) + bi * ud
                   for row, bi in zip(self._a, self._b)]
            self._x = new
            self.y = sum(ci * xi for ci, xi in zip(self._c, new)) + self._d * ud
        return self.y

    @property
    def state(self) -> tuple[float, ...]:
        """Current state vector (copy)."""
        return tuple(self._x)
