schema: tse-model/1
name: thesis_ch6_coupled
description: >-
  ZSK-25, HDPE1 (SCLAIR 2907), barrel 210 degC, 140 rpm, 6 kg/h. The thesis ch. 6 model
  with the N -> P_m path kept: G = [[g11, g12], [g21, g22]]. g11, g12, g22 as in thesis_ch6
  (eq. 6.5, 6.7, 6.8); g21 is eq. 6.6 (P_m per unit u2 = N^-0.2, from eq. 4.14) expressed in
  the MPC's input u1 = N^1.8 by the chain rule at the nominal 140 rpm:
  du2/du1 = (-0.2 N^-1.2) / (1.8 N^0.8) = -5.6689e-6, so g21 = g * du2/du1 with a gain of
  -5.079e-3 psi per unit u1 (-0.476 psi/rpm). Exact at 140 rpm; the local slope changes by
  (N/140)^-2 away from it.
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
  - output: melt_pressure         # g21, eq. 6.6 scaled by du2/du1 at 140 rpm, psi per unit u1
    input: screw_speed
    form: continuous
    num: [5.0583900e-4, 1.0844671e-3, -1.2806122e-5]
    den: [1.0, 0.4518, 0.05643, 0.002522]
    delay_s: 0.0
  - output: melt_pressure         # g22, eq. 6.8 (from eq. 5.4), psi per kg/h
    input: feed_rate
    form: continuous
    num: [-0.2341, 0.6405]
    den: [1.0, 0.2116, 0.01437]
    delay_s: 24.0
provenance:
  source: 'Thesis "Advanced Control of the Twin Screw Extruder", eq. 6.5-6.9'
  g21_scaling: 'chain rule du2/du1 at N = 140 rpm: -0.2 * 140^-1.2 / (1.8 * 140^0.8)'
  discrete_origin: {g11: eq. 4.13, g12: eq. 5.7, g21: eq. 4.14, g22: eq. 5.4}
