schema: tse-model/1
name: thesis_ch6_tables_std
description: >-
  ZSK-25, HDPE1, barrel 210 degC, 140 rpm, 6 kg/h. The identified discrete models behind the
  ch. 6 MIMO model (thesis_ch6.yaml) with the standard errors the thesis tables print:
  eq. 4.13 (T_m/u1, u1 = N^1.8, ARMAX, ts 1 s), eq. 5.7 (T_m/F, ts 2 s) and eq. 5.4 (P_m/F,
  ts 1 s); plant parts B/A (B/F) only. The thesis gives standard errors, not the correlations:
  tools that draw from these (tse_mpc.robustness) can only treat the coefficients as
  independent, which for the slow pole pair of eq. 4.13 (A(1) = 0.003, std of a1 and a2
  0.011 each) gives far wider gains than the fit's covariance would.
ts: 1.0
inputs:
  - {name: screw_speed, unit: rpm, nominal: 140.0, transform: {kind: power, exponent: 1.8}}
  - {name: feed_rate, unit: kg/h, nominal: 6.0, transform: {kind: identity}}
outputs:
  - {name: melt_temperature, unit: degC, nominal: 211.0}
  - {name: melt_pressure, unit: psi, nominal: 350.0}
channels:
  - output: melt_temperature      # eq. 4.13
    input: screw_speed
    form: discrete
    ts: 1.0
    num: [0.0, -4.372e-6, 8.409e-6]
    den: [1.0, -1.85, 0.853]
    delay_s: 0.0
    std: {num: [0.0, 1.3e-6, 1.4e-6], den: [0.0, 0.011, 0.011]}
    fit_percent: 89.0
  - output: melt_temperature      # eq. 5.7: B at q^-29, q^-30 of 2 s
    input: feed_rate
    form: discrete
    ts: 2.0
    num: [0.0, 1.37e-3, 1.63e-3]
    den: [1.0, -1.581, 0.588]
    delay_s: 56.0
    std: {num: [0.0, 6.6e-4, 7.1e-4], den: [0.0, 0.037, 0.036]}
    fit_percent: 71.0
  - output: melt_pressure         # eq. 5.4: B at q^-25, q^-26 of 1 s
    input: feed_rate
    form: discrete
    ts: 1.0
    num: [0.0, 0.0879, 0.488]
    den: [1.0, -1.796, 0.809]
    delay_s: 24.0
    std: {num: [0.0, 0.058, 0.065], den: [0.0, 0.009, 0.008]}
    fit_percent: 93.0
provenance:
  source: >-
    Thesis "Advanced Control of the Twin Screw Extruder", eq. 4.13, 5.4, 5.7 (values and
    standard errors as printed)
