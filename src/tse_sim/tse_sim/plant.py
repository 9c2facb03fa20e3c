"""The simulated ZSK-25 twin screw extruder: nonlinear grey-box plant of the thesis.

Plain Python (no ROS).  :class:`ExtruderPlant` integrates, at a fixed internal step
(default 0.1 s = the 10 Hz sensor rate), the model built from a :class:`PlantProfile`:

.. math::
    T_m &= \\bar T_m + g_{11}(s)\\, u_1 + g_{12}(s) e^{-56 s} F' + d_T \\\\
    P_m &= \\bar P_m + g(s)\\, u_2 + g_{22}(s) e^{-24 s} F' + d_P

with :math:`u_1 = N^{1.8} - 140^{1.8}`, :math:`u_2 = N^{-0.2} - 140^{-0.2}`,
:math:`F' = F - 6` (thesis eq. 4.1-4.7 transforms, eq. 6.5-6.8 transfer functions; the
N -> P_m path g is kept although the MPC ignores it).  ``thesis_ch7`` replaces the
:math:`g_{11}` path with the blended local models of eq. 7.3-7.5.  Around that core:

- drive: actual speed = command + offset (default +1 rpm, the thesis's one-way DAC path),
  first-order lag and rate limit (default 10 rpm/s), clamp to the profile range; a torque
  above ``trip_fraction`` x rated (115 % of 2 x 82 N*m) trips it: the screw ramps to 0 at the
  rate limit, the feeder stops (interlock), the trip is logged and counted;
- feeder: first-order lag to the set-point; it delivers ``bulk_density factor`` x its
  response (the reported feed rate does not see the factor); it can stall;
- location A/B signals: static gain + lag on the die deviations, much noisier;
- torque: fill x viscosity x shear, ~ F N^-0.2, plus die-pressure and melt-temperature terms;
- below the low end of ``model_speed_range_rpm`` (20 rpm) the screw is taken as at rest:
  torque and pressures scale down to 0 with N, melt temperatures relax to the barrel's
  (the transforms' N is clamped to that range, N^-0.2 diverging at 0);
- five barrel zones under local PI (:mod:`tse_sim.barrel`), zone 4 oscillates above 200 rpm;
- noise and disturbances (:mod:`tse_sim.disturbances`): P_m white noise (~ +-10 psi peak
  with ripple and surging), ripple at N/60 Hz, surging 1-15 cycles/min, hour-scale wander,
  T_m heat-loss drift (-0.5 degC/h), pressure spikes while N moves fast;
- run-time events (:mod:`tse_sim.events`);
- material (optional profile section ``material``, :mod:`tse_sim.material`): the blend
  command (HDPE1 mass fraction) reaches the feed throat through the feeder's lag (plus a small
  ratio noise), travels to the die through a residence-time distribution in mass coordinates,
  and there sets the true melt index and viscosity (:class:`Measurements`) and offsets the die
  T_m and P_m relative to the blend the model was identified on (pure HDPE1); location A
  T_m follows the die T_m as before; location A/B P_m get no material offset but their noise
  grows with the HDPE1 fraction; the torque sees no material effect by default.  Without the
  section the plant behaves as before and the material fields are None.

Bad commands never reach the actuators: a NaN, an infinity or a non-number is ignored (the
previous command is held); a finite value outside the profile range is clamped.  Each is
counted in :attr:`ExtruderPlant.counters` and logged once per episode (per field and reason)
in :attr:`ExtruderPlant.events_log` as kind ``'bad_command'``.

Determinism: every random source has its own generator spawned from
``numpy.random.SeedSequence(seed)``; the same seed gives the same trajectory after every
:meth:`ExtruderPlant.reset`.  The blend ratio noise is spawned after every older source, so
the material section changes no other stream; at the reference blend every output is
bit-identical to that of the same profile without the section.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from tse_sim.barrel import BarrelZones
from tse_sim.disturbances import BandNoise, Ripple, SpeedSpikes, Wander, WhiteNoise
from tse_sim.events import (BulkDensityChange, DieBlockage, DriveFault, EventRecord,
                            EventSchedule, FeederFault, PlantEvent, PolypropyleneAddition,
                            SensorFault, event_detail)
from tse_sim.material import MassResidence, MaterialModel, MaterialOffsets
from tse_sim.profile import N_ZONES, TOPICS, PlantProfile, TransformSpec
from tse_sim.transfer import DeadTime, FirstOrderLag, LtiChannel, delay_samples

__all__ = ['COUNTER_NAMES', 'Commands', 'ExtruderPlant', 'Measurements', 'memberships',
           'measurement_topics']

#: Keys of :attr:`ExtruderPlant.counters`.
COUNTER_NAMES = ('steps', 'rejected_commands_nan', 'rejected_commands_inf',
                 'rejected_commands_invalid', 'clamped_commands', 'drive_trips',
                 'feeder_stalls', 'sensor_faults', 'events_injected')


@dataclass
class Commands:
    """Actuator commands.

    Attributes
    ----------
    screw_speed_rpm : float
        Screw speed command N, rpm.  NaN/inf/non-number: ignored (previous held); outside the
        profile's ``drive.speed_range_rpm``: clamped.
    feed_rate_kg_h : float
        Feed rate set-point F, kg/h.  Same rules with ``feeder.feed_range_kg_h``.
    blend_fraction : float or None
        Blend set-point: HDPE1 mass fraction of the feed, 0-1 (None: the held value is kept).
        Same rules with [0, 1].  Ignored (and logged once) when the profile has no material.
    """

    screw_speed_rpm: float
    feed_rate_kg_h: float
    blend_fraction: float | None = None


@dataclass(frozen=True)
class Measurements:
    """All sensor values at ``time_s`` (units degC, psi, rpm, N*m, kg/h).

    A sensor fault makes a field NaN (``'nan'``), repeats its last value (``'stuck'``) or makes
    it None (``'dropout'``: not published this sample).  The last three fields are None when
    the profile has no material section: ``blend_fraction`` is the HDPE1 mass fraction fed at
    the feed throat (as the feeders measure it); ``melt_index_g_10min`` (g/10 min) and
    ``viscosity_pa_s`` (Pa*s at 48 s^-1) are the true, noise-free values at the die.
    """

    time_s: float
    die_melt_temperature_c: float | None
    die_melt_pressure_psi: float | None
    zone_a_melt_temperature_c: float | None
    zone_a_melt_pressure_psi: float | None
    zone_b_melt_pressure_psi: float | None
    screw_speed_rpm: float | None
    torque_nm: float | None
    feed_rate_kg_h: float | None
    barrel_zone_temperatures_c: tuple[float | None, ...]
    drive_tripped: bool
    blend_fraction: float | None = None
    melt_index_g_10min: float | None = None
    viscosity_pa_s: float | None = None


def measurement_topics(m: Measurements) -> dict[str, float | None]:
    """Map measurements to the topic names of common.md (relative, ``/tse`` namespace).

    Returns
    -------
    dict
        ``{'die/melt_temperature': ..., ..., 'barrel/zone5/temperature': ...}`` in
        :data:`tse_sim.profile.TOPICS` order; None means "not published this sample".
    """
    z = m.barrel_zone_temperatures_c
    return {
        'die/melt_temperature': m.die_melt_temperature_c,
        'die/melt_pressure': m.die_melt_pressure_psi,
        'zone_a/melt_temperature': m.zone_a_melt_temperature_c,
        'zone_a/melt_pressure': m.zone_a_melt_pressure_psi,
        'zone_b/melt_pressure': m.zone_b_melt_pressure_psi,
        'drive/screw_speed': m.screw_speed_rpm,
        'drive/torque': m.torque_nm,
        'feeder/feed_rate': m.feed_rate_kg_h,
        'barrel/zone1/temperature': z[0],
        'barrel/zone2/temperature': z[1],
        'barrel/zone3/temperature': z[2],
        'barrel/zone4/temperature': z[3],
        'barrel/zone5/temperature': z[4],
    }


def memberships(speed_rpm: float, centres: tuple[float, ...]) -> list[float]:
    """Triangular memberships normalised to sum 1 (thesis eq. 7.3-7.4).

    Peaks at ``centres`` (increasing); between two neighbouring centres the weights fall
    linearly; below the first / above the last centre the outer regime has weight 1.

    Returns
    -------
    list of float
        h_i in [0, 1], sum 1.
    """
    n = len(centres)
    h = [0.0] * n
    if speed_rpm <= centres[0]:
        h[0] = 1.0
        return h
    if speed_rpm >= centres[-1]:
        h[-1] = 1.0
        return h
    for j in range(n - 1):
        lo, hi = centres[j], centres[j + 1]
        if speed_rpm <= hi:
            w = (hi - speed_rpm) / (hi - lo)
            h[j] = w
            h[j + 1] = 1.0 - w
            return h
    raise AssertionError('unreachable')  # pragma: no cover


def _deviation(tr: TransformSpec, nominal: float) -> Callable[[float], float]:
    """``x -> f(x) - f(nominal)`` for an input transform (eq. 4.1-4.7 deviations).

    A power transform is evaluated at ``max(x, 1e-3 nominal)`` so that a stopped feeder or
    screw never meets a negative exponent at 0 (speeds are clamped to the model range before).
    """
    if tr.kind == 'identity':
        return lambda x: x - nominal
    e = tr.exponent
    base = nominal ** e
    floor = 1e-3 * nominal
    return lambda x: (x if x > floor else floor) ** e - base


def _number_kind(v: Any) -> str:
    """'ok', 'nan', 'inf' or 'invalid' for a command value."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        return 'invalid'
    if math.isnan(v):
        return 'nan'
    if math.isinf(v):
        return 'inf'
    return 'ok'


class ExtruderPlant:
    """The simulated extruder.

    Parameters
    ----------
    profile : PlantProfile
        From :func:`tse_sim.profile.load_profile`.
    seed : int
        Seed of every random source (>= 0).
    dt_s : float
        Internal step = sample time of the measurements, s, in (0, 1]; every dead time of the
        profile must be a multiple of it.
    noise : bool
        False switches off every noise and disturbance source (events still work), e.g. for
        step-response tests; the same as the profile override ``noise.enabled: false``.

    Raises
    ------
    ValueError
        Bad ``seed`` or ``dt_s``, or a dead time that is not a multiple of ``dt_s``.

    Notes
    -----
    :meth:`reset` (also called by the constructor) puts the plant at steady state at the
    nominal point: actual N = 140 rpm, F = 6 kg/h, T_m and P_m at their nominal values.  The
    held speed command is then 140 - offset, so that the plant stays there until commanded;
    a command of 140 rpm therefore settles at 140 + offset (the thesis's uncorrected offset).
    """

    def __init__(self, profile: PlantProfile, seed: int = 0, dt_s: float = 0.1,
                 *, noise: bool = True) -> None:
        if not isinstance(profile, PlantProfile):
            raise TypeError(f'profile must be a PlantProfile, got {type(profile).__name__}')
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f'seed must be an integer >= 0, got {seed!r}')
        if (isinstance(dt_s, bool) or not isinstance(dt_s, (int, float))
                or not math.isfinite(dt_s) or not 0.0 < dt_s <= 1.0):
            raise ValueError(f'dt_s must be in (0, 1] s, got {dt_s!r}')
        self.profile = profile
        self.seed = int(seed)
        self.dt_s = float(dt_s)
        self.noise_enabled = bool(noise) and profile.noise.enabled
        p = profile
        nom = p.nominal
        self._n0 = nom.screw_speed_rpm
        self._f0 = nom.feed_rate_kg_h
        self._pm0 = nom.die_melt_pressure_psi
        dt = self.dt_s
        mt = p.melt_temperature
        self._multimodel = mt.kind == 'multimodel'
        # Die melt temperature.
        if self._multimodel:
            mm = mt.multimodel
            assert mm is not None
            self._mm_centres = mm.centres_rpm
            self._mm_points = mm.operating_points_c
            self._mm_local = [
                LtiChannel([k / tau], [1.0, 1.0 / tau], dt, 0.0, name=f'regime{i + 1}')
                for i, (k, tau) in enumerate(zip(mm.gains, mm.time_constants_s))]
            self._t_speed = None
        else:
            sp = mt.speed
            assert sp is not None
            self._t_speed = LtiChannel(sp.num, sp.den, dt, sp.delay_s, name='g11')
            self._u_t_speed = _deviation(sp.transform, self._n0)
        self._t_feed = LtiChannel(mt.feed.num, mt.feed.den, dt, mt.feed.delay_s, name='g12')
        self._u_t_feed = _deviation(mt.feed.transform, self._f0)
        mp = p.melt_pressure
        self._p_speed = LtiChannel(mp.speed.num, mp.speed.den, dt, mp.speed.delay_s, name='g')
        self._u_p_speed = _deviation(mp.speed.transform, self._n0)
        self._p_feed = LtiChannel(mp.feed.num, mp.feed.den, dt, mp.feed.delay_s, name='g22')
        self._u_p_feed = _deviation(mp.feed.transform, self._f0)
        self._nlo, self._nhi = p.model_speed_range_rpm
        # Actuators.
        d = p.drive
        self._drive_a = math.exp(-dt / d.time_constant_s) if d.time_constant_s > 0 else 0.0
        self._drive_step = d.rate_limit_rpm_s * dt
        self._speed_offset = d.speed_offset_rpm
        self._nmin, self._nmax = d.speed_range_rpm
        self._trip_nm = d.trip_fraction * d.rated_torque_nm
        fd = p.feeder
        self._feeder = FirstOrderLag(fd.time_constant_s, dt)
        self._fmin, self._fmax = fd.feed_range_kg_h
        # Secondary signals.
        la, lb = p.location_a, p.location_b
        assert la.melt_temperature is not None
        self._a_t = la.melt_temperature
        self._a_p = la.melt_pressure
        self._b_p = lb.melt_pressure
        self._lag_at = FirstOrderLag(self._a_t.time_constant_s, dt)
        self._lag_ap = FirstOrderLag(self._a_p.time_constant_s, dt)
        self._lag_bp = FirstOrderLag(self._b_p.time_constant_s, dt)
        tq = p.torque
        self._tq = tq
        self._fill = FirstOrderLag(tq.fill_time_constant_s, dt)
        # Barrel.
        self._barrel = BarrelZones(p.barrel, self._n0, dt)
        self._coupling = FirstOrderLag(p.barrel.melt_coupling_time_constant_s, dt)
        # Events.
        pp = p.events.polypropylene
        self._pp_delay = DeadTime(delay_samples(pp.transport_delay_s, dt,
                                                'events.polypropylene.transport_delay_s'))
        tau_pp = 0.5 * (pp.residence_time_s - pp.transport_delay_s)
        self._pp_lag1 = FirstOrderLag(tau_pp, dt)
        self._pp_lag2 = FirstOrderLag(tau_pp, dt)
        self._blockage = FirstOrderLag(p.events.die_blockage.time_constant_s, dt)
        self._schedule = EventSchedule()
        # Material.
        ms = p.material
        self._material: MaterialModel | None = None
        if ms is not None:
            self._material = MaterialModel(ms, self._pm0, self._a_t.gain)
            self._rtd = MassResidence.from_times(ms.residence.transport_delay_s,
                                                 ms.residence.mean_residence_s, self._f0, dt)
            tf = fd.time_constant_s
            self._w_alpha = 1.0 - math.exp(-dt / tf) if tf > 0.0 else 1.0
        self.reset()

    # ------------------------------------------------------------------ public API

    @property
    def time_s(self) -> float:
        """Plant time, s (0 at :meth:`reset`; an exact multiple of ``dt_s`` to 1e-9 s)."""
        return round(self._k * self.dt_s, 9)

    @property
    def events_log(self) -> list[EventRecord]:
        """Every event of this episode, in order (a copy)."""
        return list(self._log)

    @property
    def events_count(self) -> int:
        """Number of records in this episode's event log."""
        return len(self._log)

    def events_since(self, index: int) -> list[EventRecord]:
        """The event records from position ``index`` on (cheap incremental reading)."""
        return self._log[index:]

    @property
    def counters(self) -> dict[str, int]:
        """Counts of steps, rejected/clamped commands, trips, faults, events (a copy)."""
        return dict(self._counters)

    @property
    def drive_tripped(self) -> bool:
        """True while the drive is tripped."""
        return self._tripped

    @property
    def held_commands(self) -> Commands:
        """The commands the actuators currently follow (after rejection and clamping);
        ``blend_fraction`` is None without a material section."""
        return Commands(self._n_cmd, self._f_cmd,
                        self._w_cmd if self._material is not None else None)

    @property
    def actual_speed_rpm(self) -> float:
        """Actual screw speed (noise-free), rpm."""
        return self._n

    @property
    def delivered_feed_kg_h(self) -> float:
        """Mass rate actually delivered to the screw (includes the bulk-density factor), kg/h."""
        return self._f_del

    @property
    def barrel(self) -> BarrelZones:
        """The barrel zones (heater outputs, cooling relays, temperatures); read only."""
        return self._barrel

    @property
    def steady_melt_temperature_c(self) -> float:
        """Noise-free steady-state die T_m at the nominal point (211 degC for ch. 6), at the
        reference blend (add :meth:`material_offsets` for another blend)."""
        return self._tm_ref

    @property
    def material(self) -> MaterialModel | None:
        """The static blend model (``melt_index_of(w)``, ``viscosity_of(w)``,
        ``steady_offsets(w)``), or None without a material section; read only."""
        return self._material

    def material_offsets(self, w: float) -> MaterialOffsets:
        """Steady offsets of blend ``w`` on the die signals (``plant.material.steady_offsets``).

        Raises
        ------
        ValueError
            Without a material section, or ``w`` outside [0, 1].
        """
        if self._material is None:
            raise ValueError(f'profile {self.profile.name!r} has no material section')
        return self._material.steady_offsets(w)

    @property
    def blend_at_feed(self) -> float | None:
        """HDPE1 fraction fed at the feed throat (lagged command + ratio noise); None without
        material."""
        return self._w_feed if self._material is not None else None

    @property
    def blend_at_die(self) -> float | None:
        """HDPE1 fraction of the melt at the die; None without material."""
        return self._rtd.outlet if self._material is not None else None

    @property
    def true_melt_index(self) -> float | None:
        """True melt index at the die, g/10 min; None without material."""
        return self._mi if self._material is not None else None

    @property
    def true_viscosity_pa_s(self) -> float | None:
        """True viscosity at the die at 48 s^-1, Pa*s; None without material."""
        return self._eta if self._material is not None else None

    def reset(self) -> Measurements:
        """Start a new episode at steady state at the nominal point; return t = 0 measurements.

        Clears time, events (active, scheduled, log), faults, trips and counters, and
        restarts every random source from the seed.
        """
        p = self.profile
        self._k = 0
        self._log: list[EventRecord] = []
        self._counters = {k: 0 for k in COUNTER_NAMES}
        self._logged_bad: set[tuple[str, str]] = set()
        self._schedule.clear()
        n0, f0 = self._n0, self._f0
        self._n = n0
        self._n_cmd = min(max(n0 - self._speed_offset, self._nmin), self._nmax)
        self._f_cmd = f0
        self._feeder.reset(f0)
        self._f_del = f0
        self._bulk = 1.0
        self._stalled = False
        self._tripped = False
        # Model channels at steady state (deviation inputs are zero at the nominal point).
        if self._multimodel:
            for ch, c in zip(self._mm_local, self._mm_centres):
                ch.reset(n0 - c)
            h = memberships(n0, self._mm_centres)
            self._tm_ref = sum(hi * (ch.y + yi) for hi, ch, yi
                               in zip(h, self._mm_local, self._mm_points))
        else:
            assert self._t_speed is not None
            self._t_speed.reset(0.0)
            self._tm_ref = p.nominal.die_melt_temperature_c
        self._t_feed.reset(0.0)
        self._p_speed.reset(0.0)
        self._p_feed.reset(0.0)
        self._lag_at.reset(0.0)
        self._lag_ap.reset(0.0)
        self._lag_bp.reset(0.0)
        self._fill.reset(f0)
        self._barrel.reset(n0)
        self._coupling.reset(0.0)
        self._pp_delay.reset(0.0)
        self._pp_lag1.reset(0.0)
        self._pp_lag2.reset(0.0)
        self._pp_input = 0.0
        self._pp_end: float | None = None
        self._blockage.reset(0.0)
        self._block_target = 0.0
        self._block_end: float | None = None
        # Sensor faults: topic index -> [mode, end time or None, stuck value].
        self._faults: dict[int, list[Any]] = {}
        self._last_pub: list[float | None] = [None] * len(TOPICS)
        self._build_noise()
        self._reset_material()
        self._log.append(EventRecord(0.0, 'reset', {'seed': self.seed,
                                                    'profile': p.name,
                                                    'noise': self.noise_enabled}))
        y = self._measure(self._process_values(n0, 0.0, f0), n0)
        return y

    def step(self, cmd: Commands | None = None) -> Measurements:
        """Advance the plant by ``dt_s`` and return the measurements at the new time.

        Parameters
        ----------
        cmd : Commands or None
            New commands, held from now on (see :class:`Commands` for bad values); None keeps
            the previous ones.
        """
        if cmd is not None:
            self._accept(cmd)
        t = self.time_s
        if len(self._schedule):
            for ev in self._schedule.pop_due(t):
                self._apply(ev)
        self._expire(t)
        dt = self.dt_s
        # Drive: lag + rate limit towards command + offset (0 when tripped).
        n_prev = self._n
        if self._tripped:
            target = 0.0
        else:
            target = self._n_cmd + self._speed_offset
            target = self._nmin if target < self._nmin else (
                self._nmax if target > self._nmax else target)
        a = self._drive_a
        dn = (a * n_prev + (1.0 - a) * target) - n_prev
        lim = self._drive_step
        dn = lim if dn > lim else (-lim if dn < -lim else dn)
        n = n_prev + dn
        if abs(n - target) < 1e-9:
            n = target
        if n < self._nmin:
            n = self._nmin
        self._n = n
        # Feeder.
        if self._stalled or (self._tripped and self.profile.feeder.interlock_with_drive):
            f_sp = 0.0
        else:
            f_sp = self._f_cmd
        f_rep = self._feeder.step(f_sp)
        self._f_del = f_rep * self._bulk
        if self._material is not None:
            self._step_material()
        self._k += 1
        y = self._measure(self._process_values(n, dn / dt, f_rep), n)
        self._counters['steps'] += 1
        return y

    def inject(self, event: PlantEvent, at_s: float | None = None) -> None:
        """Apply a run-time event now, or schedule it at plant time ``at_s``.

        The event takes effect from the next :meth:`step` on and is recorded in
        :attr:`events_log` when it takes effect.

        Raises
        ------
        TypeError
            If ``event`` is not one of the event classes of :mod:`tse_sim.events`.
        ValueError
            If ``at_s`` is not finite.
        """
        if not isinstance(event, (PolypropyleneAddition, BulkDensityChange, DieBlockage,
                                  SensorFault, FeederFault, DriveFault)):
            raise TypeError(f'event must be a tse_sim.events event, got {type(event).__name__}')
        if at_s is None or at_s <= self.time_s:
            self._apply(event)
        else:
            self._schedule.add(at_s, event)

    def set_speed_offset(self, offset_rpm: float) -> None:
        """Change the drive's command-to-speed offset (rpm) from the next step on; logged.

        Raises
        ------
        ValueError
            If ``offset_rpm`` is not finite or outside +-50 rpm.
        """
        if (isinstance(offset_rpm, bool) or not isinstance(offset_rpm, (int, float))
                or not math.isfinite(offset_rpm) or abs(offset_rpm) > 50.0):
            raise ValueError(f'offset_rpm must be finite and within +-50 rpm, got {offset_rpm!r}')
        self._speed_offset = float(offset_rpm)
        self._record('speed_offset', {'offset_rpm': self._speed_offset})

    def clear_events(self) -> None:
        """End every active event and fault (blockage, PP feeding, bulk density, sensor,
        feeder and drive faults) and drop scheduled ones; logged as ``'clear_all'``."""
        self._schedule.clear()
        self._block_target = 0.0
        self._block_end = None
        self._pp_input = 0.0
        self._pp_end = None
        self._bulk = 1.0
        self._stalled = False
        self._tripped = False
        self._faults.clear()
        self._record('clear_all', {})

    # ------------------------------------------------------------------ internals

    def _record(self, kind: str, detail: dict[str, Any]) -> None:
        self._log.append(EventRecord(self.time_s, kind, detail))

    def _accept(self, cmd: Commands) -> None:
        n = self._check_cmd('screw_speed_rpm', getattr(cmd, 'screw_speed_rpm', None),
                            self._nmin, self._nmax)
        if n is not None:
            self._n_cmd = n
        f = self._check_cmd('feed_rate_kg_h', getattr(cmd, 'feed_rate_kg_h', None),
                            self._fmin, self._fmax)
        if f is not None:
            self._f_cmd = f
        w = getattr(cmd, 'blend_fraction', None)
        if w is not None:
            if self._material is None:
                self._counters['rejected_commands_invalid'] += 1
                self._bad_once('blend_fraction', 'no_material', w,
                               'ignored: the profile has no material section')
            else:
                w = self._check_cmd('blend_fraction', w, 0.0, 1.0)
                if w is not None:
                    self._w_cmd = w

    def _check_cmd(self, name: str, v: Any, lo: float, hi: float) -> float | None:
        kind = _number_kind(v)
        if kind != 'ok':
            self._counters[f'rejected_commands_{kind}'] += 1
            self._bad_once(name, kind, v, 'ignored, previous command held')
            return None
        v = float(v)
        if v < lo or v > hi:
            self._counters['clamped_commands'] += 1
            c = lo if v < lo else hi
            self._bad_once(name, 'out_of_range', v, f'clamped to {c}')
            return c
        return v

    def _bad_once(self, name: str, reason: str, value: Any, action: str) -> None:
        key = (name, reason)
        if key in self._logged_bad:
            return
        self._logged_bad.add(key)
        self._record('bad_command', {'field': name, 'reason': reason, 'value': repr(value),
                                     'action': action})

    def _apply(self, ev: PlantEvent) -> None:
        t = self.time_s
        self._counters['events_injected'] += 1
        detail = event_detail(ev)
        if isinstance(ev, PolypropyleneAddition):
            self._pp_input = ev.magnitude
            self._pp_end = t + ev.duration_s
        elif isinstance(ev, BulkDensityChange):
            self._bulk = ev.factor
        elif isinstance(ev, DieBlockage):
            self._block_target = ev.pressure_jump_psi
            self._block_end = (t + ev.duration_s if ev.duration_s is not None
                               and ev.pressure_jump_psi > 0.0 else None)
        elif isinstance(ev, SensorFault):
            if ev.mode == 'clear':
                if ev.channel_topic == '*':
                    self._faults.clear()
                else:
                    self._faults.pop(TOPICS.index(ev.channel_topic), None)
            else:
                i = TOPICS.index(ev.channel_topic)
                end = t + ev.duration_s if ev.duration_s is not None else None
                self._faults[i] = [ev.mode, end, self._last_pub[i]]
                self._counters['sensor_faults'] += 1
        elif isinstance(ev, FeederFault):
            if ev.mode == 'stall' and not self._stalled:
                self._counters['feeder_stalls'] += 1
            self._stalled = ev.mode == 'stall'
        elif isinstance(ev, DriveFault):
            if ev.mode == 'trip':
                self._record(ev.KIND, detail)
                self._trip('drive_fault', None)
                return
            self._tripped = False
        self._record(ev.KIND, detail)

    def _trip(self, reason: str, torque_nm: float | None) -> None:
        if self._tripped:
            return
        self._tripped = True
        self._counters['drive_trips'] += 1
        self._record('drive_trip', {'reason': reason, 'torque_nm': torque_nm,
                                    'limit_nm': self._trip_nm})

    def _expire(self, t: float) -> None:
        eps = 1e-9
        if self._pp_end is not None and t >= self._pp_end - eps:
            self._pp_input = 0.0
            self._pp_end = None
            self._record('event_end', {'kind': 'polypropylene'})
        if self._block_end is not None and t >= self._block_end - eps:
            self._block_target = 0.0
            self._block_end = None
            self._record('event_end', {'kind': 'die_blockage'})
        if self._faults:
            for i in [i for i, f in self._faults.items()
                      if f[1] is not None and t >= f[1] - eps]:
                del self._faults[i]
                self._record('event_end', {'kind': 'sensor_fault', 'channel_topic': TOPICS[i]})

    def _build_noise(self) -> None:
        p = self.profile.noise
        dt = self.dt_s
        names = ([f'white:{t}' for t in TOPICS]
                 + ['ripple', 'surging', 'wander_t', 'wander_p', 'spikes'])
        # The blend ratio noise's stream is spawned after every older one: those stay as they
        # were before the material layer existed.
        names.append('blend_ratio')
        rngs = dict(zip(names, (np.random.default_rng(s) for s in
                                np.random.SeedSequence(self.seed).spawn(len(names)))))
        on = self.noise_enabled
        self._white = [WhiteNoise(p.white_std.get(t, 0.0) if on else 0.0, rngs[f'white:{t}'])
                       for t in TOPICS]
        rp = p.ripple
        amp = rp.amplitude if (on and rp.enabled) else {}
        phases = rngs['ripple'].uniform(0.0, 2.0 * math.pi, 3)
        self._ripple = [Ripple(amp.get(t, 0.0), rp.harmonic, dt, ph) for t, ph in
                        zip(('die/melt_pressure', 'zone_a/melt_pressure',
                             'zone_b/melt_pressure'), phases)]
        self._ripple_on = any(r.amplitude for r in self._ripple)
        sg = p.surging
        lo, hi = (c / 60.0 for c in sg.band_cycles_per_min)
        # One surging process (one cause: the solid bed breaking up) seen on P_m, T_m, torque.
        self._surging = BandNoise(lo, hi, 1.0, dt, rngs['surging'])
        self._surging_gain = ((sg.melt_pressure_std_psi, sg.melt_temperature_std_c,
                               sg.torque_std_nm) if on and sg.enabled else (0.0, 0.0, 0.0))
        self._surging_on = any(self._surging_gain)
        wd = p.wander
        w_on = on and wd.enabled
        self._wander = [Wander(wd.period_s, wd.coherence_s, std if w_on else 0.0, dt,
                               rngs[name]) for name, std in
                        (('wander_t', wd.melt_temperature_std_c),
                         ('wander_p', wd.melt_pressure_std_psi))]
        self._wander_on = w_on and any(w.std for w in self._wander)
        self._drift_c_per_s = (p.drift.melt_temperature_c_per_h / 3600.0
                               if on and p.drift.enabled else 0.0)
        sk = p.speed_spikes
        self._spikes = SpeedSpikes(sk.gain_psi_per_rpm_s if on and sk.enabled else 0.0,
                                   sk.threshold_rpm_s, sk.time_constant_s, sk.jitter, dt,
                                   rngs['spikes'])
        ms = self.profile.material
        self._ratio_noise = WhiteNoise(ms.ratio_noise_std if on and ms is not None else 0.0,
                                       rngs['blend_ratio'])
        # Base amplitudes of the location A/B pressure noise, scaled by the blend.
        self._ab_noise_base = (self._white[3].std, self._white[4].std,
                               self._ripple[1].amplitude, self._ripple[2].amplitude)

    def _reset_material(self) -> None:
        """Fill the extruder with the initial blend (steady state); after the noise is built."""
        mat = self._material
        # Material offsets on the die signals (0 without material or at the reference blend).
        self._mat_t = self._mat_p = self._mat_tq = 0.0
        if mat is None:
            return
        w0 = self.profile.material.initial_blend_fraction  # type: ignore[union-attr]
        self._w_cmd = self._w_lag = self._w_feed = w0
        self._rtd.reset(w0)
        self._w_die = math.nan     # forces the evaluation below
        self._w_ab = math.nan
        self._update_die_material(w0)
        self._update_ab_noise(w0)
        # Location A T_m follows the die T_m (with its material offset) through its lag.
        self._lag_at.reset(self._mat_t)

    def _step_material(self) -> None:
        """Advance blend command -> feed throat -> die by one step (mass fed: delivered F)."""
        wl = self._w_lag
        wc = self._w_cmd
        if wl != wc:
            wl += self._w_alpha * (wc - wl)
            if abs(wc - wl) < MassResidence.SNAP:
                wl = wc
            self._w_lag = wl
        wf = wl
        if self._ratio_noise.std and 0.0 < wl < 1.0:
            # Two feeders with independent relative errors: dw = w (1 - w) (e1 - e2); the
            # profile's std is the one at 50/50.  A single-resin feed has no ratio noise.
            wf = wl + 4.0 * wl * (1.0 - wl) * self._ratio_noise.step()
            wf = 0.0 if wf < 0.0 else (1.0 if wf > 1.0 else wf)
        self._w_feed = wf
        rtd = self._rtd
        w_die = rtd.step(wf, self._f_del * self.dt_s / 3600.0)
        if w_die != self._w_die:
            self._update_die_material(w_die)
        w_ab = rtd.middle
        if w_ab != self._w_ab and (abs(w_ab - self._w_ab) > 1e-4 or w_ab == rtd.outlet):
            # A change below 1e-4 (the ratio noise) moves the noise amplitude by < 1e-4
            # relative: skipped until it adds up, or the blend has settled.
            self._update_ab_noise(w_ab)

    def _update_die_material(self, w_die: float) -> None:
        mat = self._material
        assert mat is not None
        self._w_die = w_die
        self._mi, self._eta, self._mat_t, self._mat_p, self._mat_tq = mat.die_state(w_die)

    def _update_ab_noise(self, w_ab: float) -> None:
        """Scale the location A/B pressure noise (white and ripple) for the blend there."""
        mat = self._material
        assert mat is not None
        self._w_ab = w_ab
        sc = mat.location_noise_scale(w_ab)
        b = self._ab_noise_base
        self._white[3].std = b[0] * sc
        self._white[4].std = b[1] * sc
        self._ripple[1].amplitude = b[2] * sc
        self._ripple[2].amplitude = b[3] * sc

    def _process_values(self, n: float, dn_dt: float, f_rep: float) -> list[float]:
        """Advance the process one step (or evaluate at t = 0); return noise-free values.

        Order: T_m, P_m, T_A, P_A, P_B, N, torque, F reported, zones 1-5.
        """
        first = self._k == 0
        prof = self.profile
        ne = self._nlo if n < self._nlo else (self._nhi if n > self._nhi else n)
        n0 = self._n0
        f_del = self._f_del
        # ---- die melt temperature
        if first:
            t_speed = self._tm_ref
            t_feed = self._t_feed.y
            p_speed = self._p_speed.y
            p_feed = self._p_feed.y
        else:
            if self._multimodel:
                h = memberships(ne, self._mm_centres)
                t_speed = 0.0
                for hi, ch, c, yi in zip(h, self._mm_local, self._mm_centres, self._mm_points):
                    t_speed += hi * (ch.step(ne - c) + yi)
            else:
                t_speed = self._tm_ref + self._t_speed.step(self._u_t_speed(ne))
            t_feed = self._t_feed.step(self._u_t_feed(f_del))
            p_speed = self._p_speed.step(self._u_p_speed(ne))
            p_feed = self._p_feed.step(self._u_p_feed(f_del))
        # ---- events
        if first:
            pp = self._pp_lag2.y
            block = self._blockage.y
        else:
            pp = self._pp_lag2.step(self._pp_lag1.step(self._pp_delay.step(self._pp_input)))
            block = self._blockage.step(self._block_target)
        ppspec = prof.events.polypropylene
        # ---- barrel
        if first:
            zones = self._barrel.temperatures_c
        else:
            zones = self._barrel.step(n)
        bs = prof.barrel
        if bs.melt_coupling:
            zdev = 0.5 * (zones[3] - bs.setpoints_c[3] + zones[4] - bs.setpoints_c[4])
            coup = bs.melt_coupling * (self._coupling.y if first else self._coupling.step(zdev))
        else:
            coup = 0.0
        # ---- disturbances
        t_s = self._k * self.dt_s
        d_t = self._drift_c_per_s * t_s
        d_p = 0.0
        d_tq = 0.0
        if self._wander_on:
            d_t += self._wander[0].step()
            d_p += self._wander[1].step()
        if self._surging_on:
            sv = self._surging.step()
            g = self._surging_gain
            d_p += g[0] * sv
            d_t += g[1] * sv
            d_tq += g[2] * sv
        if not first:
            d_p += self._spikes.step(dn_dt)
        tm = t_speed + t_feed + ppspec.melt_temperature_c * pp + coup + d_t
        pm = self._pm0 + p_speed + p_feed + ppspec.melt_pressure_psi * pp + block + d_p
        # Deviations of the model without the material terms (location A/B pressure, torque).
        tm_dev = tm - self._tm_ref
        pm_dev = pm - self._pm0
        # Material: the die signals move by the blend's offsets (exactly 0 at the reference
        # blend or without material); location A T_m follows the die T_m, offset included.
        tm = tm + self._mat_t
        pm = pm + self._mat_p
        # ---- location A / B
        if first:
            ta_l, pa_l, pb_l = self._lag_at.y, self._lag_ap.y, self._lag_bp.y
        else:
            ta_l = self._lag_at.step(tm - self._tm_ref)
            pa_l = self._lag_ap.step(pm_dev)
            pb_l = self._lag_bp.step(pm_dev)
        ta = self._a_t.nominal + self._a_t.gain * ta_l
        pa = self._a_p.nominal + self._a_p.gain * pa_l
        pb = self._b_p.nominal + self._b_p.gain * pb_l
        # ---- torque
        tq = self._tq
        fill = self._fill.y if first else self._fill.step(self._f_del)
        torque = (tq.nominal_nm * (tq.no_load_fraction + (1.0 - tq.no_load_fraction)
                                   * (fill / self._f0) * (ne / n0) ** tq.speed_exponent)
                  + tq.pressure_gain_nm_per_psi * pm_dev
                  + tq.temperature_gain_nm_per_c * tm_dev + d_tq + self._mat_tq)
        if n < self._nlo:
            # Below the model's speed range the screw is (nearly) at rest: no flow, no
            # torque; pressures fall to 0 and melt temperatures relax to the barrel's.
            s = n / self._nlo
            torque *= s
            pm *= s
            pa *= s
            pb *= s
            tm = s * tm + (1.0 - s) * zones[4]
            ta = s * ta + (1.0 - s) * zones[2]
        if torque > self._trip_nm and not self._tripped:
            self._trip('torque', torque)
        return [tm, pm, ta, pa, pb, n, torque, f_rep] + list(zones)

    def _measure(self, vals: list[float], n: float) -> Measurements:
        w = self._white
        out: list[float | None] = [v + w[i].step() for i, v in enumerate(vals)]
        if self._ripple_on:
            r = self._ripple
            out[1] += r[0].step(n)  # type: ignore[operator]
            out[3] += r[1].step(n)  # type: ignore[operator]
            out[4] += r[2].step(n)  # type: ignore[operator]
        if self._faults:
            for i, f in self._faults.items():
                mode = f[0]
                if mode == 'nan':
                    out[i] = math.nan
                elif mode == 'dropout':
                    out[i] = None
                else:  # stuck
                    if f[2] is None or (isinstance(f[2], float) and math.isnan(f[2])):
                        f[2] = out[i]
                    out[i] = f[2]
        self._last_pub = out
        if self._material is None:
            return Measurements(round(self._k * self.dt_s, 9), out[0], out[1], out[2], out[3],
                                out[4], out[5], out[6], out[7], tuple(out[8:8 + N_ZONES]),
                                self._tripped)
        return Measurements(round(self._k * self.dt_s, 9), out[0], out[1], out[2], out[3], out[4],
                            out[5], out[6], out[7], tuple(out[8:8 + N_ZONES]), self._tripped,
                            self._w_feed, self._mi, self._eta)
