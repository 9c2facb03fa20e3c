# Multimodel of die melt temperature vs screw speed, thesis chapter 7.
# Local first-order ARMAX models (eq. 7.5, Table 7.1), regime centres (Table 7.2),
# state-space form (eq. 7.9, Table 7.4: A = -beta, B = 0.125, C = gamma / B) and
# local PI tunings by direct synthesis, closed-loop time constant 2/3 tau_p (Table 7.3).
# F = 6 kg/h, barrel 210 degC, HDPE (SCLAIR 2907); RBS data at 2 s, models at 4 s.
schema: tse-multimodel/1
name: thesis_ch7_local
description: >-
  Three local ARMAX models T_m'(k) = gamma q^-1 / (1 + beta q^-1) N'(k) + noise, deviations
  from the regime centres; fused with membership weights on the screw speed (eq. 7.3).
scheduling: {variable: screw_speed, unit: rpm}
ts: 4.0                        # s
state_space_b: 0.125           # Table 7.4 B of every local model
regimes:
  - name: regime1
    range: [100.0, 120.0]      # rpm
    centre: {screw_speed: 110.0, melt_temperature: 209.0}
    armax: {beta: -0.9204, gamma: 0.01077, delta: -0.4906}
    std: {beta: 0.004, gamma: 0.0005, delta: 0.0046}
    fit_percent: 90.0
    pi: {kc: 11.08, tau_i_s: 48.24}          # rpm/degC, s
  - name: regime2
    range: [120.0, 140.0]
    centre: {screw_speed: 130.0, melt_temperature: 209.5}
    armax: {beta: -0.9179, gamma: 0.01054, delta: -0.5535}
    std: {beta: 0.004, gamma: 0.0005, delta: 0.0047}
    fit_percent: 88.0
    pi: {kc: 11.68, tau_i_s: 46.68}
  - name: regime3
    range: [140.0, 160.0]
    centre: {screw_speed: 150.0, melt_temperature: 211.0}
    armax: {beta: -0.9309, gamma: 0.00793, delta: -0.4241}
    std: {beta: 0.005, gamma: 0.0005, delta: 0.0049}
    fit_percent: 86.0
    pi: {kc: 13.06, tau_i_s: 55.86}
provenance: {source: 'thesis ch. 7, Tables 7.1-7.4'}
