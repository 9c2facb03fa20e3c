# The robust tuning of the 2x2 MPC (graph closed_loop_mpc_robust, `--controller mpc_robust`):
# chosen on the ch. 6 model-mismatch set (bench/bench_mismatch.py, tse_sim/mismatch_set.py)
# so that tm_step, pm_step and pp_disturbance meet their targets on every plant of the set,
# not only on the model. See docs/design-notes/2026-12-25-ch6-robust-tuning.md.
/**:
  ros__parameters:
    # keeps the N -> P_m path the thesis drops: the controller then knows that a speed move
    # pushes P_m and weighs it (0.05 below).
    model_file: thesis_ch6_coupled
    # 300 s: the feed's effect on T_m (56 s dead time, a 99 s lag) lies inside the horizon;
    # at the thesis's 70 s the controller did not see it and, with a real P_m weight, held
    # T_m off its set-point.
    prediction_horizon: 300
    control_horizon: 1
    weights.melt_temperature: 3.0
    weights.melt_pressure: 0.05
    # 10x lighter than the thesis on moves of u1 = N^1.8: the polypropylene's T_m dip is back
    # within 0.2 degC in about 250 s (the thesis tuning: 308-456 s on the set).
    weights.screw_speed_move: 0.001
    weights.feed_rate_move: 0.1
    # a T_m set-point change is approached along a 120 s first-order path, so N moves
    # slowly enough for P_m to stay inside its noise; disturbances are rejected as fast as
    # without it (the filter acts on the set-point only).
    setpoint_filter.melt_temperature_s: 120.0
