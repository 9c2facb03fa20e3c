"""Plant profiles: the YAML files that hold every number of the simulated extruder.

A profile (schema ``tse-plant/1``) is loaded with :func:`load_profile` from the packaged
``tse_sim/profiles/<name>.yaml`` or from a file path, validated into the frozen dataclass
:class:`PlantProfile`, and handed to :class:`tse_sim.plant.ExtruderPlant`.  Packaged profiles:

- ``thesis_ch6`` (default): the MIMO grey-box plant of thesis ch. 6 (eq. 6.5-6.8).
- ``thesis_ch7``: as ``thesis_ch6`` but T_m vs N from the three local models of Table 7.1
  blended by triangular memberships (eq. 7.3-7.5).

Both carry the optional ``material`` section (:class:`MaterialSpec`: HDPE1/HDPE2 blends, melt
index, viscosity, residence time; logic in :mod:`tse_sim.material`).  A profile without it
(``material: null``) simulates the pure resin of the model with no blend input.

A profile may start with ``extends: <name or relative path>``; it is then deep-merged over that
profile.  Overrides (``load_profile(name, overrides={'drive.speed_offset_rpm': 0.0})`` or
:meth:`PlantProfile.with_overrides`) are merged the same way, with dotted keys.  Every error
is a :class:`ProfileError` (a ``ValueError``) whose message names the offending key, e.g.
``profile 'x.yaml': key 'drive.rate_limit_rpm_s': must be > 0, got -1.0``.  Unknown keys are
errors too (a typo must not silently fall back to a default).
"""
from __future__ import annotations

import copy
import dataclasses
import importlib.resources
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import yaml

from tse_sim.material import MIXING_RULES, blend_melt_index, fit_viscosity_law

__all__ = [
    'BarrelSpec', 'ChannelSpec', 'DieBlockageSpec', 'DriftSpec', 'DriveSpec', 'EventsSpec',
    'FeederSpec', 'LagSignalSpec', 'LocationSpec', 'MaterialEffectsSpec', 'MaterialSpec',
    'MeltPressureSpec', 'MeltTemperatureSpec', 'MultimodelSpec', 'NoiseSpec', 'NominalSpec',
    'PlantProfile', 'PolypropyleneSpec', 'ProfileError', 'ResidenceSpec', 'RippleSpec', 'SCHEMA',
    'SpeedSpikesSpec', 'SurgingSpec', 'TOPICS', 'TorqueSpec', 'TransformSpec',
    'ViscosityPointsSpec', 'WanderSpec', 'available_profiles', 'load_profile',
]

SCHEMA = 'tse-plant/1'

#: Measurement topic names (common.md), in publication order.
TOPICS: tuple[str, ...] = (
    'die/melt_temperature', 'die/melt_pressure', 'zone_a/melt_temperature',
    'zone_a/melt_pressure', 'zone_b/melt_pressure', 'drive/screw_speed', 'drive/torque',
    'feeder/feed_rate',
    'barrel/zone1/temperature', 'barrel/zone2/temperature', 'barrel/zone3/temperature',
    'barrel/zone4/temperature', 'barrel/zone5/temperature',
)

N_ZONES = 5


class ProfileError(ValueError):
    """A plant profile is missing, malformed or out of range (the message names the key)."""


class FieldError(ValueError):
    """Raised by a spec's ``__post_init__``; ``field`` is the offending field name."""

    def __init__(self, field_name: str, message: str) -> None:
        super().__init__(f'{field_name}: {message}')
        self.field = field_name
        self.reason = message


# --------------------------------------------------------------------------- checks

def _finite(name: str, v: float) -> None:
    if not math.isfinite(v):
        raise FieldError(name, f'must be finite, got {v!r}')


def _pos(name: str, v: float) -> None:
    if not (math.isfinite(v) and v > 0.0):
        raise FieldError(name, f'must be > 0, got {v!r}')


def _nonneg(name: str, v: float) -> None:
    if not (math.isfinite(v) and v >= 0.0):
        raise FieldError(name, f'must be >= 0, got {v!r}')


def _range(name: str, r: tuple[float, ...], lo: float | None = None) -> None:
    if len(r) != 2 or not all(math.isfinite(x) for x in r) or not r[0] < r[1]:
        raise FieldError(name, f'must be [low, high] with low < high, got {list(r)!r}')
    if lo is not None and r[0] < lo:
        raise FieldError(name, f'low end must be >= {lo}, got {r[0]!r}')


def _len(name: str, v: tuple[Any, ...], n: int) -> None:
    if len(v) != n:
        raise FieldError(name, f'must have {n} entries, got {len(v)}')


# --------------------------------------------------------------------------- specs

@dataclass(frozen=True)
class TransformSpec:
    """Input transform u = f(phys) (thesis eq. 4.1-4.7: u1 = N^1.8, u2 = N^-0.2).

    Attributes
    ----------
    kind : str
        ``'identity'`` or ``'power'``.
    exponent : float
        Exponent of ``'power'`` (ignored for identity), non-zero.
    """

    kind: str = 'identity'
    exponent: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ('identity', 'power'):
            raise FieldError('kind', f"must be 'identity' or 'power', got {self.kind!r}")
        _finite('exponent', self.exponent)
        if self.kind == 'power' and self.exponent == 0.0:
            raise FieldError('exponent', 'must be non-zero')

    def apply(self, x: float) -> float:
        """Return f(x); ``x`` > 0 for a power transform."""
        return x ** self.exponent if self.kind == 'power' else x


@dataclass(frozen=True)
class ChannelSpec:
    """One continuous channel ``num(s)/den(s) e^(-delay_s s)`` on a transformed input.

    Attributes
    ----------
    num, den : tuple of float
        Coefficients in descending powers of s (output units per transformed input unit).
    delay_s : float
        Dead time in s (must be a multiple of the plant step).
    transform : TransformSpec
        Transform of the physical input; the channel input is f(phys) - f(nominal).
    """

    num: tuple[float, ...]
    den: tuple[float, ...]
    delay_s: float = 0.0
    transform: TransformSpec = field(default_factory=TransformSpec)

    def __post_init__(self) -> None:
        if not self.num or not self.den:
            raise FieldError('num' if not self.num else 'den', 'must not be empty')
        for name, seq in (('num', self.num), ('den', self.den)):
            if not all(math.isfinite(c) for c in seq):
                raise FieldError(name, f'must be finite, got {list(seq)!r}')
        if self.den[0] == 0.0:
            raise FieldError('den', 'leading coefficient must not be 0')
        if self.den[-1] == 0.0:
            raise FieldError('den', 'must not have a root at s = 0 (no steady state)')
        if len(self.num) > len(self.den):
            raise FieldError('num', 'must not be longer than den (improper)')
        _nonneg('delay_s', self.delay_s)

    @property
    def gain(self) -> float:
        """Steady-state gain num(0)/den(0)."""
        return self.num[-1] / self.den[-1]


@dataclass(frozen=True)
class MultimodelSpec:
    """Local first-order models of T_m vs N, thesis ch. 7 (eq. 7.5, Table 7.1).

    Each regime i: :math:`T_m' = \\gamma_i q^{-1} / (1 + \\beta_i q^{-1}) N'` at
    ``sample_time_s``, with ``N' = N - centre_i`` and ``T_m = T_i + T_m'``.

    Attributes
    ----------
    sample_time_s : float
        Sample time of the identified models, s.
    centres_rpm : tuple of float
        Membership peaks (strictly increasing), rpm.
    operating_points_c : tuple of float
        T_m at each centre, degC.
    beta, gamma : tuple of float
        Model coefficients; -1 < beta < 0 (stable, non-oscillating pole).
    """

    sample_time_s: float
    centres_rpm: tuple[float, ...]
    operating_points_c: tuple[float, ...]
    beta: tuple[float, ...]
    gamma: tuple[float, ...]

    def __post_init__(self) -> None:
        _pos('sample_time_s', self.sample_time_s)
        n = len(self.centres_rpm)
        if n < 2:
            raise FieldError('centres_rpm', 'needs at least 2 regimes')
        if any(b <= a for a, b in zip(self.centres_rpm, self.centres_rpm[1:])):
            raise FieldError('centres_rpm', f'must be strictly increasing, got '
                                            f'{list(self.centres_rpm)!r}')
        for name in ('operating_points_c', 'beta', 'gamma'):
            _len(name, getattr(self, name), n)
            for v in getattr(self, name):
                _finite(name, v)
        for b in self.beta:
            if not -1.0 < b < 0.0:
                raise FieldError('beta', f'each must be in (-1, 0), got {b!r}')

    @property
    def gains(self) -> tuple[float, ...]:
        """Static gains gamma / (1 + beta), degC per rpm."""
        return tuple(g / (1.0 + b) for g, b in zip(self.gamma, self.beta))

    @property
    def time_constants_s(self) -> tuple[float, ...]:
        """Continuous time constants -t_s / ln(-beta) (the exact ZOH inverse), s."""
        return tuple(-self.sample_time_s / math.log(-b) for b in self.beta)


@dataclass(frozen=True)
class MeltTemperatureSpec:
    """Die melt temperature model.

    Attributes
    ----------
    kind : str
        ``'transfer'`` (g11 on u1 = N^1.8, ch. 6) or ``'multimodel'`` (ch. 7).
    speed : ChannelSpec or None
        g11 (eq. 6.5); required for ``'transfer'``.
    feed : ChannelSpec
        g12 (eq. 6.7), with its 56 s dead time.
    multimodel : MultimodelSpec or None
        Required for ``'multimodel'``.
    """

    feed: ChannelSpec
    kind: str = 'transfer'
    speed: ChannelSpec | None = None
    multimodel: MultimodelSpec | None = None

    def __post_init__(self) -> None:
        if self.kind not in ('transfer', 'multimodel'):
            raise FieldError('kind', f"must be 'transfer' or 'multimodel', got {self.kind!r}")
        if self.kind == 'transfer' and self.speed is None:
            raise FieldError('speed', "is required when kind is 'transfer'")
        if self.kind == 'multimodel' and self.multimodel is None:
            raise FieldError('multimodel', "is required when kind is 'multimodel'")


@dataclass(frozen=True)
class MeltPressureSpec:
    """Die melt pressure model: g on u2 = N^-0.2 (eq. 6.6) plus g22 on F (eq. 6.8)."""

    speed: ChannelSpec
    feed: ChannelSpec


@dataclass(frozen=True)
class NominalSpec:
    """The nominal operating point (thesis ch. 6)."""

    screw_speed_rpm: float
    feed_rate_kg_h: float
    barrel_temperature_c: float
    die_melt_temperature_c: float
    die_melt_pressure_psi: float

    def __post_init__(self) -> None:
        _pos('screw_speed_rpm', self.screw_speed_rpm)
        _pos('feed_rate_kg_h', self.feed_rate_kg_h)
        for f in ('barrel_temperature_c', 'die_melt_temperature_c', 'die_melt_pressure_psi'):
            _finite(f, getattr(self, f))


@dataclass(frozen=True)
class LagSignalSpec:
    """A secondary signal = nominal + gain * lag(die deviation) (locations A and B).

    Attributes
    ----------
    nominal : float
        Value at the nominal point (degC or psi).
    gain : float
        Static gain on the die signal's deviation.
    time_constant_s : float
        First-order lag, s.
    """

    nominal: float
    gain: float
    time_constant_s: float

    def __post_init__(self) -> None:
        _finite('nominal', self.nominal)
        _finite('gain', self.gain)
        _nonneg('time_constant_s', self.time_constant_s)


@dataclass(frozen=True)
class LocationSpec:
    """Sensors at 625 mm from the feed (location A: P and T; location B: P)."""

    melt_pressure: LagSignalSpec
    melt_temperature: LagSignalSpec | None = None


@dataclass(frozen=True)
class TorqueSpec:
    """Motor torque model (both shafts), N*m.

    .. math:: \\tau = \\tau_0 [c_0 + (1 - c_0) \\bar F / F_0 (N / N_0)^{e}]
              + k_P P_m' + k_T T_m'

    ``\\bar F`` is the delivered feed through a fill lag: torque ~ fill degree x viscosity x
    shear rate ~ (F/N) N^(n-1) N = F N^(n-1) for a starve-fed twin screw, so ``e = n - 1 =
    -0.2`` (torque rises with F, falls slightly with N).  Scaled down to zero below the low
    end of ``model_speed_range_rpm``.
    """

    nominal_nm: float
    no_load_fraction: float
    speed_exponent: float
    fill_time_constant_s: float
    pressure_gain_nm_per_psi: float
    temperature_gain_nm_per_c: float

    def __post_init__(self) -> None:
        _pos('nominal_nm', self.nominal_nm)
        if not 0.0 <= self.no_load_fraction < 1.0:
            raise FieldError('no_load_fraction', f'must be in [0, 1), got '
                                                 f'{self.no_load_fraction!r}')
        _finite('speed_exponent', self.speed_exponent)
        _nonneg('fill_time_constant_s', self.fill_time_constant_s)
        _finite('pressure_gain_nm_per_psi', self.pressure_gain_nm_per_psi)
        _finite('temperature_gain_nm_per_c', self.temperature_gain_nm_per_c)


@dataclass(frozen=True)
class DriveSpec:
    """Screw drive: first-order lag, rate limit, one-way command offset, torque trip."""

    speed_range_rpm: tuple[float, ...]
    rate_limit_rpm_s: float
    time_constant_s: float
    speed_offset_rpm: float
    rated_torque_nm: float
    trip_fraction: float

    def __post_init__(self) -> None:
        _range('speed_range_rpm', self.speed_range_rpm, lo=0.0)
        _pos('rate_limit_rpm_s', self.rate_limit_rpm_s)
        _nonneg('time_constant_s', self.time_constant_s)
        _finite('speed_offset_rpm', self.speed_offset_rpm)
        _pos('rated_torque_nm', self.rated_torque_nm)
        _pos('trip_fraction', self.trip_fraction)


@dataclass(frozen=True)
class FeederSpec:
    """Loss-in-weight feeder: first-order lag to the set-point, physical range, interlock."""

    feed_range_kg_h: tuple[float, ...]
    time_constant_s: float
    interlock_with_drive: bool = True

    def __post_init__(self) -> None:
        _range('feed_range_kg_h', self.feed_range_kg_h, lo=0.0)
        _nonneg('time_constant_s', self.time_constant_s)


@dataclass(frozen=True)
class BarrelSpec:
    """Five barrel zones, each a first-order thermal model under local PI + cooling relay.

    Temperatures are in degC; the heater, cooling and viscous-heat terms are given as the
    steady-state rise over ambient they would cause alone (degC), so the zone model is
    :math:`\\tau \\dot T = T_a + H u + Q (N/N_0)^{1.8} - C c - T`, u in [0, 1], c in {0, 1}.
    """

    setpoints_c: tuple[float, ...]
    ambient_c: float
    time_constants_s: tuple[float, ...]
    heater_rise_c: tuple[float, ...]
    cooling_rise_c: tuple[float, ...]
    viscous_rise_c: tuple[float, ...]
    pid_kc: tuple[float, ...]
    pid_ti_s: tuple[float, ...]
    pid_td_s: tuple[float, ...]
    cooling_on_above_c: float
    cooling_off_below_c: float
    melt_coupling: float = 0.0
    melt_coupling_time_constant_s: float = 30.0

    def __post_init__(self) -> None:
        for name in ('setpoints_c', 'time_constants_s', 'heater_rise_c', 'cooling_rise_c',
                     'viscous_rise_c', 'pid_kc', 'pid_ti_s', 'pid_td_s'):
            _len(name, getattr(self, name), N_ZONES)
        for name, check in (('setpoints_c', _finite), ('time_constants_s', _pos),
                            ('heater_rise_c', _pos), ('cooling_rise_c', _nonneg),
                            ('viscous_rise_c', _nonneg), ('pid_kc', _nonneg),
                            ('pid_ti_s', _pos), ('pid_td_s', _nonneg)):
            for v in getattr(self, name):
                check(name, v)
        _finite('ambient_c', self.ambient_c)
        _finite('cooling_on_above_c', self.cooling_on_above_c)
        _finite('cooling_off_below_c', self.cooling_off_below_c)
        if not self.cooling_off_below_c < self.cooling_on_above_c:
            raise FieldError('cooling_off_below_c', 'must be < cooling_on_above_c')
        _finite('melt_coupling', self.melt_coupling)
        _pos('melt_coupling_time_constant_s', self.melt_coupling_time_constant_s)


@dataclass(frozen=True)
class RippleSpec:
    """Pressure ripple at ``harmonic`` x the screw rotation frequency; peak psi per topic."""

    amplitude: dict[str, float]
    harmonic: float = 1.0
    enabled: bool = True

    def __post_init__(self) -> None:
        _pos('harmonic', self.harmonic)
        _check_topic_map('amplitude', self.amplitude)


@dataclass(frozen=True)
class SurgingSpec:
    """Surging: band-limited process, ``band_cycles_per_min`` (default 1-15)."""

    band_cycles_per_min: tuple[float, ...]
    melt_pressure_std_psi: float
    melt_temperature_std_c: float
    torque_std_nm: float
    enabled: bool = True

    def __post_init__(self) -> None:
        _range('band_cycles_per_min', self.band_cycles_per_min)
        if self.band_cycles_per_min[0] <= 0.0:
            raise FieldError('band_cycles_per_min', 'low end must be > 0')
        _nonneg('melt_pressure_std_psi', self.melt_pressure_std_psi)
        _nonneg('melt_temperature_std_c', self.melt_temperature_std_c)
        _nonneg('torque_std_nm', self.torque_std_nm)


@dataclass(frozen=True)
class WanderSpec:
    """Hour-scale wander (heater cycling, cooling water, mains voltage)."""

    period_s: float
    coherence_s: float
    melt_temperature_std_c: float
    melt_pressure_std_psi: float
    enabled: bool = True

    def __post_init__(self) -> None:
        _pos('period_s', self.period_s)
        _pos('coherence_s', self.coherence_s)
        _nonneg('melt_temperature_std_c', self.melt_temperature_std_c)
        _nonneg('melt_pressure_std_psi', self.melt_pressure_std_psi)


@dataclass(frozen=True)
class DriftSpec:
    """Slow T_m heat-loss drift, degC per hour (negative: T_m falls)."""

    melt_temperature_c_per_h: float
    enabled: bool = True

    def __post_init__(self) -> None:
        _finite('melt_temperature_c_per_h', self.melt_temperature_c_per_h)


@dataclass(frozen=True)
class SpeedSpikesSpec:
    """Pressure spikes while N changes faster than ``threshold_rpm_s``."""

    gain_psi_per_rpm_s: float
    threshold_rpm_s: float
    time_constant_s: float
    jitter: float
    enabled: bool = True

    def __post_init__(self) -> None:
        _nonneg('gain_psi_per_rpm_s', self.gain_psi_per_rpm_s)
        _nonneg('threshold_rpm_s', self.threshold_rpm_s)
        _pos('time_constant_s', self.time_constant_s)
        _nonneg('jitter', self.jitter)


@dataclass(frozen=True)
class NoiseSpec:
    """All noise and disturbances; ``enabled: false`` switches every one off."""

    white_std: dict[str, float]
    ripple: RippleSpec
    surging: SurgingSpec
    wander: WanderSpec
    drift: DriftSpec
    speed_spikes: SpeedSpikesSpec
    enabled: bool = True

    def __post_init__(self) -> None:
        _check_topic_map('white_std', self.white_std)


@dataclass(frozen=True)
class PolypropyleneSpec:
    """Effect of polypropylene in the feed (thesis ch. 6 disturbance run).

    The PP mass fraction entering with the feed passes a residence-time distribution (a
    transport delay plus two equal lags, mean ``residence_time_s``, thesis 98 s); the die
    signals move by ``melt_temperature_c`` and ``melt_pressure_psi`` per unit fraction.
    """

    residence_time_s: float
    transport_delay_s: float
    melt_temperature_c: float
    melt_pressure_psi: float

    def __post_init__(self) -> None:
        _pos('residence_time_s', self.residence_time_s)
        _nonneg('transport_delay_s', self.transport_delay_s)
        if not self.transport_delay_s < self.residence_time_s:
            raise FieldError('transport_delay_s', 'must be < residence_time_s')
        _finite('melt_temperature_c', self.melt_temperature_c)
        _finite('melt_pressure_psi', self.melt_pressure_psi)


@dataclass(frozen=True)
class DieBlockageSpec:
    """Die blockage: the pressure jump rises and falls with a first-order lag."""

    time_constant_s: float

    def __post_init__(self) -> None:
        _nonneg('time_constant_s', self.time_constant_s)


@dataclass(frozen=True)
class EventsSpec:
    """Plant parameters of the injectable events."""

    polypropylene: PolypropyleneSpec
    die_blockage: DieBlockageSpec


def _fraction_field(name: str, v: float) -> None:
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise FieldError(name, f'must be a mass fraction in [0, 1], got {v!r}')


@dataclass(frozen=True)
class ViscosityPointsSpec:
    """Measured blend viscosities at the extruder's shear rate (thesis ch. 4: 48 s^-1).

    Attributes
    ----------
    blend_fraction : tuple of float
        HDPE1 mass fraction of each point, in [0, 1], strictly increasing.
    viscosity_pa_s : tuple of float
        Steady shear viscosity of each point, Pa*s, > 0.
    """

    blend_fraction: tuple[float, ...]
    viscosity_pa_s: tuple[float, ...]

    def __post_init__(self) -> None:
        if len(self.blend_fraction) < 2:
            raise FieldError('blend_fraction', 'needs at least 2 points')
        _len('viscosity_pa_s', self.viscosity_pa_s, len(self.blend_fraction))
        for v in self.blend_fraction:
            _fraction_field('blend_fraction', v)
        if any(b <= a for a, b in zip(self.blend_fraction, self.blend_fraction[1:])):
            raise FieldError('blend_fraction', f'must be strictly increasing, got '
                                               f'{list(self.blend_fraction)!r}')
        for v in self.viscosity_pa_s:
            _pos('viscosity_pa_s', v)


@dataclass(frozen=True)
class ResidenceSpec:
    """Residence-time distribution feed throat -> die at the nominal feed.

    Run in mass coordinates (:class:`tse_sim.material.MassResidence`): a plug-flow hold-up
    worth ``transport_delay_s`` at the nominal feed, then two equal well-mixed hold-ups sharing
    the rest of ``mean_residence_s``.
    """

    transport_delay_s: float
    mean_residence_s: float

    def __post_init__(self) -> None:
        _nonneg('transport_delay_s', self.transport_delay_s)
        _pos('mean_residence_s', self.mean_residence_s)
        if not self.transport_delay_s < self.mean_residence_s:
            raise FieldError('transport_delay_s', 'must be < mean_residence_s')


@dataclass(frozen=True)
class MaterialEffectsSpec:
    """How the blend moves the signals, relative to the reference blend.

    With :math:`\\lambda = \\ln(\\eta/\\eta_{ref})`: die T_m += s_T lambda, die P_m +=
    P_nominal (exp(beta lambda) - 1), torque += s_tau lambda; location A/B pressure noise
    (white and ripple) x (1 + k_n w) / (1 + k_n w_ref).

    Attributes
    ----------
    melt_temperature_c_per_ln_viscosity : float
        s_T, degC per unit of ln(eta/eta_ref).
    melt_pressure_viscosity_exponent : float
        beta (die pressure ~ eta^beta at a fixed rate).
    torque_nm_per_ln_viscosity : float
        s_tau, N*m per unit of ln(eta/eta_ref).
    location_noise_gain : float
        k_n, > -1 (the noise scale must stay positive over [0, 1]).
    """

    melt_temperature_c_per_ln_viscosity: float
    melt_pressure_viscosity_exponent: float
    torque_nm_per_ln_viscosity: float = 0.0
    location_noise_gain: float = 0.0

    def __post_init__(self) -> None:
        _finite('melt_temperature_c_per_ln_viscosity', self.melt_temperature_c_per_ln_viscosity)
        _finite('melt_pressure_viscosity_exponent', self.melt_pressure_viscosity_exponent)
        _finite('torque_nm_per_ln_viscosity', self.torque_nm_per_ln_viscosity)
        if not (math.isfinite(self.location_noise_gain) and self.location_noise_gain > -1.0):
            raise FieldError('location_noise_gain', f'must be > -1, got '
                                                    f'{self.location_noise_gain!r}')


@dataclass(frozen=True)
class MaterialSpec:
    """The material: a blend of HDPE1 (mass fraction w) in HDPE2 (:mod:`tse_sim.material`).

    Attributes
    ----------
    hdpe1_melt_index_g_10min, hdpe2_melt_index_g_10min : float
        Melt indices of the two resins (ASTM D1238, 190 degC, 2.16 kg), g/10 min; different.
    viscosity : ViscosityPointsSpec
        Blend viscosities the law eta = K MI^-k is fitted to (k must come out > 0).
    residence : ResidenceSpec
        Residence-time distribution.
    effects : MaterialEffectsSpec
        Effects on the signals.
    mixing_rule : str
        One of :data:`tse_sim.material.MIXING_RULES`.
    reference_blend_fraction : float
        The blend the dynamic model was identified on: every offset is 0 there.
    initial_blend_fraction : float
        Blend everywhere in the extruder at reset (and the held command).
    ratio_noise_std : float
        1-sigma of the fed fraction at a 50/50 blend; it scales with 4 w (1 - w) (two feeders
        with independent relative errors: dw = w (1 - w) (e1 - e2)), so a single-resin feed has
        none.  In [0, 0.1].
    """

    hdpe1_melt_index_g_10min: float
    hdpe2_melt_index_g_10min: float
    viscosity: ViscosityPointsSpec
    residence: ResidenceSpec
    effects: MaterialEffectsSpec
    mixing_rule: str = 'log_additive'
    reference_blend_fraction: float = 1.0
    initial_blend_fraction: float = 1.0
    ratio_noise_std: float = 0.0

    def __post_init__(self) -> None:
        _pos('hdpe1_melt_index_g_10min', self.hdpe1_melt_index_g_10min)
        _pos('hdpe2_melt_index_g_10min', self.hdpe2_melt_index_g_10min)
        if self.hdpe1_melt_index_g_10min == self.hdpe2_melt_index_g_10min:
            raise FieldError('hdpe2_melt_index_g_10min', 'must differ from HDPE1\'s (a blend '
                                                         'of one resin has no blend input)')
        if self.mixing_rule not in MIXING_RULES:
            raise FieldError('mixing_rule', f'must be one of {list(MIXING_RULES)}, got '
                                            f'{self.mixing_rule!r}')
        _fraction_field('reference_blend_fraction', self.reference_blend_fraction)
        _fraction_field('initial_blend_fraction', self.initial_blend_fraction)
        if not (math.isfinite(self.ratio_noise_std) and 0.0 <= self.ratio_noise_std <= 0.1):
            raise FieldError('ratio_noise_std', f'must be in [0, 0.1], got '
                                                f'{self.ratio_noise_std!r}')
        mi = [blend_melt_index(w, self.hdpe1_melt_index_g_10min, self.hdpe2_melt_index_g_10min,
                               self.mixing_rule) for w in self.viscosity.blend_fraction]
        _, k = fit_viscosity_law(mi, self.viscosity.viscosity_pa_s)
        if not k > 0.0:
            raise FieldError('viscosity', f'the fitted law eta = K MI^-k has k = {k:.4g}: the '
                                          'viscosity must fall as the melt index rises')


@dataclass(frozen=True)
class PlantProfile:
    """A validated plant profile (schema ``tse-plant/1``).

    Build it with :func:`load_profile`; ``raw`` keeps the merged mapping it came from so that
    :meth:`with_overrides` can re-validate a variant.
    """

    name: str
    description: str
    nominal: NominalSpec
    model_speed_range_rpm: tuple[float, ...]
    melt_temperature: MeltTemperatureSpec
    melt_pressure: MeltPressureSpec
    location_a: LocationSpec
    location_b: LocationSpec
    torque: TorqueSpec
    drive: DriveSpec
    feeder: FeederSpec
    barrel: BarrelSpec
    noise: NoiseSpec
    events: EventsSpec
    material: MaterialSpec | None = None
    schema: str = SCHEMA
    source: str = field(default='<dict>', compare=False)
    raw: dict[str, Any] = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.schema != SCHEMA:
            raise FieldError('schema', f'must be {SCHEMA!r}, got {self.schema!r}')
        _range('model_speed_range_rpm', self.model_speed_range_rpm)
        if self.model_speed_range_rpm[0] <= 0.0:
            raise FieldError('model_speed_range_rpm',
                             'low end must be > 0 (N^-0.2 diverges at 0)')
        if self.location_a.melt_temperature is None:
            raise FieldError('location_a', 'needs melt_temperature (location A has a '
                                           'thermocouple)')

    def with_overrides(self, overrides: Mapping[str, Any]) -> 'PlantProfile':
        """Return a new profile with ``overrides`` (dotted keys or nested) merged in."""
        return profile_from_dict(_merge(copy.deepcopy(self.raw), _expand(overrides)),
                                 source=self.source)


def _check_topic_map(name: str, m: Mapping[str, float]) -> None:
    for k, v in m.items():
        if k not in TOPICS:
            raise FieldError(f'{name}.{k}', f'unknown topic; expected one of {list(TOPICS)}')
        _nonneg(f'{name}.{k}', v)


# --------------------------------------------------------------------------- parsing

def _expand(overrides: Mapping[str, Any]) -> dict[str, Any]:
    """Turn ``{'a.b': 1}`` into ``{'a': {'b': 1}}`` (nested mappings pass through)."""
    out: dict[str, Any] = {}
    for key, value in overrides.items():
        if not isinstance(key, str) or not key:
            raise ProfileError(f'override key must be a non-empty string, got {key!r}')
        parts = key.split('.')
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ProfileError(f'override key {key!r} conflicts with another override')
        leaf = _expand(value) if isinstance(value, Mapping) else value
        if isinstance(leaf, dict) and isinstance(node.get(parts[-1]), dict):
            _merge(node[parts[-1]], leaf)
        else:
            node[parts[-1]] = leaf
    return out


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``over`` into ``base`` in place; mappings merge, anything else replaces."""
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(base.get(k), dict):
            _merge(base[k], v)
        else:
            base[k] = copy.deepcopy(v)
    return base


def _type_name(tp: Any) -> str:
    return getattr(tp, '__name__', str(tp))


def _convert(tp: Any, value: Any, path: str) -> Any:
    """Convert a YAML value to the annotated type ``tp``; raise ProfileError naming ``path``."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(args[0], value, path)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, path)
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ProfileError(f'key {path!r}: must be a number, got {value!r}')
        return float(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ProfileError(f'key {path!r}: must be true or false, got {value!r}')
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ProfileError(f'key {path!r}: must be a string, got {value!r}')
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ProfileError(f'key {path!r}: must be a list, got {value!r}')
        (elem, _ellipsis) = typing.get_args(tp)
        return tuple(_convert(elem, v, f'{path}[{i}]') for i, v in enumerate(value))
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ProfileError(f'key {path!r}: must be a mapping, got {value!r}')
        _, vt = typing.get_args(tp)
        return {str(k): _convert(vt, v, f'{path}.{k}') for k, v in value.items()}
    raise ProfileError(f'key {path!r}: unsupported type {_type_name(tp)}')  # pragma: no cover


def _build(cls: type, raw: Any, path: str) -> Any:
    """Build dataclass ``cls`` from mapping ``raw``; every error names the dotted key."""
    if not isinstance(raw, Mapping):
        raise ProfileError(f'key {path!r}: must be a mapping, got {raw!r}')
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    skip = {'source', 'raw'} if cls is PlantProfile else set()
    prefix = f'{path}.' if path else ''
    for key in raw:
        if key not in fields or key in skip:
            raise ProfileError(f'key {prefix + str(key)!r}: unknown key; expected one of '
                               f'{sorted(set(fields) - skip)}')
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name in skip:
            continue
        if name in raw:
            kwargs[name] = _convert(hints[name], raw[name], f'{prefix}{name}')
        elif (f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING):
            raise ProfileError(f'key {prefix + name!r}: missing')
    try:
        return cls(**kwargs)
    except FieldError as exc:
        raise ProfileError(f'key {prefix + exc.field!r}: {exc.reason}') from None


def profile_from_dict(raw: Mapping[str, Any], source: str = '<dict>') -> PlantProfile:
    """Validate a merged profile mapping into a :class:`PlantProfile`.

    Raises
    ------
    ProfileError
        Naming the first offending key.
    """
    data = dict(raw)
    data.pop('extends', None)
    try:
        prof = _build(PlantProfile, data, '')
    except ProfileError as exc:
        raise ProfileError(f'profile {source!r}: {exc}') from None
    object.__setattr__(prof, 'source', source)
    object.__setattr__(prof, 'raw', copy.deepcopy(data))
    return prof


def _profiles_dir() -> Any:
    return importlib.resources.files('tse_sim').joinpath('profiles')


def available_profiles() -> list[str]:
    """Names of the packaged profiles."""
    return sorted(p.name[:-5] for p in _profiles_dir().iterdir() if p.name.endswith('.yaml'))


def _is_path(name_or_path: str | Path) -> bool:
    s = str(name_or_path)
    return isinstance(name_or_path, Path) or '/' in s or s.endswith(('.yaml', '.yml'))


def _read_raw(name_or_path: str | Path, seen: tuple[str, ...] = (),
              base_dir: Path | None = None) -> tuple[dict[str, Any], str]:
    if _is_path(name_or_path):
        p = Path(name_or_path)
        if not p.is_absolute() and base_dir is not None:
            p = base_dir / p
        source = str(p)
        try:
            text = p.read_text(encoding='utf-8')
        except OSError as exc:
            raise ProfileError(f'profile {source!r}: cannot read: {exc.strerror}') from None
        here = p.parent
    else:
        name = str(name_or_path)
        res = _profiles_dir().joinpath(f'{name}.yaml')
        source = name
        if not res.is_file():
            raise ProfileError(f'profile {name!r}: no such packaged profile; available: '
                               f'{available_profiles()}')
        text = res.read_text(encoding='utf-8')
        here = None
    if source in seen:
        raise ProfileError(f'profile {source!r}: key \'extends\': cycle {list(seen)}')
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ProfileError(f'profile {source!r}: invalid YAML: {exc}') from None
    if not isinstance(raw, dict):
        raise ProfileError(f'profile {source!r}: top level must be a mapping')
    parent = raw.get('extends')
    if parent is not None:
        if not isinstance(parent, str):
            raise ProfileError(f"profile {source!r}: key 'extends': must be a profile name "
                               f'or path, got {parent!r}')
        base, _ = _read_raw(parent, seen + (source,), here)
        raw = _merge(base, {k: v for k, v in raw.items() if k != 'extends'})
    return raw, source


def load_profile(name_or_path: str | Path = 'thesis_ch6',
                 overrides: Mapping[str, Any] | None = None) -> PlantProfile:
    """Load and validate a plant profile.

    Parameters
    ----------
    name_or_path : str or pathlib.Path
        A packaged profile name (``'thesis_ch6'``, ``'thesis_ch7'``) or a YAML file path.
    overrides : mapping, optional
        Values merged over the file, dotted keys allowed (``{'noise.enabled': False}``).

    Returns
    -------
    PlantProfile

    Raises
    ------
    ProfileError
        Unknown profile, unreadable file, invalid YAML, or a missing/unknown/out-of-range key
        (named in the message).
    """
    raw, source = _read_raw(name_or_path)
    if overrides:
        raw = _merge(raw, _expand(overrides))
    return profile_from_dict(raw, source=source)
