"""A Hammerstein T_m(N) plant written independently of thesis eq. 7.3 (model-mismatch studies).

The ``thesis_ch7`` profile's T_m is eq. 7.3 itself: the three local models of Table 7.1
blended by the same triangular memberships the multimodel controllers schedule with, so a
controller built on Table 7.1 meets its own model. :class:`HammersteinPlant` is a second
plant family with the same local behaviour at the three Table 7.1 speeds but none of eq.
7.3's structure (no centre temperatures, no memberships):

- a smooth static map :math:`w = f(N)`, whose slope :math:`K(N) = f'(N)` is the quadratic
  through Table 7.1's local gains :math:`K_i = \\gamma_i / (1 + \\beta_i)` at 110, 130 and
  150 rpm, and whose level is the ch. 6 nominal point (211 degC at 140 rpm, barrel 210 degC);
- followed by a first-order lag plus dead time whose time constant :math:`\\tau(N)` is the
  quadratic through Table 7.1's continuous time constants :math:`-t_s / \\ln(-\\beta_i)`
  (48.2, 46.7, 55.9 s) and whose dead time :math:`\\theta(N)` interpolates given values at
  the same speeds (Table 7.1's models have only the one-sample hold delay of their 4 s
  sampling, so 0 by default).

.. math:: \\tau(N) \\dot x = f(N(t - \\theta(N))) - x, \\qquad T_m = x + e

On the actuator side it has what the profile's drive has: a first-order lag, a rate limit
and the +1 rpm offset of the one-way speed command (thesis ch. 3); the measurement carries
white noise on T_m and N (the profile's 0.05 degC and 0.1 rpm). It has no surging, wander or
drift: the mismatch is in the model, not in the disturbances. F is held (T_m does not depend
on it here).

It has the ``reset`` / ``step`` / ``held_commands`` / ``dt_s`` duck type that
:func:`tse_mpc.closed_loop.run_closed_loop` needs (as :class:`tse_sim.plant.ExtruderPlant`
and :class:`tse_mpc.model_plant.ModelPlant`).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

__all__ = ['HammersteinCommands', 'HammersteinMeasurements', 'HammersteinSettings',
           'HammersteinPlant', 'TABLE_7_1_SPEEDS_RPM', 'TABLE_7_1_GAINS',
           'TABLE_7_1_TIME_CONSTANTS_S']

#: Table 7.1 (thesis ch. 7): the speeds the local models were identified at (rpm), their
#: static gains gamma / (1 + beta) (degC/rpm) and continuous time constants -4 s / ln(-beta).
TABLE_7_1_SPEEDS_RPM = (110.0, 130.0, 150.0)
_BETA = (-0.9204, -0.9179, -0.9309)
_GAMMA = (0.01077, 0.01054, 0.00793)
TABLE_7_1_GAINS = tuple(g / (1.0 + b) for g, b in zip(_GAMMA, _BETA))
TABLE_7_1_TIME_CONSTANTS_S = tuple(-4.0 / math.log(-b) for b in _BETA)


def _quadratic(x: tuple[float, ...], y: tuple[float, ...]) -> np.ndarray:
    """Coefficients (highest power first) of the polynomial of degree len(x) - 1 through
    the points (an exact interpolation, no least squares)."""
    return np.polyfit(np.asarray(x, float), np.asarray(y, float), len(x) - 1)


@dataclass(frozen=True)
class HammersteinSettings:
    """What the plant is fitted to, and its actuator and noise figures.

    Attributes
    ----------
    speeds_rpm : tuple of float
        Speeds the gains, time constants and dead times are given at (rpm, increasing).
    gains_c_per_rpm : tuple of float
        Local static gains dT_m/dN there (degC/rpm); default Table 7.1's.
    time_constants_s : tuple of float
        Time constants there (s, > 0); default Table 7.1's.
    dead_times_s : tuple of float
        Dead times there (s, >= 0); default 0 (Table 7.1's models have none beyond the hold).
    reference_speed_rpm, reference_temperature_c : float
        One point of the static map: f(reference_speed_rpm) = reference_temperature_c;
        default the ch. 6 nominal point, 211 degC at 140 rpm. Also the rest point.
    speed_range_rpm : tuple of float
        The polynomials are evaluated with N clamped to this range (rpm).
    drive_time_constant_s, drive_rate_rpm_s, speed_offset_rpm : float
        Drive lag (s), rate limit (rpm/s), actual = command + offset (rpm).
    melt_temperature_noise_c, screw_speed_noise_rpm : float
        White measurement noise, 1 sigma.
    feed_rate_kg_h : float
        The held feed rate (kg/h).
    """

    speeds_rpm: tuple[float, ...] = TABLE_7_1_SPEEDS_RPM
    gains_c_per_rpm: tuple[float, ...] = TABLE_7_1_GAINS
    time_constants_s: tuple[float, ...] = TABLE_7_1_TIME_CONSTANTS_S
    dead_times_s: tuple[float, ...] = (0.0, 0.0, 0.0)
    reference_speed_rpm: float = 140.0
    reference_temperature_c: float = 211.0
    speed_range_rpm: tuple[float, float] = (90.0, 170.0)
    drive_time_constant_s: float = 0.5
    drive_rate_rpm_s: float = 10.0
    speed_offset_rpm: float = 1.0
    melt_temperature_noise_c: float = 0.05
    screw_speed_noise_rpm: float = 0.1
    feed_rate_kg_h: float = 6.0

    def __post_init__(self) -> None:
        n = len(self.speeds_rpm)
        if n < 2 or any(b <= a for a, b in zip(self.speeds_rpm, self.speeds_rpm[1:])):
            raise ValueError(f'speeds_rpm: need at least 2 increasing speeds, got '
                             f'{self.speeds_rpm!r}')
        for name in ('gains_c_per_rpm', 'time_constants_s', 'dead_times_s'):
            v = getattr(self, name)
            if len(v) != n or not all(math.isfinite(x) for x in v):
                raise ValueError(f'{name}: need {n} finite values, got {v!r}')
        if min(self.time_constants_s) <= 0.0:
            raise ValueError(f'time_constants_s: must be > 0, got {self.time_constants_s!r}')
        if min(self.dead_times_s) < 0.0:
            raise ValueError(f'dead_times_s: must be >= 0, got {self.dead_times_s!r}')
        lo, hi = self.speed_range_rpm
        if not lo < hi:
            raise ValueError(f'speed_range_rpm: need low < high, got {self.speed_range_rpm!r}')
        for name in ('drive_time_constant_s', 'melt_temperature_noise_c',
                     'screw_speed_noise_rpm'):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f'{name}: must be >= 0, got {getattr(self, name)!r}')
        if not self.drive_rate_rpm_s > 0.0:
            raise ValueError(f'drive_rate_rpm_s: must be > 0, got {self.drive_rate_rpm_s!r}')


@dataclass(frozen=True)
class HammersteinCommands:
    """Screw-speed command N (rpm) and feed-rate set-point F (kg/h; held, T_m ignores it)."""

    screw_speed_rpm: float
    feed_rate_kg_h: float = 6.0


@dataclass(frozen=True)
class HammersteinMeasurements:
    """T_m (degC), N (rpm) and F (kg/h) at ``time_s`` (s), with their noise."""

    time_s: float
    die_melt_temperature_c: float
    screw_speed_rpm: float
    feed_rate_kg_h: float


class HammersteinPlant:
    """Static map N -> T_m, then a first-order lag plus dead time, both smooth in N.

    Parameters
    ----------
    settings : HammersteinSettings, optional
        Default: fitted to Table 7.1.
    seed : int
        Seed of the measurement noise (restarted by :meth:`reset`).
    dt_s : float
        Plant step (s).
    """

    def __init__(self, settings: HammersteinSettings | None = None, seed: int = 0,
                 dt_s: float = 0.1) -> None:
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f'dt_s: must be finite and > 0, got {dt_s!r}')
        self.settings = s = settings or HammersteinSettings()
        self.dt_s = float(dt_s)
        self.seed = int(seed)
        self._gain_poly = _quadratic(s.speeds_rpm, s.gains_c_per_rpm)
        self._map_poly = np.polyint(self._gain_poly)
        self._map_offset = s.reference_temperature_c - float(
            np.polyval(self._map_poly, s.reference_speed_rpm))
        self._tau_poly = _quadratic(s.speeds_rpm, s.time_constants_s)
        self._theta_poly = _quadratic(s.speeds_rpm, s.dead_times_s)
        lo, hi = s.speed_range_rpm
        grid = np.linspace(lo, hi, 161)
        if np.min(np.polyval(self._tau_poly, grid)) <= 0.0:
            raise ValueError('time_constants_s: the fitted tau(N) is not positive over '
                             f'speed_range_rpm {s.speed_range_rpm!r}')
        self._max_delay = int(math.ceil(max(0.0, float(np.max(np.polyval(
            self._theta_poly, grid)))) / self.dt_s)) + 1
        self.reset()

    # ---------------------------------------------------------------- the model
    def _clamp(self, n: float) -> float:
        lo, hi = self.settings.speed_range_rpm
        return min(max(n, lo), hi)

    def gain(self, n_rpm: float) -> float:
        """Local static gain dT_m/dN = K(N) (degC/rpm)."""
        return float(np.polyval(self._gain_poly, self._clamp(n_rpm)))

    def static_map(self, n_rpm: float) -> float:
        """Steady-state T_m at the actual speed ``n_rpm`` (degC): f(N). Outside the clamp
        range it continues with the end slope."""
        nc = self._clamp(n_rpm)
        return float(np.polyval(self._map_poly, nc)) + self._map_offset \
            + self.gain(nc) * (n_rpm - nc)

    def time_constant(self, n_rpm: float) -> float:
        """tau(N), s."""
        return float(np.polyval(self._tau_poly, self._clamp(n_rpm)))

    def dead_time(self, n_rpm: float) -> float:
        """theta(N), s (>= 0)."""
        return max(0.0, float(np.polyval(self._theta_poly, self._clamp(n_rpm))))

    # ---------------------------------------------------------------- the duck type
    def reset(self) -> HammersteinMeasurements:
        """Back to steady state at the reference speed (actual N; the command is N minus
        the drive offset); the measurements there."""
        s = self.settings
        self._rng = np.random.default_rng(self.seed)
        self.time_s = 0.0
        self._n = s.reference_speed_rpm
        self.held_commands = HammersteinCommands(s.reference_speed_rpm - s.speed_offset_rpm,
                                                 s.feed_rate_kg_h)
        self._history: deque[float] = deque([self._n] * (self._max_delay + 1),
                                            maxlen=self._max_delay + 1)
        self._x = self.static_map(self._n)
        return self._measure()

    def step(self, cmd: HammersteinCommands | None = None) -> HammersteinMeasurements:
        """One plant step under ``cmd`` (None, or a non-finite N: keep the held command);
        the measurements at the new time."""
        s = self.settings
        if cmd is not None and math.isfinite(cmd.screw_speed_rpm):
            self.held_commands = HammersteinCommands(float(cmd.screw_speed_rpm),
                                                     float(cmd.feed_rate_kg_h))
        target = self.held_commands.screw_speed_rpm + s.speed_offset_rpm
        dt = self.dt_s
        if s.drive_time_constant_s > 0.0:
            want = self._n + (target - self._n) * (1.0 - math.exp(-dt / s.drive_time_constant_s))
        else:
            want = target
        lim = s.drive_rate_rpm_s * dt
        self._n += min(max(want - self._n, -lim), lim)
        self._history.append(self._n)
        lag = min(int(round(self.dead_time(self._n) / dt)), len(self._history) - 1)
        n_in = self._history[-1 - lag]
        a = 1.0 - math.exp(-dt / self.time_constant(n_in))
        self._x += a * (self.static_map(n_in) - self._x)
        self.time_s += dt
        return self._measure()

    def _measure(self) -> HammersteinMeasurements:
        s = self.settings
        e_t, e_n = self._rng.standard_normal(2)
        return HammersteinMeasurements(
            self.time_s, self._x + s.melt_temperature_noise_c * e_t,
            self._n + s.screw_speed_noise_rpm * e_n, self.held_commands.feed_rate_kg_h)

    @property
    def actual_speed_rpm(self) -> float:
        """The noise-free actual screw speed (rpm)."""
        return self._n

    @property
    def melt_temperature_c(self) -> float:
        """The noise-free T_m (degC)."""
        return self._x
