# Plant profile of the simulated ZSK-25 (schema tse-plant/1), thesis ch. 6 plant.
# Units: degC, psi, rpm, kg/h, N*m, s.  Numbers marked [thesis] come from THESIS.md; the rest
# are assumptions of the simulator (the thesis gives no value), chosen to look like the data.
schema: tse-plant/1
name: thesis_ch6
description: >
  MIMO grey-box plant of thesis ch. 6: T_m from g11 on u1 = N^1.8 plus g12 on F (56 s dead
  time); P_m from g on u2 = N^-0.2 plus g22 on F (24 s dead time); eq. 6.5-6.8.

nominal:                          # [thesis] ch. 6 nominal point
  screw_speed_rpm: 140.0
  feed_rate_kg_h: 6.0
  barrel_temperature_c: 210.0
  die_melt_temperature_c: 211.0
  die_melt_pressure_psi: 350.0

# N seen by the model's transforms is clamped to this range (N^-0.2 diverges at N = 0).
model_speed_range_rpm: [20.0, 300.0]

melt_temperature:
  kind: transfer
  speed:                          # [thesis] g11, eq. 6.5: degC per unit of N^1.8
    transform: {kind: power, exponent: 1.8}
    num: [-6.972e-6, 4.367e-6]
    den: [1.0, 0.1586, 0.003288]
    delay_s: 0.0
  feed:                           # [thesis] g12, eq. 6.7: degC per kg/h
    transform: {kind: identity}
    num: [-1.7e-4, 9.7e-4]
    den: [1.0, 0.265, 0.002571]
    delay_s: 56.0

melt_pressure:
  speed:                          # [thesis] g, eq. 6.6: psi per unit of N^-0.2
    transform: {kind: power, exponent: -0.2}
    num: [-89.23, -191.3, 2.259]
    den: [1.0, 0.4518, 0.05643, 0.002522]
    delay_s: 0.0
  feed:                           # [thesis] g22, eq. 6.8: psi per kg/h
    transform: {kind: identity}
    num: [-0.2341, 0.6405]
    den: [1.0, 0.2116, 0.01437]
    delay_s: 24.0

# Location A/B (625 mm from the feed, kneading block): secondary signals that follow the die
# deviations through a static gain and a lag; much noisier (flights pass the transducers).
location_a:
  melt_temperature: {nominal: 207.0, gain: 0.6, time_constant_s: 10.0}
  melt_pressure: {nominal: 200.0, gain: 0.5, time_constant_s: 3.0}
location_b:
  melt_pressure: {nominal: 190.0, gain: 0.5, time_constant_s: 3.0}

torque:
  nominal_nm: 65.0                # 40 % of the rated 2 x 82 N*m
  no_load_fraction: 0.15
  speed_exponent: -0.2            # n - 1 with n = 0.8 [thesis power-law index]
  fill_time_constant_s: 10.0
  pressure_gain_nm_per_psi: 0.05
  temperature_gain_nm_per_c: -0.5

drive:
  speed_range_rpm: [0.0, 300.0]
  rate_limit_rpm_s: 10.0          # faster than the MPC's 5 rpm/s
  time_constant_s: 0.5
  speed_offset_rpm: 1.0           # [thesis] one-way DAC path: actual = command + ~1 rpm
  rated_torque_nm: 164.0          # [thesis] 82 N*m per shaft, two shafts
  trip_fraction: 1.15             # [thesis] torque limiter disengages at 115 %

feeder:
  feed_range_kg_h: [0.0, 20.0]
  time_constant_s: 2.0
  interlock_with_drive: true      # feeder stops when the drive trips

barrel:
  setpoints_c: [210.0, 210.0, 210.0, 210.0, 210.0]   # [thesis] barrel 210 degC
  ambient_c: 25.0
  time_constants_s: [240.0, 240.0, 240.0, 240.0, 120.0]
  heater_rise_c: [450.0, 450.0, 450.0, 450.0, 400.0]   # zones 1-4 3.2 kW, die 0.8 kW
  cooling_rise_c: [150.0, 150.0, 150.0, 150.0, 0.0]    # zones 1-4 heat/cool, die heat only
  # Viscous heat at the nominal point, scaled by (N/140)^1.8; zone 4 (kneading) takes so much
  # that its heater reaches 0 at 200 rpm: above that its cooling relay cycles [thesis: zone 4
  # oscillates above 200 rpm].
  viscous_rise_c: [0.0, 15.0, 50.0, 97.4, 10.0]
  pid_kc: [0.027, 0.027, 0.027, 0.027, 0.015]     # lambda = 20 s (SIMC), per degC
  pid_ti_s: [80.0, 80.0, 80.0, 80.0, 80.0]
  pid_td_s: [0.0, 0.0, 0.0, 0.0, 0.0]
  cooling_on_above_c: 3.0         # relay: cooling on when T > SP + 3
  cooling_off_below_c: 0.0        # and off again when T < SP
  melt_coupling: 0.0              # degC of die T_m per degC of zone 4/5 mean deviation; 0: the
                                  # thesis models already contain the barrel
  melt_coupling_time_constant_s: 30.0

noise:
  enabled: true
  white_std:                      # sensor white noise, 1 sigma
    die/melt_temperature: 0.05
    die/melt_pressure: 3.0        # with ripple and surging: about +-10 psi peak [thesis]
    zone_a/melt_temperature: 0.4
    zone_a/melt_pressure: 12.0
    zone_b/melt_pressure: 12.0
    drive/screw_speed: 0.1
    drive/torque: 1.5
    feeder/feed_rate: 0.02
    barrel/zone1/temperature: 0.1
    barrel/zone2/temperature: 0.1
    barrel/zone3/temperature: 0.1
    barrel/zone4/temperature: 0.1
    barrel/zone5/temperature: 0.1
  ripple:                         # at harmonic x N/60 Hz; peak psi
    enabled: true
    harmonic: 1.0
    amplitude:
      die/melt_pressure: 2.0
      zone_a/melt_pressure: 20.0
      zone_b/melt_pressure: 20.0
  surging:
    enabled: true
    band_cycles_per_min: [1.0, 15.0]   # [thesis]
    melt_pressure_std_psi: 1.5
    melt_temperature_std_c: 0.03
    torque_std_nm: 1.0
  wander:
    enabled: true
    period_s: 3600.0              # [thesis] period about an hour
    coherence_s: 7200.0
    melt_temperature_std_c: 0.3
    melt_pressure_std_psi: 4.0
  drift:
    enabled: true
    melt_temperature_c_per_h: -0.5   # heat loss: T_m drifts down [thesis]
  speed_spikes:
    enabled: true
    gain_psi_per_rpm_s: 4.0
    threshold_rpm_s: 1.0
    time_constant_s: 0.3
    jitter: 0.5

events:
  polypropylene:
    residence_time_s: 98.0        # [thesis]
    transport_delay_s: 30.0
    melt_temperature_c: -15.0     # per unit PP mass fraction: T_m falls [thesis]
    melt_pressure_psi: 250.0      # P_m rises [thesis]
  die_blockage:
    time_constant_s: 1.0

# The material (tse_sim.material): a blend of HDPE1 (mass fraction w, topic feeder/blend) in
# HDPE2.  The dynamic model above was identified on pure HDPE1 [thesis], so that is the
# reference blend: there every material offset is exactly 0.
material:
  hdpe1_melt_index_g_10min: 4.9   # [thesis] SCLAIR 2907
  hdpe2_melt_index_g_10min: 1.2   # [thesis] SCLAIR 19G
  # ln MI = w ln MI1 + (1 - w) ln MI2, the usual rule for miscible PE blends (assumption; the
  # thesis gives no blend MI): 1.83 g/10 min at 30 %, 2.42 at 50 %, 3.21 at 70 % HDPE1.
  mixing_rule: log_additive
  viscosity:                      # [thesis] at the extruder's 48 s^-1; eta = K MI^-k is fitted
    blend_fraction: [0.3, 0.5, 0.7]        # to these on the logs and extrapolated outside
    viscosity_pa_s: [1570.0, 1270.0, 1155.0]
  reference_blend_fraction: 1.0   # [thesis] the ch. 6 model's resin: pure HDPE1
  initial_blend_fraction: 1.0
  ratio_noise_std: 0.002          # assumption: 1 sigma of w at 50/50, x 4 w (1 - w)
  residence:                      # in mass coordinates: scales with 1/throughput
    transport_delay_s: 30.0       # [thesis] as events.polypropylene, at the nominal 6 kg/h
    mean_residence_s: 98.0        # [thesis]
  effects:
    melt_temperature_c_per_ln_viscosity: 8.0   # assumption: die T_m += 8 ln(eta/eta_ref)
    melt_pressure_viscosity_exponent: 1.0      # assumption: die P_m ~ eta at a fixed rate
    torque_nm_per_ln_viscosity: 0.0            # [thesis] no usable torque-MI correlation
    location_noise_gain: 1.0      # assumption: P_m noise at A/B x (1 + w)/(1 + w_ref) [thesis:
                                  # it grows with HDPE1]
