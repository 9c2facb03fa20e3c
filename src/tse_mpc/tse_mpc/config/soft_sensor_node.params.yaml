# Parameters of the melt-index soft sensor (node soft_sensor, tse_mpc.soft_sensor_node): the
# node's defaults, written out. `ros2 param describe /tse/soft_sensor <name>` lists units and
# ranges; the topics are parameters too (read-only) and keep the shared names of
# tse_bringup/lab_result.py.
/**:
  ros__parameters:
    # tse-soft-sensor/1 file (shipped name or path). The shipped soft_sensor_thesis_ch6 was
    # fitted on a simulated training day by bench/bench_soft_sensor.py (tse-ident softsensor
    # fits one from a recorded run).
    soft_sensor_file: soft_sensor_thesis_ch6
    model_file: ''                     # process model; '' = the one the soft-sensor file names
    ts_s: 1.0                          # s, tick (read-only; must equal the file's ts)
    # lab bias: bias += bias_gain * (ln MI_lab - window-mean estimate), windows aligned to
    # the sample, not the arrival (the lab reports ~20 min late)
    bias_gain: 0.5                     # [0, 1]
    outlier_limit_ln: 0.25             # ln units (about 28 %); larger lab errors are rejected
    history_s: 7200.0                  # s, estimate history (read-only): lab delay + margin
    # holds: a missing, stale, NaN or implausible input holds the estimate
    stale_timeout_s: 3.0               # s
    hold_sigma_growth_per_min: 0.02    # ln units per minute of hold (an assumption)
    residual_filter_tau_s: 10.0        # s, filter of the residuals of the published estimate
    warmup_s: 300.0                    # s after the process model starts (at rest under N, F)
    tm_plausible_min: 100.0            # degC
    tm_plausible_max: 350.0
    pm_plausible_min: 0.0              # psi
    pm_plausible_max: 5000.0
    n_plausible_min: 1.0               # rpm
    n_plausible_max: 1200.0
    f_plausible_min: 0.05              # kg/h
    f_plausible_max: 100.0
