"""Input bounds and rate limits in engineering units, mapped into model (transformed) units.

Bounds are stated where an operator thinks (N in rpm, F in kg/h, thesis ch. 6: N 110-170 rpm,
|dN| <= 5 rpm/s, F 2-10 kg/h, |dF| <= 0.1 kg/h per 1 s sample) and converted through each
input's monotonic transform (``u1 = N^1.8``):

* amplitude bounds map exactly: ``f(N_min) <= f(N) <= f(N_max)``;
* the *first* move's rate limit maps exactly too, because the previous command is known:
  ``f(max(N_min, N_prev - d)) <= f(N) <= f(min(N_max, N_prev + d))``;
* later moves of the horizon (M > 1) start from unknown speeds; for them the interval of
  admissible ``du`` is intersected over every speed reachable by then (conservative: the true
  ``|dN|`` never exceeds the limit);
* :meth:`InputLimits.clamp` is the last line of defence in engineering units; a previous
  command outside the bounds (tightened live) returns towards them at the rate limit.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np

from .model_file import ModelSpec

__all__ = ['InputLimits']


def _tuple(name: str, values) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in values)
    except TypeError:
        raise ValueError(f'{name}: expected a sequence of numbers, got {values!r}') from None
    if not out or not all(math.isfinite(v) for v in out):
        raise ValueError(f'{name}: expected finite numbers, got {values!r}')
    return out


@dataclass(frozen=True)
class InputLimits:
    """Hard input limits, engineering units, one entry per model input.

    Parameters
    ----------
    minimum, maximum : tuple of float
        Amplitude bounds (rpm, kg/h).
    max_rate : tuple of float
        Rate limits in engineering units per second (rpm/s, kg/h/s); the per-sample limit is
        ``max_rate * ts``.
    """

    minimum: tuple[float, ...] = (110.0, 2.0)
    maximum: tuple[float, ...] = (170.0, 10.0)
    max_rate: tuple[float, ...] = (5.0, 0.1)

    def __post_init__(self) -> None:
        lo = _tuple('minimum', self.minimum)
        hi = _tuple('maximum', self.maximum)
        rate = _tuple('max_rate', self.max_rate)
        if not len(lo) == len(hi) == len(rate):
            raise ValueError('minimum, maximum, max_rate: must have the same length, got '
                             f'{len(lo)}, {len(hi)}, {len(rate)}')
        for i, (a, b, r) in enumerate(zip(lo, hi, rate)):
            if not a < b:
                raise ValueError(f'minimum/maximum: input {i}: need minimum < maximum, got '
                                 f'{a} >= {b}')
            if not r > 0.0:
                raise ValueError(f'max_rate: input {i}: must be > 0, got {r}')
        object.__setattr__(self, 'minimum', lo)
        object.__setattr__(self, 'maximum', hi)
        object.__setattr__(self, 'max_rate', rate)

    @property
    def n(self) -> int:
        """Number of inputs."""
        return len(self.minimum)

    def validate_for(self, spec: ModelSpec, ts: float) -> None:
        """Check the limits against the model's inputs and transforms.

        Raises
        ------
        ValueError
            Wrong length, or a power-transformed input whose range minus one rate step
            leaves the transform's domain (x > 0).
        """
        if self.n != spec.n_inputs:
            raise ValueError(f'input limits: {self.n} entries for {spec.n_inputs} model '
                             f'inputs {list(spec.input_names)}')
        for i, inp in enumerate(spec.inputs):
            if inp.transform.kind == 'power' and \
                    self.minimum[i] - self.max_rate[i] * ts <= 0.0:
                raise ValueError(f'minimum: input {inp.name!r}: minimum - max_rate*ts must be '
                                 '> 0 for a power transform')

    @staticmethod
    def move_interval(ts: float, now_s: float, last_s: float | None) -> float:
        """Time the next command's rate step is worth (s): the sample time ``ts``, or less
        when the last command went out less than ``ts`` ago (``last_s``, same clock as
        ``now_s``): a starved node whose timer fires twice in a row on sim time moves by the
        time that passed, so the actuator never receives two full rate steps at once. No
        last command, or a clock that went back: ``ts``."""
        if last_s is None or not now_s >= last_s:
            return ts
        return min(ts, now_s - last_s)

    def step_limit(self, ts: float) -> np.ndarray:
        """Largest move per sample, engineering units, shape (nu,)."""
        return np.asarray(self.max_rate) * ts

    def contains(self, phys: np.ndarray) -> np.ndarray:
        """Element-wise ``minimum <= phys <= maximum`` (False for NaN)."""
        phys = np.asarray(phys, dtype=float)
        return (phys >= np.asarray(self.minimum)) & (phys <= np.asarray(self.maximum))

    def first_move_interval(self, prev: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
        """Admissible engineering interval for the next command given the previous one.

        The bounds clipped to one rate step around ``prev``: inside the bounds that is
        ``[max(min, prev - d), min(max, prev + d)]``; a ``prev`` outside them (the bounds were
        tightened live) gives the one value that returns towards them at the full rate.
        """
        prev = np.asarray(prev, dtype=float)
        d = self.step_limit(ts)
        lo = np.clip(np.asarray(self.minimum), prev - d, prev + d)
        hi = np.clip(np.asarray(self.maximum), prev - d, prev + d)
        return lo, hi

    def clamp(self, prev: np.ndarray, command: np.ndarray, ts: float) -> np.ndarray:
        """Clip ``command`` into the bounds and within one rate step of ``prev``.

        A ``prev`` outside the bounds moves back towards them by one full rate step. A NaN
        command is replaced by ``prev`` (then clipped the same way).
        """
        prev = np.asarray(prev, dtype=float)
        command = np.where(np.isfinite(command), command, prev)
        lo, hi = self.first_move_interval(prev, ts)
        return np.minimum(np.maximum(command, lo), hi)

    def model_amplitude(self, spec: ModelSpec) -> tuple[np.ndarray, np.ndarray]:
        """Amplitude bounds in model units ``u = f(phys) - f(nominal)``."""
        a = spec.inputs_to_model(np.asarray(self.minimum))
        b = spec.inputs_to_model(np.asarray(self.maximum))
        return np.minimum(a, b), np.maximum(a, b)

    def model_first_move(self, spec: ModelSpec, prev: np.ndarray, ts: float
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Exact model-unit interval of the next absolute input ``u(k)``."""
        lo, hi = self.first_move_interval(prev, ts)
        a, b = spec.inputs_to_model(lo), spec.inputs_to_model(hi)
        return np.minimum(a, b), np.maximum(a, b)

    def model_later_rate(self, spec: ModelSpec, prev: np.ndarray, ts: float, moves: int,
                         n_grid: int = 9) -> tuple[np.ndarray, np.ndarray]:
        """Conservative model-unit interval for a move made ``moves`` samples from now.

        The admissible ``du`` from a speed ``N_a`` is ``[f(N_a - d) - f(N_a),
        f(N_a + d) - f(N_a)]`` (sorted); intersected over a grid of the speeds reachable after
        ``moves`` rate-limited moves (the end points are the extremes for power transforms;
        the grid makes it safe for any monotonic one).
        """
        prev = np.asarray(prev, dtype=float)
        d = self.step_limit(ts)
        lo_out = np.full(self.n, -np.inf)
        hi_out = np.full(self.n, np.inf)
        for i, inp in enumerate(spec.inputs):
            lo_reach = max(self.minimum[i], prev[i] - moves * d[i])
            hi_reach = min(self.maximum[i], prev[i] + moves * d[i])
            grid = np.linspace(lo_reach, hi_reach, n_grid)
            f = inp.transform.apply
            here = f(grid)
            up, down = f(grid + d[i]) - here, f(grid - d[i]) - here
            lo_out[i] = np.max(np.minimum(up, down))
            hi_out[i] = np.min(np.maximum(up, down))
        return lo_out, hi_out
