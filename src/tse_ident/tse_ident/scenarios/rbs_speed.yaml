scenario: rbs_speed
description: >-
  Screw-speed RBS of thesis sec. 4.5.3 on the simulated extruder: 120 values between 120 and
  160 rpm, each held 1 min, band [0, 0.08] of Nyquist (eq. 4.9, tau_p(P_m) = 10 s, ts = 1 s,
  K = 2.5), feed constant at 6 kg/h; then fit T_m/N^1.8 (eq. 4.13) and P_m/N^-0.2 (eq. 4.14).
graph: ident_excitation
duration_s: 7380.0             # 60 s nominal + 7200 s RBS + return ramp and 2 min at nominal
real_time_factor: 100.0
overrides:
  recorder:
    topics: [die/melt_temperature, die/melt_pressure, drive/screw_speed, feeder/feed_rate,
             drive/screw_speed/command, 'excitation/*', events]
  excitation:
    design.kind: rbs
    design.channel: drive/screw_speed/command
    design.n_values: 120
    design.band: [0.0, 0.08]
    design.levels: [120.0, 160.0]
    design.hold_s: 60.0
    design.seed: 2             # 8 switches, mean 140.7 rpm (thesis: mean 141, s.d. 20)
actions:
  - {t: 0.0, publish: {topic: feeder/feed_rate/command, value: 6.0}}
  - {t: 0.0, publish: {topic: drive/screw_speed/command, value: 140.0}}   # nominal, as in rbs_feed
report: tse_ident.excitation_report:speed_excitation_report
