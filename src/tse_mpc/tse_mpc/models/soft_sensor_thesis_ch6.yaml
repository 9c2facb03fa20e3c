# Fitted by bench/bench_soft_sensor.py on a simulated training day (seed 100); regenerate with that command.
schema: tse-soft-sensor/1
name: soft_sensor_thesis_ch6
description: Melt-index soft sensor of the ch. 6 line, fitted on a simulated training day (bench/bench_soft_sensor.py)
ts: 1.0
process_model: {name: thesis_ch6, file: thesis_ch6}
regressors: ['1', r_T, r_P]
melt_index:
  coefficients: [1.505902596731259, -0.02648537385368334, -0.0032719041176799447]
  covariance:
  - [0.0002660572972052368, -5.468869601851786e-05, -4.990276687721939e-07]
  - [-5.468869601851786e-05, 0.00012940620403007911, -2.0806664418300702e-06]
  - [-4.990276687721939e-07, -2.0806664418300702e-06, 4.1730183849228185e-08]
  residual_sigma: 0.02508399658175986
  r_squared: 0.9741417065456345
  samples: 47
viscosity:
  coefficients: [6.84864952550862, 0.009072147064756456, 0.0018725800060204884]
  covariance:
  - [0.00011275085435577778, -2.3176200256348172e-05, -2.1147999544561812e-07]
  - [-2.3176200256348172e-05, 5.484029273617053e-05, -8.817533719617107e-07]
  - [-2.1147999544561812e-07, -8.817533719617107e-07, 1.7684588736518014e-08]
  residual_sigma: 0.01632935633331444
  r_squared: 0.9635498765530041
  samples: 47
  per_ln_melt_index: -0.5409255247705731
provenance: {record: 'bench_soft_sensor.py training day, seed 100, 24 h', samples: 47, r_squared: 0.9741417065456345,
  date: '2026-12-22T04:04:58Z', lab_results: 47, skipped: 0, fitted_by: tse_ident.soft_sensor_fit,
  process_model: thesis_ch6}
