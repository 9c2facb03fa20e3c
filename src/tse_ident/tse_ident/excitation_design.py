"""Excitation design: RBS, maximum-length PRBS, steps and stairs (thesis sec. 4.5.3, 5.3).

A designed sequence is a list of values, each held for ``hold_s`` seconds. Helpers give the
sample-time rule ``tau_p/20 <= t_s <= tau_p/10`` and the upper band edge of eq. 4.9,
``omega_U = K omega_CF / omega_N`` with ``omega_CF = 1/tau_p`` (rad/s), ``omega_N = pi/t_s``
(rad/s) and ``K`` in [2, 3]. Band edges are fractions of the Nyquist frequency of the value
sequence (one value per hold period), as in MATLAB ``idinput``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    'ExcitationSequence',
    'PRBS_TAPS',
    'prbs',
    'rbs',
    'sample_time_bounds',
    'sample_time_ok',
    'stairs',
    'step_test',
    'steps',
    'upper_band_edge',
    'upper_band_range',
]

# Feedback taps (1-based register positions) of maximum-length Fibonacci LFSRs.
PRBS_TAPS: dict[int, tuple[int, ...]] = {
    2: (2, 1), 3: (3, 2), 4: (4, 3), 5: (5, 3), 6: (6, 5), 7: (7, 6), 8: (8, 6, 5, 4),
    9: (9, 5), 10: (10, 7), 11: (11, 9), 12: (12, 6, 4, 1), 13: (13, 4, 3, 1),
    14: (14, 5, 3, 1), 15: (15, 14), 16: (16, 15, 13, 4), 17: (17, 14), 18: (18, 11),
    19: (19, 6, 2, 1), 20: (20, 17),
}


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f'{name} must be a positive finite number, got {value!r}')
    return value


def sample_time_bounds(tau_p: float) -> tuple[float, float]:
    """Sample-time range ``(tau_p/20, tau_p/10)`` in seconds for a process time constant.

    Parameters
    ----------
    tau_p : float
        Dominant time constant of the process (s), e.g. from a step test.
    """
    tau_p = _positive('tau_p', tau_p)
    return tau_p / 20.0, tau_p / 10.0


def sample_time_ok(tau_p: float, ts: float) -> bool:
    """True if ``tau_p/20 <= ts <= tau_p/10`` (both in seconds)."""
    lo, hi = sample_time_bounds(tau_p)
    ts = _positive('ts', ts)
    return lo * (1 - 1e-12) <= ts <= hi * (1 + 1e-12)


def upper_band_edge(tau_p: float, ts: float, k: float = 2.5) -> float:
    """Upper band edge ``omega_U`` as a fraction of Nyquist (eq. 4.9).

    .. math:: \\omega_U = K \\frac{\\omega_{CF}}{\\omega_N} = K \\frac{1/\\tau_p}{\\pi / t_s}

    Parameters
    ----------
    tau_p : float
        Process time constant (s); the corner frequency is ``1/tau_p`` rad/s.
    ts : float
        Sample time (s); the Nyquist frequency is ``pi/ts`` rad/s.
    k : float
        Factor K in [2, 3].

    Raises
    ------
    ValueError
        If ``k`` is outside [2, 3] or the result is not below 1 (sample time too long).
    """
    tau_p = _positive('tau_p', tau_p)
    ts = _positive('ts', ts)
    if not 2.0 <= k <= 3.0:
        raise ValueError(f'k must be in [2, 3] (eq. 4.9), got {k!r}')
    wu = k * ts / (math.pi * tau_p)
    if wu >= 1.0:
        raise ValueError(f'omega_U = {wu:.3g} >= 1: ts={ts} s is too long for tau_p={tau_p} s')
    return wu


def upper_band_range(tau_p: float, ts: float) -> tuple[float, float]:
    """Range of eq. 4.9 over K in [2, 3]: ``(omega_U(K=2), omega_U(K=3))``."""
    return upper_band_edge(tau_p, ts, 2.0), upper_band_edge(tau_p, ts, 3.0)


@dataclass(frozen=True)
class ExcitationSequence:
    """Values to play, each held ``hold_s`` seconds, in physical units.

    Attributes
    ----------
    kind : str
        'rbs', 'prbs', 'steps', 'step_test' or 'stairs'.
    values : tuple of float
        Set-points in play order (e.g. rpm or kg/h).
    hold_s : float
        Hold time of each value (s).
    unit : str
        Unit of the values.
    channel : str
        Command this sequence is meant for (e.g. ``drive/screw_speed/command``).
    design : mapping
        Design parameters (band, levels, seed...) kept as metadata.
    """

    kind: str
    values: tuple[float, ...]
    hold_s: float
    unit: str = ''
    channel: str = ''
    design: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        vals = tuple(float(v) for v in self.values)
        if not vals:
            raise ValueError('values must not be empty')
        if not all(math.isfinite(v) for v in vals):
            raise ValueError('values must be finite')
        object.__setattr__(self, 'values', vals)
        _positive('hold_s', self.hold_s)
        object.__setattr__(self, 'hold_s', float(self.hold_s))
        object.__setattr__(self, 'design', dict(self.design))

    @property
    def n_values(self) -> int:
        return len(self.values)

    @property
    def duration_s(self) -> float:
        """Total play time (s)."""
        return self.n_values * self.hold_s

    def value_at(self, t: float) -> float:
        """Set-point at ``t`` seconds after the start (last value after the end)."""
        if not math.isfinite(t):
            raise ValueError(f't must be finite, got {t!r}')
        i = int(math.floor(max(t, 0.0) / self.hold_s + 1e-9))
        return self.values[min(i, self.n_values - 1)]

    def sample(self, ts: float) -> np.ndarray:
        """The sequence sampled every ``ts`` seconds over its duration (ZOH)."""
        ts = _positive('ts', ts)
        n = int(round(self.duration_s / ts))
        t = np.arange(n) * ts
        idx = np.minimum(np.floor(t / self.hold_s + 1e-9).astype(int), self.n_values - 1)
        return np.asarray(self.values)[idx]

    def check_bounds(self, lower: float, upper: float) -> None:
        """Raise ValueError if any value is outside ``[lower, upper]``."""
        v = np.asarray(self.values)
        bad = np.flatnonzero((v < lower) | (v > upper))
        if bad.size:
            raise ValueError(f'value {v[bad[0]]} at index {bad[0]} is outside [{lower}, {upper}]')

    def to_dict(self) -> dict[str, Any]:
        v = np.asarray(self.values)
        return {
            'schema': 'tse-excitation/1', 'kind': self.kind, 'unit': self.unit,
            'channel': self.channel, 'hold_s': self.hold_s, 'n_values': self.n_values,
            'duration_s': self.duration_s, 'mean': float(v.mean()), 'std': float(v.std()),
            'design': dict(self.design), 'values': list(self.values),
        }

    def to_json(self, indent: int | None = None) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> 'ExcitationSequence':
        if d.get('schema', 'tse-excitation/1') != 'tse-excitation/1':
            raise ValueError(f'unknown excitation schema {d.get("schema")!r}')
        try:
            return cls(kind=str(d['kind']), values=tuple(d['values']),
                       hold_s=float(d['hold_s']), unit=str(d.get('unit', '')),
                       channel=str(d.get('channel', '')), design=dict(d.get('design') or {}))
        except KeyError as exc:
            raise ValueError(f'excitation mapping lacks {exc.args[0]!r}') from None

    @classmethod
    def from_json(cls, text: str) -> 'ExcitationSequence':
        return cls.from_dict(json.loads(text))


def _levels(levels: Sequence[float]) -> tuple[float, float]:
    if len(levels) != 2:
        raise ValueError(f'levels must be (low, high), got {levels!r}')
    lo, hi = float(levels[0]), float(levels[1])
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f'levels must be finite with low < high, got {levels!r}')
    return lo, hi


def _band(band: Sequence[float]) -> tuple[float, float]:
    if len(band) != 2:
        raise ValueError(f'band must be (omega_L, omega_U), got {band!r}')
    wl, wu = float(band[0]), float(band[1])
    if not (0.0 <= wl < wu <= 1.0):
        raise ValueError(f'band must satisfy 0 <= omega_L < omega_U <= 1 (fractions of '
                         f'Nyquist), got {band!r}')
    return wl, wu


def rbs(n_values: int, band: Sequence[float], levels: Sequence[float], hold_s: float, *,
        rng: np.random.Generator, unit: str = '', channel: str = '') -> ExcitationSequence:
    """Random binary sequence with its power in a frequency band.

    Gaussian white noise is band-limited by an ideal filter (FFT bins outside the band set
    to zero) and its sign is mapped to the two levels, as MATLAB ``idinput(..., 'rbs')``.

    Parameters
    ----------
    n_values : int
        Number of values (e.g. 120 for the screw-speed RBS of sec. 4.5.3).
    band : (float, float)
        ``(omega_L, omega_U)`` as fractions of Nyquist, e.g. ``(0, 0.08)`` (eq. 4.9).
    levels : (float, float)
        Low and high value in physical units (e.g. 120 and 160 rpm).
    hold_s : float
        Hold time per value (s); 60 s in the thesis.
    rng : numpy.random.Generator
        Source of randomness (seeded by the caller).
    """
    if int(n_values) != n_values or n_values < 2:
        raise ValueError(f'n_values must be an integer >= 2, got {n_values!r}')
    n = int(n_values)
    wl, wu = _band(band)
    lo, hi = _levels(levels)
    f = np.fft.rfftfreq(n) * 2.0  # fraction of Nyquist
    mask = (f >= wl) & (f <= wu)
    if not np.any(mask[1:]) and wl > 0.0:
        raise ValueError(f'band {band!r} holds no frequency bin for n_values={n}')
    for _ in range(100):
        x = np.fft.irfft(np.fft.rfft(rng.standard_normal(n)) * mask, n)
        s = np.where(x >= 0.0, hi, lo)
        if np.ptp(s) > 0:
            break
    else:  # pragma: no cover - needs an absurdly narrow band
        raise ValueError(f'band {band!r} too narrow for {n} values: sequence is constant')
    return ExcitationSequence('rbs', tuple(s), hold_s, unit, channel,
                              {'band': [wl, wu], 'levels': [lo, hi], 'n_values': n})


def _lfsr(n_bits: int, state: int) -> np.ndarray:
    taps = PRBS_TAPS[n_bits]
    period = 2 ** n_bits - 1
    out = np.empty(period, dtype=np.int8)
    mask = (1 << n_bits) - 1
    for i in range(period):
        out[i] = state & 1
        fb = 0
        for t in taps:
            fb ^= (state >> (n_bits - t)) & 1
        state = ((state >> 1) | (fb << (n_bits - 1))) & mask
    return out


def prbs(n_bits: int, levels: Sequence[float], hold_s: float, *, clock_period: int = 1,
         n_periods: int = 1, rng: np.random.Generator | None = None, unit: str = '',
         channel: str = '') -> ExcitationSequence:
    """Maximum-length pseudo-random binary sequence (period ``2**n_bits - 1`` clocks).

    Parameters
    ----------
    n_bits : int
        Shift-register length, 2..20.
    levels : (float, float)
        Low and high value.
    hold_s : float
        Hold time per value (s).
    clock_period : int
        Values per register clock (each bit repeated); the power then lies mostly below
        ``1/clock_period`` of Nyquist.
    n_periods : int
        Number of full periods.
    rng : numpy.random.Generator, optional
        Picks the (non-zero) initial register state; ``None`` starts from all ones.
    """
    if n_bits not in PRBS_TAPS:
        raise ValueError(f'n_bits must be in {min(PRBS_TAPS)}..{max(PRBS_TAPS)}, got {n_bits!r}')
    if int(clock_period) != clock_period or clock_period < 1:
        raise ValueError(f'clock_period must be an integer >= 1, got {clock_period!r}')
    if int(n_periods) != n_periods or n_periods < 1:
        raise ValueError(f'n_periods must be an integer >= 1, got {n_periods!r}')
    lo, hi = _levels(levels)
    top = (1 << n_bits) - 1
    state = top if rng is None else int(rng.integers(1, top + 1))
    bits = _lfsr(n_bits, state)
    seq = np.tile(np.repeat(bits, int(clock_period)), int(n_periods))
    vals = np.where(seq == 1, hi, lo)
    return ExcitationSequence('prbs', tuple(vals), hold_s, unit, channel,
                              {'n_bits': n_bits, 'clock_period': int(clock_period),
                               'n_periods': int(n_periods), 'levels': [lo, hi],
                               'period_values': (2 ** n_bits - 1) * int(clock_period),
                               'initial_state': state})


def steps(values: Sequence[float], hold_s: float, *, unit: str = '',
          channel: str = '') -> ExcitationSequence:
    """An explicit list of set-points, each held ``hold_s`` seconds."""
    return ExcitationSequence('steps', tuple(values), hold_s, unit, channel,
                              {'values_given': len(values)})


def step_test(nominal: float, amplitude: float, hold_s: float, *, both_directions: bool = True,
              unit: str = '', channel: str = '') -> ExcitationSequence:
    """Step up from nominal and back (and, if ``both_directions``, down and back).

    E.g. ``step_test(6, 2, 600)`` gives 6, 8, 6, 4, 6 kg/h (the feed step test of ch. 5).
    """
    if not (math.isfinite(amplitude) and amplitude != 0.0):
        raise ValueError(f'amplitude must be finite and non-zero, got {amplitude!r}')
    vals = [nominal, nominal + amplitude, nominal]
    if both_directions:
        vals += [nominal - amplitude, nominal]
    return ExcitationSequence('step_test', tuple(vals), hold_s, unit, channel,
                              {'nominal': nominal, 'amplitude': amplitude,
                               'both_directions': both_directions})


def stairs(center: float, step: float, n_steps: int, hold_s: float, *, unit: str = '',
           channel: str = '') -> ExcitationSequence:
    """Stair test both ways: up ``n_steps`` steps, down to ``-n_steps``, back to center.

    ``stairs(6, 1, 2, hold)`` gives 6, 7, 8, 7, 6, 5, 4, 5, 6 kg/h (sec. 5.3's stair test in
    4-8 kg/h); ``stairs(140, 10, 2, hold)`` the screw-speed steps 120-160 rpm of sec. 4.6.
    """
    if not (math.isfinite(step) and step > 0.0):
        raise ValueError(f'step must be positive, got {step!r}')
    if int(n_steps) != n_steps or n_steps < 1:
        raise ValueError(f'n_steps must be an integer >= 1, got {n_steps!r}')
    n = int(n_steps)
    k = list(range(0, n + 1)) + list(range(n - 1, -n - 1, -1)) + list(range(-n + 1, 1))
    vals = tuple(center + i * step for i in k)
    return ExcitationSequence('stairs', vals, hold_s, unit, channel,
                              {'center': center, 'step': step, 'n_steps': n})
