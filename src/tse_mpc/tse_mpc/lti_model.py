"""Discrete state-space realisation of a :class:`~tse_mpc.model_file.ModelSpec`.

Every channel is discretised with a zero-order hold (``control.c2d``) at the controller sample
time; its dead time is carried *exactly* as delay states: one shift register per input whose
taps feed the channels (the thesis's 24 s and 56 s dead times on the feed rate share one
56-stage register). The delay-free part is the thesis's eq. 6.10 (6 states for ``thesis_ch6``;
the printed matrices omit the delays and have a typo in the last row of A).

Minimality (controllability and observability) is checked with the Hautus (PBH) test at the
eigenvalues of the small per-channel blocks and at ``z = 0`` (delay states). A Kalman rank
test on ``[B, AB, ..., A^(n-1) B]`` is numerically meaningless for ~60 states with a
56-stage nilpotent shift (``control.ctrb`` would report rank deficiency for a minimal system),
which is why the PBH test is written here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Sequence

import control as ct
import numpy as np
import scipy.linalg as sla

from .model_file import ChannelSpec, ModelFileError, ModelSpec, check_model_size

__all__ = ['RealisationError', 'DiscreteModel', 'discretise', 'check_minimal',
           'minimal_realisation', 'd2c_zoh', 'hautus_defects']

_TS_TOL = 1e-9


class RealisationError(ValueError):
    """A model cannot be realised as a minimal, strictly proper discrete system."""


@dataclass(frozen=True)
class DiscreteModel:
    """``x(k+1) = A x(k) + B u(k)``, ``y(k) = C x(k)`` in deviation (model) units.

    Attributes
    ----------
    A, B, C : ndarray
        Shapes (n, n), (n, nu), (ny, n). No direct feed-through.
    ts : float
        Sample time, s.
    input_names, output_names, state_labels : tuple of str
    n_core : int
        Number of delay-free channel states (the first ``n_core`` states, eq. 6.10).
    channel_delays : dict
        Channel label -> pure delay in samples (beyond the one-sample ZOH delay); fractional
        delays give the integer part.
    spec : ModelSpec or None
        The model file it came from.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    ts: float
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    state_labels: tuple[str, ...]
    n_core: int
    channel_delays: dict[str, int] = field(default_factory=dict)
    spec: ModelSpec | None = None

    def __post_init__(self) -> None:
        n = self.A.shape[0]
        if self.A.shape != (n, n) or self.B.shape[0] != n or self.C.shape[1] != n:
            raise ValueError(f'A, B, C: inconsistent shapes {self.A.shape}, {self.B.shape}, '
                             f'{self.C.shape}')
        if self.B.shape[1] != len(self.input_names) or \
                self.C.shape[0] != len(self.output_names):
            raise ValueError('input_names/output_names: do not match B/C')
        if len(self.state_labels) != n:
            raise ValueError('state_labels: one label per state needed')
        for name in ('A', 'B', 'C'):
            getattr(self, name).setflags(write=False)

    @property
    def n_states(self) -> int:
        """Number of states."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """Number of inputs."""
        return self.B.shape[1]

    @property
    def n_outputs(self) -> int:
        """Number of outputs."""
        return self.C.shape[0]

    def dc_gain(self) -> np.ndarray:
        """Steady-state gain ``C (I - A)^-1 B``, shape (ny, nu), model units."""
        return self.C @ np.linalg.solve(np.eye(self.n_states) - self.A, self.B)

    def steady_state(self, u: np.ndarray) -> np.ndarray:
        """State at rest under the constant input ``u`` (model units), shape (n,)."""
        return np.linalg.solve(np.eye(self.n_states) - self.A, self.B @ np.asarray(u, float))

    def simulate(self, u: np.ndarray, x0: np.ndarray | None = None) -> np.ndarray:
        """Output sequence for inputs ``u`` of shape (N, nu); returns (N, ny).

        ``y[k] = C x[k]`` with ``x[0] = x0`` (zero by default), so ``y[0]`` does not depend
        on ``u[0]``.
        """
        u = np.atleast_2d(np.asarray(u, dtype=float))
        if u.shape[1] != self.n_inputs:
            raise ValueError(f'u: expected shape (N, {self.n_inputs}), got {u.shape}')
        x = np.zeros(self.n_states) if x0 is None else np.asarray(x0, float).copy()
        y = np.empty((u.shape[0], self.n_outputs))
        for k in range(u.shape[0]):
            y[k] = self.C @ x
            x = self.A @ x + self.B @ u[k]
        return y

    def impulse(self, input_index: int, n_samples: int) -> np.ndarray:
        """Response to a unit pulse ``u_j(0) = 1``; shape (n_samples, ny)."""
        u = np.zeros((n_samples, self.n_inputs))
        u[0, input_index] = 1.0
        return self.simulate(u)


@dataclass
class _Block:
    """One discretised channel: core dynamics fed by taps of its input's delay register."""

    label: str
    out: int
    inp: int
    A: np.ndarray
    taps: list[tuple[int, np.ndarray]]   # (m, b): x+ += b * u(k - m)
    C: np.ndarray
    dtap: tuple[int, float] | None       # (m, d): y += d * u(k - m)


def d2c_zoh(Ad: np.ndarray, Bd: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Continuous ``(Ac, Bc)`` whose ZOH discretisation at ``ts`` is ``(Ad, Bd)``.

    python-control 0.10 has no ``d2c``; this is the exact inverse of ZOH through the matrix
    logarithm of ``[[Ad, Bd], [0, I]]``.

    Raises
    ------
    RealisationError
        ``Ad`` has an eigenvalue at zero or on the negative real axis (no real continuous
        equivalent).
    """
    n, m = Bd.shape
    eig = np.linalg.eigvals(Ad)
    bad = eig[(np.abs(eig) < 1e-9) | ((np.abs(eig.imag) < 1e-12) & (eig.real < 0))]
    if bad.size:
        raise RealisationError(f'poles {np.round(bad, 6).tolist()} have no continuous-time '
                               'equivalent: cannot resample this channel')
    big = np.block([[Ad, Bd], [np.zeros((m, n)), np.eye(m)]])
    log = sla.logm(big) / ts
    if np.max(np.abs(np.imag(log))) > 1e-8 * max(1.0, np.max(np.abs(log))):
        raise RealisationError('matrix logarithm is complex: cannot resample this channel')
    log = np.real(log)
    return log[:n, :n], log[:n, n:]


def _integrals(Ac: np.ndarray, Bc: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
    """``(expm(Ac t), int_0^t expm(Ac s) ds Bc)`` via one augmented matrix exponential."""
    n, m = Bc.shape
    big = sla.expm(np.block([[Ac, Bc], [np.zeros((m, n + m))]]) * t)
    return big[:n, :n], big[:n, n:]


def _continuous_block(label: str, out: int, inp: int, Ac, Bc, Cc, Dc, delay_s: float,
                      ts: float) -> _Block:
    """ZOH discretisation of ``(Ac, Bc, Cc, Dc) exp(-delay_s s)`` at ``ts`` (exact)."""
    ratio = delay_s / ts
    d = int(math.floor(ratio + _TS_TOL))
    theta = delay_s - d * ts
    if theta <= _TS_TOL * ts:
        sysd = ct.c2d(ct.ss(Ac, Bc, Cc, Dc), ts, method='zoh')
        dtap = (d, float(sysd.D[0, 0])) if sysd.D[0, 0] != 0.0 else None
        return _Block(label, out, inp, np.asarray(sysd.A), [(d, np.asarray(sysd.B)[:, 0])],
                      np.asarray(sysd.C)[0], dtap)
    # Fractional dead time d*ts + theta (Astrom & Wittenmark, sampling with time delay):
    # x(k+1) = Phi x(k) + G0 u(k-d) + G1 u(k-d-1); python-control's c2d has no such option.
    phi, _ = _integrals(Ac, Bc, ts)
    _, g0 = _integrals(Ac, Bc, ts - theta)
    e_rest, g_theta = _integrals(Ac, Bc, theta)
    g1 = sla.expm(Ac * (ts - theta)) @ g_theta
    dc = float(np.asarray(Dc).reshape(-1)[0])
    dtap = (d + 1, dc) if dc != 0.0 else None
    return _Block(label, out, inp, phi, [(d, g0[:, 0]), (d + 1, g1[:, 0])],
                  np.asarray(Cc).reshape(-1), dtap)


def _q_to_z(num: Sequence[float], den: Sequence[float]) -> tuple[list[float], list[float]]:
    """Polynomials in ``q^-1`` (ascending delay) -> equal-length polynomials in ``z``."""
    n = max(len(num), len(den))
    return list(num) + [0.0] * (n - len(num)), list(den) + [0.0] * (n - len(den))


def _channel_block(ch: ChannelSpec, out: int, inp: int, ts: float) -> _Block:
    if ch.form == 'continuous':
        tf = ct.tf(list(ch.num), list(ch.den)).minreal(tol=1e-12)
        sys = ct.ss(tf)
        return _continuous_block(ch.label, out, inp, sys.A, sys.B, sys.C, sys.D,
                                 ch.delay_s, ts)
    # discrete: strip leading zeros of num down to the one ZOH delay; the rest is dead time
    num = list(ch.num)
    lz = next(i for i, c in enumerate(num) if c != 0.0)
    core_num = num[lz - 1:] if lz >= 1 else num
    extra = max(lz - 1, 0)
    delay_s = extra * ch.ts + ch.delay_s
    num_z, den_z = _q_to_z(core_num, ch.den)
    tf = ct.tf(num_z, den_z, ch.ts).minreal(tol=1e-12)
    sysd = ct.ss(tf)
    samples = delay_s / ts
    same_ts = abs(ch.ts - ts) <= _TS_TOL * ts
    if same_ts and abs(samples - round(samples)) <= _TS_TOL:
        d = int(round(samples))
        dd = float(sysd.D[0, 0])
        return _Block(ch.label, out, inp, np.asarray(sysd.A), [(d, np.asarray(sysd.B)[:, 0])],
                      np.asarray(sysd.C)[0], (d, dd) if dd != 0.0 else None)
    try:
        Ac, Bc = d2c_zoh(np.asarray(sysd.A), np.asarray(sysd.B), ch.ts)
    except RealisationError as exc:
        raise RealisationError(f'channel {ch.label}: {exc} (from ts {ch.ts} s to {ts} s)') \
            from None
    return _continuous_block(ch.label, out, inp, Ac, Bc, sysd.C, sysd.D, delay_s, ts)


def discretise(spec: ModelSpec, ts: float | None = None, *, minimal: str = 'check',
               tol: float = 1e-9) -> DiscreteModel:
    """Discrete state-space model of ``spec`` with dead times as delay states.

    Parameters
    ----------
    spec : ModelSpec
    ts : float, optional
        Sample time, s (default ``spec.ts``; thesis 1 s).
    minimal : {'check', 'reduce', 'none'}
        ``'check'`` (default): raise :class:`RealisationError` when the realisation is not
        controllable or not observable; ``'reduce'``: remove uncontrollable/unobservable
        parts (e.g. channels of one output sharing a denominator, as MISO ARX fits do) with
        an orthogonal Kalman decomposition; state labels then become ``x[i]``;
        ``'none'``: no test.
    tol : float
        Relative rank tolerance of the tests.

    Returns
    -------
    DiscreteModel

    Raises
    ------
    RealisationError
        A model too large at ``ts`` (:func:`~tse_mpc.model_file.check_model_size`: the limits
        are in samples of ``ts``), direct feed-through with no dead time, a channel that
        cannot be resampled, or (with ``minimal='check'``) a non-minimal realisation; the
        message names the modes and channels.
    """
    if minimal not in ('check', 'reduce', 'none'):
        raise ValueError(f"minimal: expected 'check', 'reduce' or 'none', got {minimal!r}")
    ts = spec.ts if ts is None else float(ts)
    if not (math.isfinite(ts) and ts > 0.0):
        raise ValueError(f'ts: must be a positive number, got {ts}')
    try:
        check_model_size(spec, ts)
    except ModelFileError as exc:
        raise RealisationError(f'model {spec.name}: {exc}') from None
    outs, ins = spec.output_names, spec.input_names
    blocks = [_channel_block(ch, outs.index(ch.output), ins.index(ch.input), ts)
              for ch in spec.channels]
    for b in blocks:
        if b.dtap is not None and b.dtap[0] == 0:
            raise RealisationError(f'channel {b.label}: direct feed-through with no dead time; '
                                   'the MPC needs a strictly proper model')
    n_core = sum(b.A.shape[0] for b in blocks)
    chain_len = [0] * len(ins)
    for b in blocks:
        used = [m for m, _ in b.taps] + ([b.dtap[0]] if b.dtap else [])
        chain_len[b.inp] = max(chain_len[b.inp], max(used))
    n = n_core + sum(chain_len)
    A = np.zeros((n, n))
    B = np.zeros((n, len(ins)))
    C = np.zeros((len(outs), n))
    labels: list[str] = []
    chain_start = []
    pos = n_core
    for j, length in enumerate(chain_len):
        chain_start.append(pos)
        for m in range(1, length + 1):
            row = pos + m - 1
            if m == 1:
                B[row, j] = 1.0
            else:
                A[row, row - 1] = 1.0
        pos += length

    def tap_into(rows, j, m, vec, target):
        if m == 0:
            target[rows, j] += vec
        else:
            A[rows, chain_start[j] + m - 1] += vec

    start = 0
    delays = {}
    for b in blocks:
        nc = b.A.shape[0]
        rows = slice(start, start + nc)
        A[rows, rows] = b.A
        for m, vec in b.taps:
            tap_into(rows, b.inp, m, vec, B)
        C[b.out, rows] += b.C
        if b.dtap is not None:
            C[b.out, chain_start[b.inp] + b.dtap[0] - 1] += b.dtap[1]
        labels.extend(f'g[{b.label}][{i}]' for i in range(nc))
        delays[b.label] = min(m for m, _ in b.taps)
        start += nc
    for j, length in enumerate(chain_len):
        labels.extend(f'u[{ins[j]}](k-{m})' for m in range(1, length + 1))
    model = DiscreteModel(A, B, C, ts, ins, outs, tuple(labels), n_core, delays, spec)
    if minimal == 'none':
        return model
    eig_lists = [np.linalg.eigvals(b.A) for b in blocks]
    defects = _block_defects(blocks, eig_lists, len(ins), len(outs), tol)
    if sum(chain_len) or any(np.any(np.abs(e) < 1e-12) for e in eig_lists):
        at_zero = hautus_defects(A, B, C, np.zeros(1), tol)
        for kind in defects:
            defects[kind].extend(at_zero[kind])
    if not any(defects.values()):
        return model
    if minimal == 'check':
        raise RealisationError(_defect_message(spec.name, defects, blocks))
    Am, Bm, Cm = minimal_realisation(A, B, C, tol)
    return DiscreteModel(Am, Bm, Cm, ts, ins, outs,
                         tuple(f'x[{i}]' for i in range(Am.shape[0])), 0, delays, spec)


def _block_defects(blocks: list[_Block], eig_lists: list[np.ndarray], n_inputs: int,
                   n_outputs: int, tol: float) -> dict[str, list[complex]]:
    """PBH test at every non-zero pole of the channel blocks, delay registers folded in.

    On the assembled matrices a fast pole of a channel whose tap sits early in a long shared
    register (P_m/F at 24 s when T_m/F needs 56 stages) looks uncontrollable: the left
    eigenvector grows like z^-m along the register. For z != 0 the test reduces exactly to
    the blocks that have the pole z: their left and right eigenvectors vanish on every other
    block, the right ones vanish on the registers, and the input reaches them through
    b_j(z) = sum_m z^-m b_jm, which is scaled here by z^L (L the longest tap among them) so
    that no power of a small z is formed. z = 0 is tested on the full matrices.
    ``eig_lists`` holds each block's eigenvalues.
    """
    out: dict[str, list[complex]] = {'uncontrollable': [], 'unobservable': []}
    for z in _distinct(np.concatenate(eig_lists), 1e-7):
        if abs(z) < 1e-12:
            continue
        members = [b for b, e in zip(blocks, eig_lists)
                   if np.any(np.abs(e - z) <= 1e-7 * max(1.0, abs(z)))]
        n = sum(b.A.shape[0] for b in members)
        longest: dict[int, int] = {}
        for b in members:
            longest[b.inp] = max([longest.get(b.inp, 0)] + [m for m, _ in b.taps])
        A_z = np.zeros((n, n), dtype=complex)
        B_z = np.zeros((n, n_inputs), dtype=complex)
        C_z = np.zeros((n_outputs, n))
        row = 0
        for b in members:
            rows = slice(row, row + b.A.shape[0])
            A_z[rows, rows] = b.A
            for m, vec in b.taps:
                B_z[rows, b.inp] += z ** (longest[b.inp] - m) * vec
            C_z[b.out, rows] += b.C
            row += b.A.shape[0]
        _pbh_at(A_z, *_normalised(B_z, C_z), z, tol, out)
    return out


def _distinct(values: np.ndarray, tol: float) -> list[complex]:
    out: list[complex] = []
    for v in values:
        if np.iscomplexobj(v) and v.imag < 0:
            continue  # the conjugate is tested and gives the same rank
        if all(abs(v - w) > tol * max(1.0, abs(v)) for w in out):
            out.append(complex(v))
    return out


def _rank_deficient(mat: np.ndarray, n: int, tol: float) -> bool:
    s = np.linalg.svd(mat, compute_uv=False)
    return s.size < n or s[n - 1] <= tol * max(1.0, s[0])


def _normalised(B: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """B's columns and C's rows at unit norm, so that tiny gains (deg C per unit N^1.8) do
    not fake a rank loss."""
    return (B / np.maximum(np.linalg.norm(B, axis=0), 1e-300),
            C / np.maximum(np.linalg.norm(C, axis=1, keepdims=True), 1e-300))


def _pbh_at(A: np.ndarray, bn: np.ndarray, cn: np.ndarray, z: complex, tol: float,
            out: dict[str, list[complex]]) -> None:
    """Append ``z`` to ``out`` where ``[A - zI, bn]`` or ``[A - zI; cn]`` loses rank."""
    n = A.shape[0]
    shifted = A - z * np.eye(n)
    if _rank_deficient(np.hstack([shifted, bn]), n, tol):
        out['uncontrollable'].append(z)
    if _rank_deficient(np.vstack([shifted, cn]), n, tol):
        out['unobservable'].append(z)


def hautus_defects(A: np.ndarray, B: np.ndarray, C: np.ndarray, eigenvalues: np.ndarray,
                   tol: float = 1e-9) -> dict[str, list[complex]]:
    """PBH test: eigenvalues at which ``[A - zI, B]`` or ``[A - zI; C]`` loses rank.

    ``eigenvalues`` must contain every eigenvalue of ``A`` (known here from the small channel
    blocks, so no ill-conditioned eigenvalue problem of the shift register is solved). B's
    columns and C's rows are normalised first (:func:`_normalised`).

    Returns
    -------
    dict
        ``{'uncontrollable': [...], 'unobservable': [...]}``.
    """
    bn, cn = _normalised(B, C)
    out: dict[str, list[complex]] = {'uncontrollable': [], 'unobservable': []}
    for z in _distinct(np.asarray(eigenvalues), 1e-7):
        _pbh_at(A, bn, cn, z, tol, out)
    return out


def _defect_message(name: str, defects: dict[str, list[complex]], blocks: list[_Block]) -> str:
    parts = []
    for kind, zs in defects.items():
        for z in zs:
            owners = [b.label for b in blocks
                      if np.any(np.abs(np.linalg.eigvals(b.A) - z) < 1e-6 * max(1, abs(z)))]
            where = f' (poles of channels {owners})' if owners else ''
            value = z.real if abs(z.imag) < 1e-12 else z
            parts.append(f'mode z={value:.6g} {kind}{where}')
    return (f'model {name!r}: realisation is not minimal: ' + '; '.join(parts) +
            '. Channels of one output (unobservable) or one input (uncontrollable) share '
            "poles; give them distinct denominators or discretise with minimal='reduce'.")


def _grow_basis(A: np.ndarray, start: np.ndarray, tol: float) -> np.ndarray:
    """Orthonormal basis of the smallest A-invariant subspace containing span(start)."""
    n = A.shape[0]
    scale = max(np.linalg.norm(A, 2), np.linalg.norm(start, 2), 1.0)
    u, s, _ = np.linalg.svd(start, full_matrices=False)
    basis = u[:, s > tol * scale]
    new = basis
    while new.shape[1] and basis.shape[1] < n:
        w = A @ new
        for _ in range(2):  # re-orthogonalise twice for stability
            w = w - basis @ (basis.T @ w)
        u, s, _ = np.linalg.svd(w, full_matrices=False)
        new = u[:, s > tol * scale]
        basis = np.hstack([basis, new])
    return basis


def minimal_realisation(A: np.ndarray, B: np.ndarray, C: np.ndarray, tol: float = 1e-9
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Controllable and observable part of ``(A, B, C)`` by orthogonal projections.

    python-control's ``minreal`` for state space needs slycot (not installed); this is the
    Kalman decomposition with an orthonormal Krylov basis, re-orthogonalised at each step.
    """
    bn = B / np.maximum(np.linalg.norm(B, axis=0), 1e-300)
    v = _grow_basis(A, bn, tol)
    Ac, Bc, Cc = v.T @ A @ v, v.T @ B, C @ v
    cn = Cc / np.maximum(np.linalg.norm(Cc, axis=1, keepdims=True), 1e-300)
    w = _grow_basis(Ac.T, cn.T, tol)
    return w.T @ Ac @ w, w.T @ Bc, Cc @ w


def check_minimal(model: DiscreteModel, tol: float = 1e-9) -> None:
    """Raise :class:`RealisationError` unless ``model`` is controllable and observable.

    Uses the PBH test at the eigenvalues of ``model.A`` (computed through a Schur form; fine
    for a model handed in from elsewhere, while :func:`discretise` uses the known blocks).
    """
    # a shift register's eigenvalue 0 spreads numerically on a circle; test z = 0 exactly too
    eig = np.concatenate([sla.schur(model.A, output='complex')[0].diagonal(), [0.0]])
    defects = hautus_defects(model.A, model.B, model.C, eig, tol)
    if any(defects.values()):
        parts = [f'{k}: {[complex(np.round(z, 6)) for z in v]}' for k, v in defects.items() if v]
        raise RealisationError(f'model realisation is not minimal ({"; ".join(parts)})')
