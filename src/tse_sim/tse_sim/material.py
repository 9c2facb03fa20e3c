"""The material layer of the simulated extruder: HDPE1/HDPE2 blends, melt index, viscosity.

Plain Python (no ROS).  Two concepts of one material model:

- :class:`MaterialModel` (static): the blend's melt index and viscosity at the extruder's shear
  rate (48 s^-1) as functions of the HDPE1 mass fraction ``w``, and the offsets the blend puts
  on the die signals relative to the blend the dynamic model was identified on (the reference,
  pure HDPE1 for ``thesis_ch6``).
- :class:`MassResidence` (dynamic): the residence-time distribution between the feed throat
  and the die, in mass coordinates, that carries the fed blend to the die.

Mixing rule (:func:`blend_melt_index`)
    ``'log_additive'`` (default): :math:`\\ln MI = w \\ln MI_1 + (1 - w) \\ln MI_2`.  The usual
    rule for miscible polyethylene blends: the melt index is a flow rate at fixed stress, i.e.
    an inverse viscosity, and the zero-shear viscosity of miscible linear PE blends follows a
    log-additive (Arrhenius-type) mixing rule, so ln MI mixes linearly in the mass fraction.
    HDPE1 (MI 4.9) and HDPE2 (MI 1.2) give 1.83 g/10 min at 30 % HDPE1, 2.42 at 50 %, 3.21 at
    70 %.  ``'linear'`` (:math:`MI = w MI_1 + (1 - w) MI_2`) is kept for sensitivity studies; it
    overestimates the MI of PE blends.

Viscosity law (:func:`fit_viscosity_law`)
    :math:`\\eta = K\\, MI^{-k}`, fitted by least squares on the logs to the blend points of the
    thesis (1570, 1270, 1155 Pa*s at 30, 50, 70 % HDPE1, at 48 s^-1), extrapolated outside
    them (to pure HDPE1 and pure HDPE2).

Effects on the die signals (:meth:`MaterialModel.steady_offsets`), with
:math:`\\lambda = \\ln(\\eta / \\eta_{ref})`:

.. math::
    \\Delta T_m = s_T \\lambda, \\qquad
    \\Delta P_m = \\bar P_m \\left(e^{\\beta \\lambda} - 1\\right), \\qquad
    \\Delta \\tau = s_\\tau \\lambda

(assumptions, values in the profile: more viscous melt, more viscous heating, higher T_m; die
pressure proportional to ``eta^beta`` at a fixed rate; torque sensitivity 0 by default since
the thesis found no usable torque-MI correlation).  Only the level moves: the identified local
gains of the dynamic model are kept.  The location A/B pressure noise scales by
:math:`(1 + k_n w) / (1 + k_n w_{ref})` (the thesis: their variability grows with HDPE1).
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from tse_sim.profile import MaterialSpec

__all__ = ['MIXING_RULES', 'MassResidence', 'MaterialModel', 'MaterialOffsets',
           'blend_melt_index', 'fit_viscosity_law', 'offsets_table']

#: Accepted values of the profile key ``material.mixing_rule``.
MIXING_RULES = ('log_additive', 'linear')


def _fraction(name: str, w: float) -> float:
    if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= w <= 1.0:
        raise ValueError(f'{name} must be a number in [0, 1], got {w!r}')
    return float(w)


def blend_melt_index(w: float, mi1: float, mi2: float, rule: str = 'log_additive') -> float:
    """Melt index of a blend of two resins.

    Parameters
    ----------
    w : float
        Mass fraction of resin 1 (HDPE1), in [0, 1].
    mi1, mi2 : float
        Melt indices of resin 1 and resin 2, g/10 min, > 0.
    rule : {'log_additive', 'linear'}
        Mixing rule (module docstring).

    Returns
    -------
    float
        Melt index of the blend, g/10 min.

    Raises
    ------
    ValueError
        ``w`` outside [0, 1], a melt index that is not > 0, or an unknown rule.
    """
    w = _fraction('w', w)
    for name, v in (('mi1', mi1), ('mi2', mi2)):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                math.isfinite(v) and v > 0.0):
            raise ValueError(f'{name} must be a melt index > 0 g/10 min, got {v!r}')
    if rule == 'log_additive':
        return math.exp(w * math.log(mi1) + (1.0 - w) * math.log(mi2))
    if rule == 'linear':
        return w * mi1 + (1.0 - w) * mi2
    raise ValueError(f'rule must be one of {list(MIXING_RULES)}, got {rule!r}')


def fit_viscosity_law(melt_index: Sequence[float],
                      viscosity_pa_s: Sequence[float]) -> tuple[float, float]:
    """Fit :math:`\\eta = K\\, MI^{-k}` by least squares on the logs.

    .. math:: \\ln \\eta_i = \\ln K - k \\ln MI_i + e_i, \\qquad \\min \\sum e_i^2

    Parameters
    ----------
    melt_index : sequence of float, shape (n,)
        Melt indices of the points, g/10 min, > 0, at least two distinct.
    viscosity_pa_s : sequence of float, shape (n,)
        Viscosities of the points, Pa*s, > 0.

    Returns
    -------
    K : float
        Coefficient, Pa*s at MI = 1 g/10 min.
    k : float
        Exponent (> 0 when viscosity falls as MI rises).

    Raises
    ------
    ValueError
        Fewer than two points, lengths that differ, values that are not > 0, or melt indices
        that are all equal (no slope to fit).
    """
    mi = [float(v) for v in melt_index]
    eta = [float(v) for v in viscosity_pa_s]
    if len(mi) != len(eta) or len(mi) < 2:
        raise ValueError(f'need at least 2 (melt index, viscosity) points of equal length, got '
                         f'{len(mi)} and {len(eta)}')
    for name, seq in (('melt_index', mi), ('viscosity_pa_s', eta)):
        if not all(math.isfinite(v) and v > 0.0 for v in seq):
            raise ValueError(f'{name} must all be > 0, got {seq!r}')
    x = [math.log(v) for v in mi]
    y = [math.log(v) for v in eta]
    xm = sum(x) / len(x)
    ym = sum(y) / len(y)
    sxx = sum((a - xm) ** 2 for a in x)
    if sxx <= 1e-24:
        raise ValueError(f'melt indices must not all be equal, got {mi!r}')
    slope = sum((a - xm) * (b - ym) for a, b in zip(x, y)) / sxx
    return math.exp(ym - slope * xm), -slope


@dataclass(frozen=True)
class MaterialOffsets:
    """Steady state of one blend relative to the reference blend.

    Attributes
    ----------
    blend_fraction : float
        HDPE1 mass fraction w.
    melt_index_g_10min : float
        Melt index of the blend, g/10 min.
    viscosity_pa_s : float
        Viscosity at 48 s^-1, Pa*s.
    log_viscosity_ratio : float
        :math:`\\lambda = \\ln(\\eta / \\eta_{ref})`.
    die_melt_temperature_c : float
        Steady die T_m offset, degC.
    die_melt_pressure_psi : float
        Steady die P_m offset, psi.
    zone_a_melt_temperature_c : float
        Steady location-A T_m offset (the die offset through its static gain), degC.
    torque_nm : float
        Steady torque offset, N*m.
    location_noise_scale : float
        Factor on the location A/B pressure noise (white and ripple).
    """

    blend_fraction: float
    melt_index_g_10min: float
    viscosity_pa_s: float
    log_viscosity_ratio: float
    die_melt_temperature_c: float
    die_melt_pressure_psi: float
    zone_a_melt_temperature_c: float
    torque_nm: float
    location_noise_scale: float


class MaterialModel:
    """Static blend model: melt index, viscosity and die-signal offsets of a blend.

    Parameters
    ----------
    spec : tse_sim.profile.MaterialSpec
        The profile's ``material`` section.
    die_melt_pressure_psi : float
        Nominal die melt pressure :math:`\\bar P_m` (the level the pressure offset scales), psi.
    zone_a_temperature_gain : float
        Static gain of the location-A T_m on the die T_m deviation (for
        :attr:`MaterialOffsets.zone_a_melt_temperature_c`).

    Notes
    -----
    Every method is a pure function of ``w``; the plant evaluates :meth:`log_melt_index`
    with the same expression for the reference and the current blend, so at the reference
    blend every offset is exactly 0 (the plant's output is then bit-identical to a plant
    without a material section).
    """

    def __init__(self, spec: MaterialSpec, die_melt_pressure_psi: float,
                 zone_a_temperature_gain: float = 0.0) -> None:
        if not math.isfinite(die_melt_pressure_psi):
            raise ValueError(f'die_melt_pressure_psi must be finite, got '
                             f'{die_melt_pressure_psi!r}')
        self.spec = spec
        self._mi1 = spec.hdpe1_melt_index_g_10min
        self._mi2 = spec.hdpe2_melt_index_g_10min
        self._rule = spec.mixing_rule
        self._l1 = math.log(self._mi1)
        self._l2 = math.log(self._mi2)
        pts = spec.viscosity
        k_coef, k_exp = fit_viscosity_law(
            [self.melt_index_of(w) for w in pts.blend_fraction], pts.viscosity_pa_s)
        self._lnk = math.log(k_coef)
        self._k = k_exp
        self._p0 = float(die_melt_pressure_psi)
        self._gain_a = float(zone_a_temperature_gain)
        eff = spec.effects
        self._s_t = eff.melt_temperature_c_per_ln_viscosity
        self._beta = eff.melt_pressure_viscosity_exponent
        self._s_tq = eff.torque_nm_per_ln_viscosity
        self._kn = eff.location_noise_gain
        self._w_ref = spec.reference_blend_fraction
        self._lmi_ref = self.log_melt_index(self._w_ref)

    # ---------------------------------------------------------------- properties
    @property
    def viscosity_coefficient_pa_s(self) -> float:
        """K of :math:`\\eta = K MI^{-k}`, Pa*s."""
        return math.exp(self._lnk)

    @property
    def viscosity_exponent(self) -> float:
        """k of :math:`\\eta = K MI^{-k}`."""
        return self._k

    @property
    def reference_blend_fraction(self) -> float:
        """The blend the dynamic model was identified on (offsets 0), HDPE1 mass fraction."""
        return self._w_ref

    @property
    def reference_melt_index(self) -> float:
        """Melt index of the reference blend, g/10 min."""
        return math.exp(self._lmi_ref)

    @property
    def reference_viscosity_pa_s(self) -> float:
        """Viscosity of the reference blend at 48 s^-1, Pa*s."""
        return self.viscosity_of(self._w_ref)

    # ---------------------------------------------------------------- blend -> properties
    def log_melt_index(self, w: float) -> float:
        """ln MI of blend ``w`` (no argument check: the plant's fast path)."""
        if self._rule == 'log_additive':
            return w * self._l1 + (1.0 - w) * self._l2
        return math.log(w * self._mi1 + (1.0 - w) * self._mi2)

    def melt_index_of(self, w: float) -> float:
        """Melt index of blend ``w`` (HDPE1 mass fraction in [0, 1]), g/10 min."""
        return math.exp(self.log_melt_index(_fraction('w', w)))

    def viscosity_of(self, w: float) -> float:
        """Viscosity of blend ``w`` at 48 s^-1, Pa*s."""
        return math.exp(self._lnk - self._k * self.log_melt_index(_fraction('w', w)))

    def viscosity_of_melt_index(self, melt_index: float) -> float:
        """Viscosity at 48 s^-1 of a melt with melt index ``melt_index`` (> 0), Pa*s."""
        if not (math.isfinite(melt_index) and melt_index > 0.0):
            raise ValueError(f'melt_index must be > 0, got {melt_index!r}')
        return math.exp(self._lnk - self._k * math.log(melt_index))

    def blend_of_melt_index(self, melt_index: float) -> float:
        """The HDPE1 fraction whose melt index is ``melt_index`` (clamped to [0, 1])."""
        if not (math.isfinite(melt_index) and melt_index > 0.0):
            raise ValueError(f'melt_index must be > 0, got {melt_index!r}')
        if self._rule == 'log_additive':
            w = (math.log(melt_index) - self._l2) / (self._l1 - self._l2)
        else:
            w = (melt_index - self._mi2) / (self._mi1 - self._mi2)
        return min(max(w, 0.0), 1.0)

    def log_viscosity_ratio_of_log_mi(self, log_mi: float) -> float:
        """:math:`\\lambda = \\ln(\\eta/\\eta_{ref}) = -k (\\ln MI - \\ln MI_{ref})`."""
        return -self._k * (log_mi - self._lmi_ref)

    def die_state(self, w: float) -> tuple[float, float, float, float, float]:
        """(MI g/10 min, viscosity Pa*s, dT_m degC, dP_m psi, dtau N*m) of blend ``w``.

        The plant's per-step path: no argument check; exactly 0 offsets at the reference.
        """
        if self._rule == 'log_additive':
            lmi = w * self._l1 + (1.0 - w) * self._l2
        else:
            lmi = math.log(w * self._mi1 + (1.0 - w) * self._mi2)
        lam = -self._k * (lmi - self._lmi_ref)
        return (math.exp(lmi), math.exp(self._lnk - self._k * lmi), self._s_t * lam,
                self._p0 * (math.exp(self._beta * lam) - 1.0), self._s_tq * lam)

    def offsets_of_log_mi(self, log_mi: float) -> tuple[float, float, float, float]:
        """(viscosity Pa*s, die dT_m degC, die dP_m psi, torque dtau N*m) of a melt (fast path)."""
        lam = -self._k * (log_mi - self._lmi_ref)
        return (math.exp(self._lnk - self._k * log_mi), self._s_t * lam,
                self._p0 * (math.exp(self._beta * lam) - 1.0), self._s_tq * lam)

    def location_noise_scale(self, w: float) -> float:
        """Factor :math:`(1 + k_n w)/(1 + k_n w_{ref})` on the location A/B pressure noise."""
        return (1.0 + self._kn * w) / (1.0 + self._kn * self._w_ref)

    def steady_offsets(self, w: float) -> MaterialOffsets:
        """Steady state of blend ``w`` relative to the reference blend.

        Raises
        ------
        ValueError
            ``w`` outside [0, 1].
        """
        w = _fraction('w', w)
        lmi = self.log_melt_index(w)
        eta, d_t, d_p, d_tq = self.offsets_of_log_mi(lmi)
        # + 0.0 turns the -0.0 of the reference blend into 0.0 (for printing).
        return MaterialOffsets(
            blend_fraction=w, melt_index_g_10min=math.exp(lmi), viscosity_pa_s=eta,
            log_viscosity_ratio=self.log_viscosity_ratio_of_log_mi(lmi) + 0.0,
            die_melt_temperature_c=d_t + 0.0, die_melt_pressure_psi=d_p + 0.0,
            zone_a_melt_temperature_c=self._gain_a * d_t + 0.0, torque_nm=d_tq + 0.0,
            location_noise_scale=self.location_noise_scale(w))


class MassResidence:
    """Residence-time distribution feed throat -> die, in mass coordinates.

    A plug-flow hold-up of ``plug_mass_kg`` followed by two equal well-mixed hold-ups of
    ``mixed_mass_kg`` each.  Material advances by the mass fed, not by time, so the dead time
    and the lags scale with 1/throughput and a stopped feeder stops the material.  At a
    constant feed :math:`F` (kg/h) it is a dead time :math:`3600 M_d / F` followed by two lags
    :math:`3600 M_m / F`, i.e. the transport delay plus two lags of the polypropylene event.

    Parameters
    ----------
    plug_mass_kg : float
        Plug-flow hold-up :math:`M_d = F_0 \\theta / 3600`, kg, >= 0.
    mixed_mass_kg : float
        Each well-mixed hold-up :math:`M_m = F_0 (\\bar t - \\theta) / 7200`, kg, > 0.
    parcel_kg : float
        Mass of the parcels the plug is initially split into (the mass fed per step at the
        nominal feed), kg, > 0: at that feed the plug is an exact sample delay.

    Notes
    -----
    Each well-mixed hold-up advances exactly for a step of mass :math:`\\Delta m`:
    :math:`w \\leftarrow w + (1 - e^{-\\Delta m / M_m})(w_{in} - w)`.  Written as an increment,
    a hold-up fed with its own content stays bit-exact; one within :data:`SNAP` of its inflow
    takes the inflow's value, so that a blend change settles exactly.  Once every hold-up holds
    the same blend and that blend is fed, :meth:`step` returns at once (the plant's fast path).
    """

    #: A well-mixed hold-up within this of its inflow takes the inflow's value.
    SNAP = 1e-12

    def __init__(self, plug_mass_kg: float, mixed_mass_kg: float, parcel_kg: float) -> None:
        for name, v, lo in (('plug_mass_kg', plug_mass_kg, 0.0),
                            ('mixed_mass_kg', mixed_mass_kg, None),
                            ('parcel_kg', parcel_kg, None)):
            if not math.isfinite(v) or (v < 0.0 if lo is not None else v <= 0.0):
                raise ValueError(f'{name} must be {">= 0" if lo is not None else "> 0"} kg, '
                                 f'got {v!r}')
        self.plug_mass_kg = float(plug_mass_kg)
        self.mixed_mass_kg = float(mixed_mass_kg)
        self.parcel_kg = float(parcel_kg)
        self._plug: deque[list[float]] = deque()
        self._w_plug = 0.0
        self._w1 = 0.0
        self._w2 = 0.0
        self._last_dm = -1.0
        self._a = 0.0
        self._settled = True       # every hold-up holds _w2
        self._last_in = 0.0        # last blend fed, and the mass fed of it since it changed
        self._fresh_kg = 0.0

    @classmethod
    def from_times(cls, transport_delay_s: float, mean_residence_s: float,
                   feed_rate_kg_h: float, dt_s: float) -> MassResidence:
        """Build from a dead time and a mean residence time at the feed ``feed_rate_kg_h``.

        Raises
        ------
        ValueError
            Non-positive feed or step, a negative delay, or a mean residence not above it.
        """
        if not (math.isfinite(feed_rate_kg_h) and feed_rate_kg_h > 0.0):
            raise ValueError(f'feed_rate_kg_h must be > 0, got {feed_rate_kg_h!r}')
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f'dt_s must be > 0, got {dt_s!r}')
        if not (math.isfinite(transport_delay_s) and transport_delay_s >= 0.0):
            raise ValueError(f'transport_delay_s must be >= 0, got {transport_delay_s!r}')
        if not (math.isfinite(mean_residence_s) and mean_residence_s > transport_delay_s):
            raise ValueError(f'mean_residence_s must be > transport_delay_s, got '
                             f'{mean_residence_s!r}')
        f = feed_rate_kg_h / 3600.0
        return cls(f * transport_delay_s, 0.5 * f * (mean_residence_s - transport_delay_s),
                   f * dt_s)

    def reset(self, w0: float) -> None:
        """Fill every hold-up with blend ``w0`` (steady state)."""
        w0 = float(w0)
        self._plug.clear()
        m = self.plug_mass_kg
        n = int(round(m / self.parcel_kg))
        if n >= 1:
            self._plug.extend([self.parcel_kg, w0] for _ in range(n - 1))
            self._plug.append([m - (n - 1) * self.parcel_kg, w0])
        elif m > 0.0:
            self._plug.append([m, w0])
        self._w_plug = self._w1 = self._w2 = w0
        self._settled = True
        self._last_in = w0
        self._fresh_kg = math.inf

    @property
    def settled(self) -> bool:
        """True when the whole extruder holds one blend (:attr:`outlet`)."""
        return self._settled

    @property
    def plug_outlet(self) -> float:
        """Blend leaving the plug-flow hold-up."""
        return self._w_plug

    @property
    def middle(self) -> float:
        """Blend leaving the first well-mixed hold-up (the kneading block, locations A/B)."""
        return self._w1

    @property
    def outlet(self) -> float:
        """Blend at the die (leaving the second well-mixed hold-up)."""
        return self._w2

    def step(self, w_in: float, mass_kg: float) -> float:
        """Feed ``mass_kg`` (>= 0) of blend ``w_in``; return the blend at the die."""
        if mass_kg <= 0.0 or (self._settled and w_in == self._w2):
            return self._w2
        self._settled = False
        if w_in == self._last_in:
            self._fresh_kg += mass_kg
        else:
            self._last_in = w_in
            self._fresh_kg = mass_kg
        plug = self._plug
        if plug:
            plug.append([mass_kg, w_in])
            need = mass_kg
            tol = 1e-9 * mass_kg
            taken = 0.0
            w = 0.0
            while need > tol and plug:
                head = plug[0]
                m = head[0]
                if m <= need + tol:
                    plug.popleft()
                    dm = m
                else:
                    head[0] = m - need
                    dm = need
                need -= dm
                if taken == 0.0:
                    w = head[1]
                    taken = dm
                else:
                    taken += dm
                    w += (dm / taken) * (head[1] - w)
            self._w_plug = w
        else:
            self._w_plug = w_in
        if mass_kg != self._last_dm:
            self._last_dm = mass_kg
            self._a = 1.0 - math.exp(-mass_kg / self.mixed_mass_kg)
        a = self._a
        wp = self._w_plug
        w1 = self._w1 + a * (wp - self._w1)
        if abs(wp - w1) < self.SNAP:
            w1 = wp
        w2 = self._w2 + a * (w1 - self._w2)
        if abs(w1 - w2) < self.SNAP:
            w2 = w1
        self._w1 = w1
        self._w2 = w2
        if (w2 == w_in and w1 == w_in and wp == w_in
                and self._fresh_kg > self.plug_mass_kg + mass_kg):
            self._settled = True
        return w2


def offsets_table(model: MaterialModel,
                  fractions: Sequence[float] = (0.0, 0.3, 0.5, 0.7, 1.0)) -> str:
    """The steady offsets of ``fractions`` as a plain-text table (for reports and logs)."""
    rows = [f'{"w":>5} {"MI g/10min":>11} {"eta Pa*s":>9} {"dTm die C":>10} '
            f'{"dPm die psi":>12} {"dTm A C":>8} {"dtorque Nm":>11} {"A/B noise x":>12}']
    for w in fractions:
        o = model.steady_offsets(w)
        rows.append(f'{o.blend_fraction:5.2f} {o.melt_index_g_10min:11.3f} '
                    f'{o.viscosity_pa_s:9.1f} {o.die_melt_temperature_c:10.3f} '
                    f'{o.die_melt_pressure_psi:12.2f} {o.zone_a_melt_temperature_c:8.3f} '
                    f'{o.torque_nm:11.3f} {o.location_noise_scale:12.3f}')
    return '\n'.join(rows)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m tse_sim.material [profile]``: print the blend model and its offsets."""
    import sys

    from tse_sim.profile import load_profile
    args = list(sys.argv[1:] if argv is None else argv)
    prof = load_profile(args[0] if args else 'thesis_ch6')
    if prof.material is None:
        print(f'profile {prof.name}: no material section')
        return 1
    model = MaterialModel(prof.material, prof.nominal.die_melt_pressure_psi,
                          prof.location_a.melt_temperature.gain
                          if prof.location_a.melt_temperature is not None else 0.0)
    print(f'profile {prof.name}: {prof.material.mixing_rule} MI, eta = '
          f'{model.viscosity_coefficient_pa_s:.1f} * MI^-{model.viscosity_exponent:.4f} Pa*s, '
          f'reference w = {model.reference_blend_fraction:g}')
    print(offsets_table(model))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
