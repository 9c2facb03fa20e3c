"""The simulated melt-index lab: containers of extrudate, measured long after they were taken.

Plain Python (no ROS).  :class:`LabSampler` is stepped with the simulator's truth at the die
(time, melt index, viscosity).  A container is filled at the die over ``container_s`` (the
thesis's blend runs used 50 s containers); the lab measures it ``delay_s`` after the window
ends (default 20 min) and :meth:`LabSampler.pop_ready` hands the result out as a
:class:`tse_bringup.lab_result.LabResult` stamped with the sample window, never with its
arrival.  Containers are taken every ``interval_s`` (t = interval, 2 interval, ...; 0 = only
on demand) and on demand with :meth:`LabSampler.request`.

The container mixes what flowed during the window, and melt index mixes log-additively
(:mod:`tse_sim.material`), so the true value of a container is the mean of ln MI over the
window (likewise ln viscosity).  The lab adds its repeatability as a log-normal error:

.. math:: MI_{lab} = \\exp\\left(\\overline{\\ln MI} + \\sigma \\xi\\right), \\qquad
          \\xi \\sim N(0, 1)

ASTM D1238 repeatability is quoted as +-3 %; it is taken here as a 2-sigma band, so
:math:`\\sigma` = 1.5 % (``repeatability_pct / 2``).  The viscosity's +-2 % (an assumption; the
thesis's blend viscosities carry +-0.6 to 2.2 %) is read the same way: sigma 1 %.

Determinism: the errors are drawn from ``rng`` in the order the windows close (two deviates
per container, melt index then viscosity), so the same seed and the same steps give the same
results.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tse_bringup.lab_result import LabResult

__all__ = ['LabSample', 'LabSampler']

_EPS = 1e-9


@dataclass(frozen=True)
class LabSample:
    """One container: its window at the die and when its result is ready.

    Attributes
    ----------
    start_s, end_s : float
        Window the container is filled, s (``end_s = start_s + container_s``).
    ready_s : float
        Time the lab result becomes available, s (``end_s + delay_s``).
    on_demand : bool
        True for a :meth:`LabSampler.request`, False for a scheduled container.
    """

    start_s: float
    end_s: float
    ready_s: float
    on_demand: bool = False

    def to_dict(self) -> dict[str, float | bool]:
        """JSON-serialisable fields."""
        return {'sample_start_s': self.start_s, 'sample_end_s': self.end_s,
                'ready_s': self.ready_s, 'on_demand': self.on_demand}


class _Container:
    __slots__ = ('sample', 'sum_lmi', 'n_mi', 'sum_leta', 'n_eta')

    def __init__(self, sample: LabSample) -> None:
        self.sample = sample
        self.sum_lmi = 0.0
        self.n_mi = 0
        self.sum_leta = 0.0
        self.n_eta = 0


def _check_number(name: str, v: float, lo: float, hi: float, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f'{name} must be a finite number, got {v!r}')
    if (v <= lo if lo_open else v < lo) or v > hi:
        raise ValueError(f'{name} must be in {"(" if lo_open else "["}{lo}, {hi}], got {v!r}')
    return float(v)


def _positive(v: float | None) -> bool:
    return v is not None and isinstance(v, (int, float)) and math.isfinite(v) and v > 0.0


class LabSampler:
    """Scheduled and on-demand lab samples of the melt at the die.

    Parameters
    ----------
    interval_s : float
        Time between scheduled containers, s, in [0, 1e6]; 0 = on demand only; otherwise at
        least ``container_s`` (one container at a time on the schedule).
    delay_s : float
        Time from the end of a window to its result, s, in [0, 1e6] (default 20 min).
    container_s : float
        Time to fill one container, s, in (0, 3600].
    repeatability_pct : float
        Melt-index repeatability, +-% as a 2-sigma band (sigma = half of it), in [0, 50].
    viscosity_repeatability_pct : float
        Viscosity repeatability, +-% as a 2-sigma band, in [0, 50] (assumption: 2 %).
    rng : numpy.random.Generator, optional
        The lab's own generator (default ``numpy.random.default_rng(0)``).
    max_open : int
        Most containers filling at once (a guard against a flood of requests), >= 1.

    Raises
    ------
    ValueError
        An argument out of range (the message names it).
    TypeError
        ``rng`` that is not a ``numpy.random.Generator``.
    """

    def __init__(self, interval_s: float = 1800.0, delay_s: float = 1200.0,
                 container_s: float = 50.0, repeatability_pct: float = 3.0,
                 viscosity_repeatability_pct: float = 2.0, *,
                 rng: np.random.Generator | None = None, max_open: int = 20) -> None:
        self.interval_s = _check_number('interval_s', interval_s, 0.0, 1e6)
        self.delay_s = _check_number('delay_s', delay_s, 0.0, 1e6)
        self.container_s = _check_number('container_s', container_s, 0.0, 3600.0, lo_open=True)
        if 0.0 < self.interval_s < self.container_s:
            raise ValueError(f'interval_s must be 0 (on demand only) or >= container_s '
                             f'({self.container_s}), got {interval_s!r}')
        self.repeatability_pct = _check_number('repeatability_pct', repeatability_pct,
                                               0.0, 50.0)
        self.viscosity_repeatability_pct = _check_number(
            'viscosity_repeatability_pct', viscosity_repeatability_pct, 0.0, 50.0)
        if rng is None:
            rng = np.random.default_rng(0)
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f'rng must be a numpy.random.Generator, got {type(rng).__name__}')
        if isinstance(max_open, bool) or not isinstance(max_open, int) or max_open < 1:
            raise ValueError(f'max_open must be an integer >= 1, got {max_open!r}')
        self.max_open = max_open
        self._rng = rng
        self._sigma_mi = 0.5 * self.repeatability_pct / 100.0
        self._sigma_eta = 0.5 * self.viscosity_repeatability_pct / 100.0
        self._open: list[_Container] = []
        self._waiting: list[tuple[float, float, LabResult]] = []   # (ready, start, result)
        self._t: float | None = None
        self._next_k = 1            # index of the next scheduled container (k * interval_s)
        self.samples_taken = 0
        self.results_delivered = 0

    # ---------------------------------------------------------------- state
    @property
    def time_s(self) -> float | None:
        """Time of the last :meth:`step`, s (None before the first)."""
        return self._t

    @property
    def sigma_melt_index(self) -> float:
        """Relative 1-sigma error of a melt-index result (log-normal)."""
        return self._sigma_mi

    @property
    def filling(self) -> list[LabSample]:
        """Containers being filled now."""
        return [c.sample for c in self._open]

    @property
    def pending(self) -> int:
        """Samples whose result has not been handed out yet (filling or in the lab)."""
        return len(self._open) + len(self._waiting)

    @property
    def next_scheduled_s(self) -> float | None:
        """Start of the next scheduled container, s (None when on demand only)."""
        return self._next_k * self.interval_s if self.interval_s > 0.0 else None

    # ---------------------------------------------------------------- inputs
    def request(self, t: float) -> LabSample:
        """Start an on-demand container at ``t`` (normally the time of the last step).

        It takes the samples stepped after this call with time in [t, t + container_s].

        Raises
        ------
        ValueError
            ``t`` not finite or before the last step.
        RuntimeError
            ``max_open`` containers are filling already.
        """
        t = self._check_time(t)
        if len(self._open) >= self.max_open:
            raise RuntimeError(f'lab: {len(self._open)} containers are filling already '
                               f'(max_open {self.max_open})')
        return self._start(t, on_demand=True)

    def step(self, t: float, melt_index: float | None,
             viscosity_pa_s: float | None = None) -> list[LabSample]:
        """Take the melt at the die at time ``t`` into every open container.

        Parameters
        ----------
        t : float
            Time, s; not before the previous step.
        melt_index : float or None
            True melt index at the die, g/10 min; None, NaN or <= 0 is not taken.
        viscosity_pa_s : float or None
            True viscosity at the die, Pa*s; same rule.

        Returns
        -------
        list of LabSample
            The scheduled containers started at this step (usually none).

        Raises
        ------
        ValueError
            ``t`` not finite or before the previous step.
        """
        t = self._check_time(t)
        self._t = t
        started: list[LabSample] = []
        if self.interval_s > 0.0 and t >= self._next_k * self.interval_s - _EPS:
            if len(self._open) < self.max_open:
                started.append(self._start(t, on_demand=False))
            # Skip every slot this step has passed (no catching up after a time jump).
            self._next_k = int(math.floor((t + _EPS) / self.interval_s)) + 1
        if not self._open:
            return started
        ok_mi = _positive(melt_index)
        ok_eta = _positive(viscosity_pa_s)
        lmi = math.log(melt_index) if ok_mi else 0.0           # type: ignore[arg-type]
        leta = math.log(viscosity_pa_s) if ok_eta else 0.0     # type: ignore[arg-type]
        still: list[_Container] = []
        for c in self._open:
            s = c.sample
            if s.start_s - _EPS <= t <= s.end_s + _EPS:
                if ok_mi:
                    c.sum_lmi += lmi
                    c.n_mi += 1
                if ok_eta:
                    c.sum_leta += leta
                    c.n_eta += 1
            if t >= s.end_s - _EPS:
                self._close(c)
            else:
                still.append(c)
        self._open = still
        return started

    def pop_ready(self, t: float) -> list[LabResult]:
        """Results ready at ``t`` (ready time <= t), in order of ready time; each once."""
        if not math.isfinite(t):
            raise ValueError(f't must be finite, got {t!r}')
        if not self._waiting or self._waiting[0][0] > t + _EPS:
            return []
        out = [r for ready, _, r in self._waiting if ready <= t + _EPS]
        self._waiting = [w for w in self._waiting if w[0] > t + _EPS]
        self.results_delivered += len(out)
        return out

    # ---------------------------------------------------------------- internals
    def _check_time(self, t: float) -> float:
        if isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t):
            raise ValueError(f't must be a finite time in s, got {t!r}')
        if self._t is not None and t < self._t - _EPS:
            raise ValueError(f't = {t!r} s is before the last step at {self._t!r} s')
        return float(t)

    def _start(self, t: float, on_demand: bool) -> LabSample:
        end = t + self.container_s
        sample = LabSample(t, end, end + self.delay_s, on_demand)
        self._open.append(_Container(sample))
        self.samples_taken += 1
        return sample

    def _close(self, c: _Container) -> None:
        xi_mi, xi_eta = self._rng.standard_normal(2).tolist()
        mi = (math.exp(c.sum_lmi / c.n_mi + self._sigma_mi * xi_mi) if c.n_mi else math.nan)
        eta = (math.exp(c.sum_leta / c.n_eta + self._sigma_eta * xi_eta) if c.n_eta
               else math.nan)
        s = c.sample
        result = LabResult(s.start_s, s.end_s, mi, eta)
        self._waiting.append((s.ready_s, s.start_s, result))
        self._waiting.sort(key=lambda w: (w[0], w[1]))
