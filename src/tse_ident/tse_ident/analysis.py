"""Model analysis through python-control (thesis sec. 5.6, 6.2).

Step response, poles and zeros (zeros outside the unit circle flagged: non-minimum phase,
inverse response), Bode and Nyquist data, DC gain, continuous <-> discrete conversion by
zero-order hold with dead times (eq. 6.5-6.8), and controllability rank (sec. 6.2).

``d2c`` is not in python-control 0.10: it is done here by the matrix logarithm of the
ZOH-augmented matrix ``[[Ad, Bd], [0, I]] = expm([[Ac, Bc], [0, 0]] ts)``, the exact inverse
of ``control.c2d(..., 'zoh')``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import control
import numpy as np
import scipy.linalg

from .errors import ConversionError
from .pem import PolyModel
from .polynomials import poly_roots, z_coefficients

__all__ = [
    'ContinuousModel',
    'FrequencyResult',
    'PoleZero',
    'StepResult',
    'bode',
    'block_state_space',
    'c2d',
    'controllability_rank',
    'd2c',
    'dc_gain',
    'noise_tf',
    'nyquist',
    'plant_tf',
    'pole_zero',
    'step_response',
]


def plant_tf(model: PolyModel) -> control.TransferFunction:
    """Discrete ``B / (A F)`` as a python-control transfer function (dt = ts)."""
    num, den = model.plant
    nz, dz = z_coefficients(num, den)
    return control.tf(nz, dz, model.ts)


def noise_tf(model: PolyModel) -> control.TransferFunction:
    """Discrete noise model ``C / (A D)``."""
    num, den = model.noise
    nz, dz = z_coefficients(num, den)
    return control.tf(nz, dz, model.ts)


def dc_gain(model: PolyModel) -> float:
    """Static gain ``B(1) / (A(1) F(1))`` (output units per input unit)."""
    return float(np.real(control.dcgain(plant_tf(model))))


@dataclass(frozen=True, eq=False)
class StepResult:
    """Unit-step response of the plant.

    Attributes
    ----------
    t : ndarray
        Time (s).
    y : ndarray
        Response to a step of ``amplitude`` input units.
    dc_gain : float
    inverse_response : bool
        The first clearly non-zero sample has the opposite sign to the final value.
    """

    t: np.ndarray
    y: np.ndarray
    dc_gain: float
    inverse_response: bool


def step_response(model: PolyModel, n_samples: int | None = None,
                  amplitude: float = 1.0) -> StepResult:
    """Step response through ``control.step_response`` over ``n_samples`` samples.

    By default long enough to settle: 5 times the slowest pole's time constant plus the
    delay (at least 50 samples).
    """
    sys = plant_tf(model)
    if n_samples is None:
        r = np.max(np.abs(control.poles(sys))) if control.poles(sys).size else 0.0
        tau = -1.0 / math.log(r) if 0.0 < r < 1.0 else 10.0
        n_samples = int(min(max(50, 5 * tau + model.nk + 5), 20000))
    t = np.arange(int(n_samples)) * model.ts
    resp = control.step_response(sys, T=t)
    y = np.asarray(resp.outputs, dtype=float).reshape(-1) * amplitude
    k = dc_gain(model) * amplitude
    tol = 1e-6 * max(abs(k), np.max(np.abs(y)), 1e-300)
    nz = np.flatnonzero(np.abs(y) > tol)
    inverse = bool(nz.size and math.isfinite(k) and k != 0.0 and np.sign(y[nz[0]]) != np.sign(k))
    return StepResult(t, y, k, inverse)


@dataclass(frozen=True, eq=False)
class PoleZero:
    """Poles and zeros in the z-plane (pure delays are not zeros).

    Attributes
    ----------
    poles, zeros : ndarray, complex
    zeros_outside : ndarray, complex
        Zeros with ``|z| > 1``: non-minimum phase (inverse response, thesis sec. 4.6.5).
    stable : bool
        All poles strictly inside the unit circle.
    """

    poles: np.ndarray
    zeros: np.ndarray
    zeros_outside: np.ndarray
    stable: bool

    @property
    def nonminimum_phase(self) -> bool:
        return self.zeros_outside.size > 0


def pole_zero(model: PolyModel) -> PoleZero:
    """Poles of ``A F`` and zeros of ``B`` of the plant."""
    num, den = model.plant
    p = poly_roots(den)
    z = poly_roots(num)
    out = z[np.abs(z) > 1.0]
    return PoleZero(p, z, out, bool(np.all(np.abs(p) < 1.0)))


@dataclass(frozen=True, eq=False)
class FrequencyResult:
    """Frequency response: ``omega`` (rad/s), magnitude, phase (deg), complex response."""

    omega: np.ndarray
    magnitude: np.ndarray
    phase_deg: np.ndarray
    response: np.ndarray


def _omega(model: PolyModel, omega) -> np.ndarray:
    if omega is None:
        top = math.log10(math.pi / model.ts)
        return np.logspace(top - 3.5, top, 300)
    w = np.asarray(omega, dtype=float)
    if w.ndim != 1 or np.any(w <= 0) or np.any(w > math.pi / model.ts * (1 + 1e-12)):
        raise ValueError(f'omega must be in (0, pi/ts] = (0, {math.pi / model.ts:.4g}] rad/s')
    return w


def bode(model: PolyModel, omega=None, *, noise: bool = False) -> FrequencyResult:
    """Bode data of the plant (or the noise model) up to the Nyquist frequency."""
    w = _omega(model, omega)
    sys = noise_tf(model) if noise else plant_tf(model)
    r = control.frequency_response(sys, w)
    resp = np.asarray(r.complex).reshape(-1)
    return FrequencyResult(w, np.abs(resp), np.degrees(np.unwrap(np.angle(resp))), resp)


def nyquist(model: PolyModel, omega=None) -> np.ndarray:
    """Complex plant response ``G(e^{i omega ts})`` for a Nyquist plot."""
    return bode(model, omega).response


@dataclass(frozen=True)
class ContinuousModel:
    """``num(s)/den(s) e^{-delay_s s}``: coefficients in descending powers of s, den monic."""

    num: tuple[float, ...]
    den: tuple[float, ...]
    delay_s: float

    @property
    def tf(self) -> control.TransferFunction:
        return control.tf(list(self.num), list(self.den))

    @property
    def dc_gain(self) -> float:
        return float(self.num[-1] / self.den[-1]) if self.den[-1] != 0 else math.inf


def _trim(c: np.ndarray, rel: float = 1e-10) -> np.ndarray:
    c = np.real_if_close(np.asarray(c)).astype(float)
    big = np.max(np.abs(c)) if c.size else 0.0
    nz = np.flatnonzero(np.abs(c) > rel * big)
    return c[nz[0]:] if nz.size else np.zeros(1)


def d2c(model: PolyModel) -> ContinuousModel:
    """Continuous plant whose ZOH sampling is ``model``'s ``B/(A F)`` (inverse of c2d).

    The one-sample delay of the ZOH is part of the discrete dynamics; the remaining
    ``nk - 1`` samples become the dead time ``delay_s = (nk - 1) ts`` (eq. 6.7-6.8).

    Raises
    ------
    ConversionError
        A pole on the negative real axis or at the origin (no real logarithm), or B longer
        than the denominator beyond the delay (an FIR part: poles at z = 0).
    """
    num, den = model.plant
    nk = model.nk
    shift = max(nk - 1, 0)
    core = num[shift:]
    den = np.trim_zeros(den, 'b')
    core = np.trim_zeros(core, 'b')
    if core.size > den.size:
        raise ConversionError(f'{model.label}: B has {core.size} coefficients after the delay '
                              f'but the denominator only {den.size}: poles at z = 0')
    if den.size == 1:
        raise ConversionError('a static gain has no continuous-time dynamics to recover')
    nz, dz = z_coefficients(core, den)
    sysd = control.ss(control.tf(nz, dz, model.ts))
    ad, bd, cd, dd = (np.asarray(m, dtype=float) for m in (sysd.A, sysd.B, sysd.C, sysd.D))
    eig = np.linalg.eigvals(ad)
    bad = eig[(np.abs(eig.imag) < 1e-12) & (eig.real <= 0.0)]
    if bad.size:
        raise ConversionError(f'{model.label}: pole {bad[0].real:.4g} on the non-positive real '
                              'axis has no continuous-time ZOH equivalent')
    n = ad.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = ad
    m[:n, n:] = bd
    m[n, n] = 1.0
    lg = scipy.linalg.logm(m) / model.ts
    if np.max(np.abs(np.imag(lg))) > 1e-8 * max(1.0, np.max(np.abs(lg))):
        raise ConversionError(f'{model.label}: matrix logarithm is not real')
    lg = np.real(lg)
    sysc = control.ss(lg[:n, :n], lg[:n, n:], cd, dd)
    tfc = control.tf(sysc)
    cnum = _trim(np.asarray(tfc.num[0][0], dtype=float))
    cden = _trim(np.asarray(tfc.den[0][0], dtype=float))
    lead = cden[0]
    return ContinuousModel(tuple((cnum / lead).tolist()), tuple((cden / lead).tolist()),
                           shift * model.ts)


def c2d(num: Sequence[float], den: Sequence[float], ts: float, delay_s: float = 0.0
        ) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation of ``num(s)/den(s) e^{-delay_s s}`` (``control.c2d``).

    Returns
    -------
    B, F : ndarray
        Coefficients in powers of q^-1 (MATLAB ``B`` with its leading zeros, monic ``F``).

    Raises
    ------
    ConversionError
        ``delay_s`` is not a whole number of samples, or the system is improper.
    """
    if not (math.isfinite(ts) and ts > 0.0):
        raise ValueError(f'ts must be positive, got {ts!r}')
    if not (math.isfinite(delay_s) and delay_s >= 0.0):
        raise ValueError(f'delay_s must be >= 0, got {delay_s!r}')
    d = delay_s / ts
    nd = int(round(d))
    if abs(d - nd) > 1e-6:
        raise ConversionError(f'delay {delay_s} s is not a multiple of ts = {ts} s')
    num = _trim(np.asarray(num, dtype=float))
    den = _trim(np.asarray(den, dtype=float))
    if num.size > den.size:
        raise ConversionError('improper transfer function: numerator degree > denominator')
    sysd = control.c2d(control.tf(num, den), ts, method='zoh')
    nz = np.asarray(sysd.num[0][0], dtype=float)
    dz = np.asarray(sysd.den[0][0], dtype=float)
    nz = nz / dz[0]
    dz = dz / dz[0]
    nz = np.trim_zeros(nz, 'f') if np.any(nz) else np.zeros(1)
    rel = dz.size - nz.size
    B = np.concatenate([np.zeros(rel + nd), nz])
    return B, dz


def block_state_space(channels: Sequence[tuple[int, int, control.LTI]], n_outputs: int,
                      n_inputs: int) -> control.StateSpace:
    """MIMO state space with one block per SISO channel ``(output, input, system)``.

    Mirrors the construction of eq. 6.10 (channels stacked, dead times left out: they are
    carried as input delays). All channels must share one sample time.
    """
    if not channels:
        raise ValueError('channels must not be empty')
    blocks = [control.ss(sys) for _, _, sys in channels]
    dts = {b.dt for b in blocks}
    if len(dts) != 1:
        raise ValueError(f'channels have different sample times {dts}')
    n = sum(b.nstates for b in blocks)
    A = np.zeros((n, n))
    B = np.zeros((n, n_inputs))
    C = np.zeros((n_outputs, n))
    D = np.zeros((n_outputs, n_inputs))
    i = 0
    for (out, inp, _), b in zip(channels, blocks):
        if not (0 <= out < n_outputs and 0 <= inp < n_inputs):
            raise ValueError(f'channel ({out}, {inp}) outside {n_outputs}x{n_inputs}')
        k = b.nstates
        A[i:i + k, i:i + k] = b.A
        B[i:i + k, inp] = np.asarray(b.B).reshape(-1)
        C[out, i:i + k] = np.asarray(b.C).reshape(-1)
        D[out, inp] += float(np.asarray(b.D).reshape(-1)[0])
        i += k
    return control.ss(A, B, C, D, dts.pop())


def controllability_rank(system, tol: float | None = None) -> int:
    """Rank of the controllability matrix ``[B, AB, ..., A^(n-1) B]`` (``control.ctrb``).

    ``system`` is a :class:`PolyModel`, a python-control system or an ``(A, B)`` pair.
    """
    if isinstance(system, PolyModel):
        system = control.ss(plant_tf(system))
    if isinstance(system, tuple):
        a, b = system
    else:
        s = control.ss(system)
        a, b = s.A, s.B
    w = control.ctrb(np.asarray(a, float), np.asarray(b, float))
    sv = np.linalg.svd(w, compute_uv=False)
    if tol is None:
        tol = max(w.shape) * np.finfo(float).eps * (sv[0] if sv.size else 0.0)
    return int(np.sum(sv > tol))
