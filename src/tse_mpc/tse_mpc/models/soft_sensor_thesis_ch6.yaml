# PLACEHOLDER soft-sensor file (schema tse-soft-sensor/1): replace it with a fit on a
# simulated training run (the planned `tse ident softsensor` command; tse_ident.soft_sensor_fit).
# Written by tse_ident.soft_sensor_fit.fit_soft_sensor on SYNTHETIC data, not on the simulator:
#   - T_m, P_m: the thesis_ch6 process model itself (N steps 125-155 rpm, F steps 5-7 kg/h every
#     10-20 min; noise 0.1 degC, 2 psi at 1 s), plus an ASSUMED material effect
#     T_m += 8 ln(eta/eta_ref), P_m += 350 (eta/eta_ref - 1), with
#     eta = eta_ref (MI/4.9)^-0.545 and eta_ref = 917 Pa*s (the exponent from the thesis's
#     blend viscosities 1570/1155 Pa*s at 30/70 % HDPE1 with log-mixed MI 1.83/3.21;
#     eta_ref their power law extrapolated to HDPE1, MI 4.9);
#   - MI between 1.5 and 6.0 g/10 min (two slow sines, 5 h and 1.7 h), lab results every 30 min
#     on 50 s containers, 3 % noise on MI and 2 % on the viscosity.
# Expected values of that law: c0 = ln 4.9 = 1.589, a_T = -1/(8 * 0.545) = -0.229 per degC,
# a_P = 0 per psi; d0 = ln 917 = 6.821, e_T = 0.125, e_P = 0; per_ln_melt_index = -0.545.
schema: tse-soft-sensor/1
name: soft_sensor_thesis_ch6
description: 'PLACEHOLDER, to be replaced by a fit on a simulated training run. Fitted on synthetic
  data: the thesis_ch6 process model driven by random N and F steps, plus an assumed material effect
  T_m += 8 ln(eta/eta_ref), P_m += 350 (eta/eta_ref - 1), eta = 917 Pa*s (MI/4.9)^-0.545; lab results
  every 30 min, 50 s containers, 3 % (MI) and 2 % (viscosity) noise.'
ts: 1.0
process_model: {name: thesis_ch6, file: thesis_ch6}
regressors: ['1', r_T, r_P]
melt_index:
  coefficients: [1.585315988077918, -0.19191485386089438, -0.00061233564512439]
  covariance:
  - [7.798111790731898e-05, -0.00024360243906436065, 3.961824058043311e-06]
  - [-0.00024360243906436065, 0.0019401185116482745, -3.357230910331548e-05]
  - [3.961824058043311e-06, -3.357230910331548e-05, 5.831965750260995e-07]
  residual_sigma: 0.03008767750518443
  r_squared: 0.9935079557706463
  samples: 48
viscosity:
  coefficients: [6.824256640099917, 0.14017400523029383, -0.0002660908635123693]
  covariance:
  - [4.075121493681529e-05, -0.0001273012701003161, 2.07036200639047e-06]
  - [-0.0001273012701003161, 0.0010138632093610006, -1.7544149416021704e-05]
  - [2.07036200639047e-06, -1.7544149416021704e-05, 3.0476568709298444e-07]
  residual_sigma: 0.021750248220559317
  r_squared: 0.9888222193968138
  samples: 48
  per_ln_melt_index: -0.5458678146169471
provenance: {record: 'synthetic: thesis_ch6 process model + assumed material law, 24 h, seed 6', samples: 48,
  r_squared: 0.9935079557706463, date: '2026-12-22T00:00:00Z', lab_results: 48, skipped: 0, fitted_by: tse_ident.soft_sensor_fit,
  process_model: thesis_ch6}
