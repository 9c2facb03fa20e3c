schema: tse-model/1
name: thesis_ch6
description: >-
  ZSK-25, HDPE1 (SCLAIR 2907), barrel 210 degC, 140 rpm, 6 kg/h. Thesis ch. 6 MIMO model
  G = [[g11, g12], [0, g22]] (eq. 6.5, 6.7, 6.8 and 6.9): continuous forms of the identified
  discrete models eq. 4.13 (T_m/u1), 5.7 (T_m/F) and 5.4 (P_m/F). The N -> P_m path (eq. 6.6,
  in u2 = N^-0.2) is left out as in the thesis; a real plant keeps it.
ts: 1.0
inputs:
  - {name: screw_speed, unit: rpm, nominal: 140.0, transform: {kind: power, exponent: 1.8}}
  - {name: feed_rate, unit: kg/h, nominal: 6.0, transform: {kind: identity}}
outputs:
  - {name: melt_temperature, unit: degC, nominal: 211.0}
  - {name: melt_pressure, unit: psi, nominal: 350.0}
channels:
  - output: melt_temperature      # g11, eq. 6.5 (from eq. 4.13), degC per unit u1 = N^1.8
    input: screw_speed
    form: continuous
    num: [-6.972e-6, 4.367e-6]
    den: [1.0, 0.1586, 0.003288]
    delay_s: 0.0
  - output: melt_temperature      # g12, eq. 6.7 (from eq. 5.7), degC per kg/h
    input: feed_rate
    form: continuous
    num: [-1.7e-4, 9.7e-4]
    den: [1.0, 0.265, 0.002571]
    delay_s: 56.0
  - output: melt_pressure         # g22, eq. 6.8 (from eq. 5.4), psi per kg/h
    input: feed_rate
    form: continuous
    num: [-0.2341, 0.6405]
    den: [1.0, 0.2116, 0.01437]
    delay_s: 24.0
provenance:
  source: 'Thesis "Advanced Control of the Twin Screw Extruder", eq. 6.5-6.9'
  discrete_origin: {g11: eq. 4.13, g12: eq. 5.7, g22: eq. 5.4}
