"""The model-mismatch plant set: named plants that differ from the controllers' own models.

The ``thesis_ch6`` profile runs the controller's model coefficients exactly and the
``thesis_ch7`` profile is eq. 7.3 itself with the same memberships, so a controller tested
only there is judged on its own model. :data:`CH6_SET` and :data:`CH7_SET` name plant
variants; each :class:`PlantVariant` builds a fresh plant with :meth:`PlantVariant.build`.

ch. 6 (profile ``thesis_ch6``; every channel g11, g12, g (N -> P_m), g22 at once):

- ``nominal``: the profile as shipped. It keeps the N -> P_m path (eq. 6.6), which the
  thesis controller model ``thesis_ch6`` drops and ``thesis_ch6_coupled`` keeps.
- ``gain_x0.7`` / ``gain_x1.3``: every steady-state gain -30 % / +30 %.
- ``delay_x0.8`` / ``delay_x1.2``: the feed dead times (56 s on T_m, 24 s on P_m) -20 % /
  +20 % (the speed paths have none).
- ``tau_x0.7`` / ``tau_x1.5``: every time constant x0.7 / x1.5 (s -> c s in every
  transfer function: poles, zeros and the inverse responses scale, the gains stay).
- ``tm_up_pm_down`` / ``tm_down_pm_up``: g11's gain +30 % and g22's -30 %, and the
  reverse (the gains move apart, so the plant's directions change too).
- ``pm_speed_off``: the N -> P_m path removed (the plant is then the ``thesis_ch6`` model);
  ``pm_speed_x2``: that path twice as strong (a mismatch for ``thesis_ch6_coupled`` and a
  larger one for ``thesis_ch6``).

ch. 7 (profile ``thesis_ch7``, eq. 7.3 with Table 7.1's local models, and
:class:`tse_sim.hammerstein_plant.HammersteinPlant`):

- ``eq73``: the profile as shipped (the controllers' own model).
- ``eq73_gain_x0.7`` / ``eq73_gain_x1.3``: the three local gains -30 % / +30 % (gamma; the
  centre temperatures stay).
- ``eq73_tau_x0.7`` / ``eq73_tau_x1.5``: the three local time constants x0.7 / x1.5 at the
  same gains (beta and gamma changed together).
- There is no dead-time variant of eq. 7.3: its T_m(N) path has none (the q^-1 of eq. 7.5 is
  the 4 s hold, converted to a pure first order), and the profile has no field for one.
- ``hammerstein``: the Hammerstein plant fitted to Table 7.1 (no centre temperatures, no
  memberships), dead time 0; ``hammerstein_dead4``: the same with a 4 s dead time (one
  controller sample); ``hammerstein_dead4_x0.8`` / ``hammerstein_dead4_x1.2``: 3.2 s and
  4.8 s (the ch. 7 ±20 % dead-time variants, on the plant that has a dead time);
  ``hammerstein_gain_x1.3``: its gains +30 %.

:func:`ch6_overrides` and :func:`ch7_overrides` build the profile overrides of any scaling
(tests use a drastically wrong gain this way).
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from tse_sim.hammerstein_plant import HammersteinPlant, HammersteinSettings
from tse_sim.plant import ExtruderPlant
from tse_sim.profile import PlantProfile, load_profile

__all__ = ['PlantVariant', 'CH6_SET', 'CH7_SET', 'ch6_overrides', 'ch7_overrides',
           'hammerstein_variant', 'variant', 'scale_time', 'CH6_CHANNELS']

#: The four transfer-function channels of the ch. 6 profile (dotted profile keys).
CH6_CHANNELS = ('melt_temperature.speed', 'melt_temperature.feed', 'melt_pressure.speed',
                'melt_pressure.feed')
_DELAY_QUANTUM_S = 0.1      # the plant step: dead times must be multiples of it


def scale_time(num: tuple[float, ...], den: tuple[float, ...], factor: float
               ) -> tuple[list[float], list[float]]:
    """G(s) -> G(factor s): every time constant times ``factor``, the same steady gain.

    Coefficients in descending powers of s; the result is normalised to a monic den.

    .. math:: G_c(s) = \\frac{\\sum_k b_k (c s)^k}{\\sum_k a_k (c s)^k}
    """
    if not (math.isfinite(factor) and factor > 0.0):
        raise ValueError(f'factor: must be finite and > 0, got {factor!r}')
    nb, na = len(num) - 1, len(den) - 1
    b = [c * factor ** (nb - i) for i, c in enumerate(num)]
    a = [c * factor ** (na - i) for i, c in enumerate(den)]
    return [c / a[0] for c in b], [c / a[0] for c in a]


def _channel(profile: PlantProfile, key: str):
    group, name = key.split('.')
    return getattr(getattr(profile, group), name)


def ch6_overrides(gain: float = 1.0, delay: float = 1.0, tau: float = 1.0,
                  pm_speed: float = 1.0, tm_speed_gain: float = 1.0,
                  pm_feed_gain: float = 1.0, base: str = 'thesis_ch6') -> dict[str, Any]:
    """Profile overrides of ``base`` with every channel's gain times ``gain``, its dead time
    times ``delay`` (rounded to the 0.1 s plant step), its time constants times ``tau``; the
    N -> P_m channel's gain times ``pm_speed`` as well (0 removes it), g11's times
    ``tm_speed_gain`` and g22's times ``pm_feed_gain``."""
    prof = load_profile(base)
    extra = {'melt_temperature.speed': tm_speed_gain, 'melt_pressure.speed': pm_speed,
             'melt_pressure.feed': pm_feed_gain}
    out: dict[str, Any] = {}
    for key in CH6_CHANNELS:
        ch = _channel(prof, key)
        num, den = scale_time(ch.num, ch.den, tau)
        k = gain * extra.get(key, 1.0)
        num = [c * k for c in num]
        if k == 0.0:
            num = [0.0]
        out[f'{key}.num'] = num
        out[f'{key}.den'] = den
        if ch.delay_s:
            out[f'{key}.delay_s'] = round(round(ch.delay_s * delay / _DELAY_QUANTUM_S)
                                          * _DELAY_QUANTUM_S, 6)
    return out


def ch7_overrides(gain: float = 1.0, tau: float = 1.0, base: str = 'thesis_ch7'
                  ) -> dict[str, Any]:
    """Profile overrides of ``base``: the local models' static gains times ``gain`` and
    their time constants times ``tau`` (eq. 7.5 at the same sample time:
    beta' = -(-beta)^(1/tau), gamma' = gain K (1 + beta'))."""
    mm = load_profile(base).melt_temperature.multimodel
    if mm is None:
        raise ValueError(f'base: profile {base!r} has no multimodel T_m')
    if not (tau > 0.0 and math.isfinite(gain)):
        raise ValueError(f'gain and tau: need finite gain and tau > 0, got {gain!r}, {tau!r}')
    beta = [-((-b) ** (1.0 / tau)) for b in mm.beta]
    gamma = [gain * k * (1.0 + b) for k, b in zip(mm.gains, beta)]
    return {'melt_temperature.multimodel.beta': beta,
            'melt_temperature.multimodel.gamma': gamma}


@dataclass(frozen=True)
class PlantVariant:
    """One plant of the set.

    Attributes
    ----------
    name : str
        Short name (table rows).
    chapter : int
        6 or 7: which controllers it is for.
    description : str
        What it changes, in words.
    profile : str
        Base profile for a profile plant (``ExtruderPlant``).
    overrides : mapping
        Dotted profile overrides (empty: the profile as shipped).
    factory : callable or None
        ``factory(seed, dt_s) -> plant`` for a plant that is not a profile (then ``profile``
        and ``overrides`` are unused).
    kind : str
        ``'eq73'``, ``'ch6'`` or ``'hammerstein'``: what the scenario must adapt to.
    """

    name: str
    chapter: int
    description: str
    profile: str = 'thesis_ch6'
    overrides: Mapping[str, Any] = field(default_factory=dict)
    factory: Callable[[int, float], Any] | None = None
    kind: str = 'ch6'

    def build(self, seed: int = 0, dt_s: float = 0.1,
              extra_overrides: Mapping[str, Any] | None = None) -> Any:
        """A fresh plant (reset by the runner). ``extra_overrides`` (e.g. noise off) apply to
        a profile plant only."""
        if self.factory is not None:
            return self.factory(seed, dt_s)
        ov = {**self.overrides, **(extra_overrides or {})}
        return ExtruderPlant(load_profile(self.profile, overrides=ov), seed=seed, dt_s=dt_s)


def hammerstein_variant(name: str, description: str, dead_time_s: float = 0.0,
                        gain: float = 1.0, tau: float = 1.0) -> PlantVariant:
    """A Hammerstein plant fitted to Table 7.1, dead time ``dead_time_s`` at every speed, its
    gains times ``gain`` and time constants times ``tau``."""
    base = HammersteinSettings()
    settings = replace(base, dead_times_s=(float(dead_time_s),) * len(base.speeds_rpm),
                       gains_c_per_rpm=tuple(gain * k for k in base.gains_c_per_rpm),
                       time_constants_s=tuple(tau * t for t in base.time_constants_s))

    def factory(seed: int, dt_s: float) -> HammersteinPlant:
        return HammersteinPlant(settings, seed=seed, dt_s=dt_s)

    return PlantVariant(name, 7, description, profile='', factory=factory, kind='hammerstein')


def _ch6(name: str, description: str, **scale: float) -> PlantVariant:
    return PlantVariant(name, 6, description, 'thesis_ch6', ch6_overrides(**scale))


def _ch7(name: str, description: str, **scale: float) -> PlantVariant:
    return PlantVariant(name, 7, description, 'thesis_ch7',
                        ch7_overrides(**scale) if scale else {}, kind='eq73')


CH6_SET: tuple[PlantVariant, ...] = (
    PlantVariant('nominal', 6, 'thesis_ch6 as shipped (with the N -> P_m path)'),
    _ch6('gain_x0.7', 'every gain -30 %', gain=0.7),
    _ch6('gain_x1.3', 'every gain +30 %', gain=1.3),
    _ch6('delay_x0.8', 'feed dead times -20 % (44.8 s on T_m, 19.2 s on P_m)', delay=0.8),
    _ch6('delay_x1.2', 'feed dead times +20 % (67.2 s on T_m, 28.8 s on P_m)', delay=1.2),
    _ch6('tau_x0.7', 'every time constant x0.7', tau=0.7),
    _ch6('tau_x1.5', 'every time constant x1.5', tau=1.5),
    _ch6('tm_up_pm_down', 'g11 (N -> T_m) gain +30 %, g22 (F -> P_m) gain -30 %',
         tm_speed_gain=1.3, pm_feed_gain=0.7),
    _ch6('tm_down_pm_up', 'g11 (N -> T_m) gain -30 %, g22 (F -> P_m) gain +30 %',
         tm_speed_gain=0.7, pm_feed_gain=1.3),
    _ch6('pm_speed_off', 'no N -> P_m path (the thesis_ch6 controller model)', pm_speed=0.0),
    _ch6('pm_speed_x2', 'N -> P_m path twice as strong', pm_speed=2.0),
)

CH7_SET: tuple[PlantVariant, ...] = (
    _ch7('eq73', 'thesis_ch7 as shipped: eq. 7.3, Table 7.1, triangular memberships'),
    _ch7('eq73_gain_x0.7', 'eq. 7.3, local gains -30 %', gain=0.7),
    _ch7('eq73_gain_x1.3', 'eq. 7.3, local gains +30 %', gain=1.3),
    _ch7('eq73_tau_x0.7', 'eq. 7.3, local time constants x0.7', tau=0.7),
    _ch7('eq73_tau_x1.5', 'eq. 7.3, local time constants x1.5', tau=1.5),
    hammerstein_variant('hammerstein', 'Hammerstein fitted to Table 7.1 (gain and tau '
                        'quadratic in N), no dead time'),
    hammerstein_variant('hammerstein_dead4_x0.8', 'Hammerstein, dead time 3.2 s',
                        dead_time_s=3.2),
    hammerstein_variant('hammerstein_dead4', 'Hammerstein, dead time 4 s', dead_time_s=4.0),
    hammerstein_variant('hammerstein_dead4_x1.2', 'Hammerstein, dead time 4.8 s',
                        dead_time_s=4.8),
    hammerstein_variant('hammerstein_gain_x1.3', 'Hammerstein, gains +30 %', gain=1.3),
)


def variant(name: str) -> PlantVariant:
    """The variant ``name`` of either set (``ValueError`` naming the choices otherwise)."""
    for v in (*CH6_SET, *CH7_SET):
        if v.name == name:
            return v
    raise ValueError(f'name: no plant variant {name!r}; choose from '
                     f'{[v.name for v in (*CH6_SET, *CH7_SET)]}')
