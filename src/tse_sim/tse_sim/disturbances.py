"""Noise and disturbance generators seen on the ZSK-25 (THESIS.md section 6, thesis ch. 2 and 4).

Every generator owns its own ``numpy.random.Generator`` (spawned by the plant from one
``numpy.random.SeedSequence(seed)``, one child per source in a fixed order, so that switching
one source off never changes the others' streams).  Normal deviates are drawn in blocks and
handed out one by one (:class:`NormalStream`): one scalar draw per call would cost more than
the whole model step.

Sources:

- :class:`WhiteNoise`: sensor noise, Gaussian, 1-sigma ``std``.
- :class:`Ripple`: pressure ripple at the screw rotation frequency ``harmonic * N / 60`` Hz
  (flights passing the transducer).  Sampled at 10 Hz, speeds above 300 rpm / harmonic alias;
  that is what a 10 Hz logger would record too.
- :class:`BandNoise`: surging, a band-limited random process (Butterworth band-pass on white
  noise, 1-15 cycles/min by default), scaled to a stationary standard deviation and started in
  its stationary distribution.  The plant uses one surging process for P_m, T_m and torque
  (one physical cause: the solid bed breaking up), scaled per output.
- :class:`Wander`: the hour-scale variation: a narrow-band process around ``1/period_s``
  built as an amplitude- and phase-modulated sinusoid whose quadrature amplitudes are
  Ornstein-Uhlenbeck processes with correlation time ``coherence_s``.
- :class:`SpeedSpikes`: pressure spikes while the screw speed changes fast.
- the heat-loss drift is deterministic (``rate * t``) and lives in the plant.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.linalg
import scipy.signal

__all__ = ['BandNoise', 'NormalStream', 'Ripple', 'SpeedSpikes', 'Wander', 'WhiteNoise']

_BLOCK = 4096


class NormalStream:
    """Standard normal deviates from ``rng``, drawn ``block`` at a time.

    Parameters
    ----------
    rng : numpy.random.Generator
        The source's own generator.
    block : int
        Deviates drawn per refill.
    """

    def __init__(self, rng: np.random.Generator, block: int = _BLOCK) -> None:
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f'rng must be a numpy.random.Generator, got {type(rng).__name__}')
        self._rng = rng
        self._block = int(block)
        self._buf: list[float] = []
        self._i = 0

    def next(self) -> float:
        """Return the next N(0, 1) deviate."""
        i = self._i
        if i >= len(self._buf):
            self._buf = self._rng.standard_normal(self._block).tolist()
            i = 0
        self._i = i + 1
        return self._buf[i]


class WhiteNoise:
    """Gaussian white noise with standard deviation ``std`` (units of the channel)."""

    def __init__(self, std: float, rng: np.random.Generator) -> None:
        _check_nonneg('std', std)
        self.std = float(std)
        self._n = NormalStream(rng)

    def step(self) -> float:
        """Return one sample."""
        return self.std * self._n.next() if self.std else 0.0


class Ripple:
    """Sinusoid at the screw rotation frequency.

    Parameters
    ----------
    amplitude : float
        Peak amplitude (channel units), >= 0.
    harmonic : float
        Multiple of the rotation frequency N/60 Hz (e.g. 2 for two flight tips), > 0.
    dt_s : float
        Step in s.
    phase0 : float
        Initial phase in rad.

    Notes
    -----
    The phase integrates :math:`\\phi_{k+1} = \\phi_k + 2\\pi h N_k/60\\, dt`, so the ripple
    follows speed changes without phase jumps.
    """

    def __init__(self, amplitude: float, harmonic: float, dt_s: float,
                 phase0: float = 0.0) -> None:
        _check_nonneg('amplitude', amplitude)
        if not harmonic > 0.0:
            raise ValueError(f'harmonic must be > 0, got {harmonic!r}')
        self.amplitude = float(amplitude)
        self._k = 2.0 * math.pi * float(harmonic) / 60.0 * float(dt_s)
        self.phase = float(phase0)

    def step(self, speed_rpm: float) -> float:
        """Advance by one step at screw speed ``speed_rpm``; return the ripple."""
        self.phase = (self.phase + self._k * speed_rpm) % (2.0 * math.pi)
        return self.amplitude * math.sin(self.phase)


class BandNoise:
    """Band-limited Gaussian noise with a given stationary standard deviation.

    Parameters
    ----------
    low_hz, high_hz : float
        Pass band in Hz, ``0 < low_hz < high_hz < 1 / (2 dt_s)``.
    std : float
        Stationary 1-sigma of the output, >= 0.
    dt_s : float
        Step in s.
    rng : numpy.random.Generator
        The source's own generator (also draws the initial stationary state).
    order : int
        Butterworth prototype order (the band-pass has ``2 order`` states), >= 1.

    Notes
    -----
    A Butterworth band-pass (``scipy.signal.butter``) run as cascaded second-order sections
    (transposed direct form II, plain floats: the cheapest exact form per step) on unit white
    noise.  The output is scaled with the stationary variance from the discrete Lyapunov
    equation of the same filter, :math:`P = A P A^T + B B^T`,
    :math:`\\sigma^2 = C P C^T + D^2`; the filter is run for five periods of the low band edge
    at construction so that it starts in its stationary regime.
    """

    def __init__(self, low_hz: float, high_hz: float, std: float, dt_s: float,
                 rng: np.random.Generator, order: int = 2) -> None:
        nyq = 0.5 / dt_s
        if not (0.0 < low_hz < high_hz < nyq):
            raise ValueError(
                f'band must satisfy 0 < low_hz < high_hz < {nyq} Hz, got {low_hz}, {high_hz}')
        if int(order) != order or order < 1:
            raise ValueError(f'order must be an integer >= 1, got {order!r}')
        _check_nonneg('std', std)
        fs = 1.0 / dt_s
        z, p, k = scipy.signal.butter(int(order), [low_hz, high_hz], btype='bandpass', fs=fs,
                                      output='zpk')
        A, B, C, D = scipy.signal.zpk2ss(z, p, k)
        P = scipy.linalg.solve_discrete_lyapunov(A, B @ B.T)
        var = float((C @ P @ C.T)[0, 0] + D[0, 0] ** 2)
        sos = scipy.signal.zpk2sos(z, p, k)
        sos[0, :3] *= float(std) / math.sqrt(var)
        self.std = float(std)
        self._sos = [tuple(float(c) for c in row) for row in sos]
        self._z = [[0.0, 0.0] for _ in self._sos]
        self._n = NormalStream(rng)
        for _ in range(int(math.ceil(5.0 / (low_hz * dt_s)))):
            self.step()

    def step(self) -> float:
        """Return one sample."""
        x = self._n.next()
        for (b0, b1, b2, _a0, a1, a2), z in zip(self._sos, self._z):
            y = b0 * x + z[0]
            z[0] = b1 * x - a1 * y + z[1]
            z[1] = b2 * x - a2 * y
            x = y
        return x


class Wander:
    """Narrow-band slow variation with period about ``period_s`` (the hour-scale wander).

    .. math:: w(t) = a(t) \\cos(2\\pi t / T) + b(t) \\sin(2\\pi t / T)

    with ``a`` and ``b`` independent stationary Ornstein-Uhlenbeck processes of standard
    deviation ``std`` and correlation time ``coherence_s`` (exact discretisation
    :math:`a_{k+1} = \\rho a_k + \\sqrt{1 - \\rho^2}\\, \\sigma\\, n_k`,
    :math:`\\rho = e^{-dt/\\tau_c}`), so ``w`` has standard deviation ``std`` and a spectral
    peak at ``1 / period_s`` of width about ``1 / (pi coherence_s)``.

    Parameters
    ----------
    period_s, coherence_s : float
        Centre period and correlation time in s, > 0.
    std : float
        1-sigma amplitude (channel units), >= 0.
    dt_s : float
        Step in s.
    rng : numpy.random.Generator
        Own generator (also draws the stationary initial amplitudes and phase).
    """

    def __init__(self, period_s: float, coherence_s: float, std: float, dt_s: float,
                 rng: np.random.Generator) -> None:
        if not period_s > 0.0:
            raise ValueError(f'period_s must be > 0, got {period_s!r}')
        if not coherence_s > 0.0:
            raise ValueError(f'coherence_s must be > 0, got {coherence_s!r}')
        _check_nonneg('std', std)
        self.std = float(std)
        self._rho = math.exp(-dt_s / coherence_s)
        self._q = math.sqrt(1.0 - self._rho ** 2) * self.std
        self._dphi = 2.0 * math.pi * dt_s / period_s
        self._n = NormalStream(rng)
        self._a = self.std * self._n.next()
        self._b = self.std * self._n.next()
        self._phi = 2.0 * math.pi * float(rng.random())

    def step(self) -> float:
        """Return one sample."""
        self._a = self._rho * self._a + self._q * self._n.next()
        self._b = self._rho * self._b + self._q * self._n.next()
        self._phi += self._dphi
        if self._phi > 2.0 * math.pi:
            self._phi -= 2.0 * math.pi
        return self._a * math.cos(self._phi) + self._b * math.sin(self._phi)


class SpeedSpikes:
    """Pressure spikes while the screw speed changes fast (THESIS.md section 6).

    .. math:: s_{k+1} = a s_k + (1 - a)\\, g \\max(0, |\\dot N| - r_0)\\, \\max(0, 1 + j n_k)

    with :math:`a = e^{-dt/\\tau}`: a sustained ramp faster than the threshold ``r_0`` gives a
    spike of about ``g (|dN/dt| - r_0)`` psi that dies out with ``tau`` once the speed settles.

    Parameters
    ----------
    gain_psi_per_rpm_s : float
        Spike height per rpm/s of speed rate above the threshold, >= 0.
    threshold_rpm_s : float
        Speed rate below which no spike forms, >= 0.
    time_constant_s : float
        Decay time constant in s, > 0.
    jitter : float
        Relative random spread of the spike height, >= 0.
    dt_s : float
        Step in s.
    rng : numpy.random.Generator
        Own generator.
    """

    def __init__(self, gain_psi_per_rpm_s: float, threshold_rpm_s: float,
                 time_constant_s: float, jitter: float, dt_s: float,
                 rng: np.random.Generator) -> None:
        _check_nonneg('gain_psi_per_rpm_s', gain_psi_per_rpm_s)
        _check_nonneg('threshold_rpm_s', threshold_rpm_s)
        _check_nonneg('jitter', jitter)
        if not time_constant_s > 0.0:
            raise ValueError(f'time_constant_s must be > 0, got {time_constant_s!r}')
        self.gain = float(gain_psi_per_rpm_s)
        self.threshold = float(threshold_rpm_s)
        self.jitter = float(jitter)
        self._a = math.exp(-dt_s / time_constant_s)
        self._n = NormalStream(rng)
        self.s = 0.0

    def step(self, speed_rate_rpm_s: float) -> float:
        """Advance one step given the speed rate dN/dt in rpm/s; return the spike in psi."""
        excess = abs(speed_rate_rpm_s) - self.threshold
        kick = 0.0
        if excess > 0.0 and self.gain:
            kick = self.gain * excess * max(0.0, 1.0 + self.jitter * self._n.next())
        self.s = self._a * self.s + (1.0 - self._a) * kick
        return self.s


def _check_nonneg(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
        raise ValueError(f'{name} must be finite and >= 0, got {value!r}')
