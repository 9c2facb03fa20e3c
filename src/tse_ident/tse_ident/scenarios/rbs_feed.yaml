scenario: rbs_feed
description: >-
  Feed-rate RBS of thesis sec. 5.3 on the simulated extruder: 150 values between 4 and
  8 kg/h, each held 1 min, band [0, 0.06] of Nyquist, screw speed constant at 140 rpm; then
  fit P_m/F (eq. 5.4) and T_m/F (eq. 5.7) with their dead times (24 s, 56 s).
graph: ident_excitation
duration_s: 9180.0             # 60 s nominal + 9000 s RBS + return ramp and 2 min at nominal
real_time_factor: 100.0
overrides:
  recorder:
    topics: [die/melt_temperature, die/melt_pressure, drive/screw_speed, feeder/feed_rate,
             feeder/feed_rate/command, 'excitation/*', events]
  excitation:
    design.kind: rbs
    design.channel: feeder/feed_rate/command
    design.n_values: 150
    design.band: [0.0, 0.06]
    design.levels: [4.0, 8.0]
    design.hold_s: 60.0
    design.seed: 2             # 6 switches, mean 6.19 kg/h
    feed_rate.rate_limit: 1.0  # kg/h per s: a 4 kg/h step in 4 s (the MPC's 0.1 would take 40 s)
actions:
  - {t: 0.0, publish: {topic: drive/screw_speed/command, value: 140.0}}
report: tse_ident.excitation_report:feed_excitation_report
