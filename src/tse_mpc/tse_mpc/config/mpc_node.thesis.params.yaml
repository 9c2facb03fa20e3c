# The thesis's own tuning of the 2x2 MPC (ch. 6; graph closed_loop_mpc, the reproduction of
# Fig. 6.6-6.9, and closed_loop_quality). The node's defaults are the robust tuning chosen on
# the model-mismatch set (tse_mpc.mpc_node); this file sets every value in which the thesis
# differs from them. On the mismatch set this tuning meets the ch. 6 targets on 0 of 11
# plants (docs/results/mismatch.md): the PP's T_m dip takes 308-456 s to return.
/**:
  ros__parameters:
    # eq. 6.6: the thesis drops the N -> P_m path
    model_file: thesis_ch6
    prediction_horizon: 70
    control_horizon: 1
    # Q = diag(3, 1), R = diag(0.01, 0.1) on [u1 = N^1.8, F]
    weights.melt_temperature: 3.0
    weights.melt_pressure: 1.0
    weights.screw_speed_move: 0.01
    weights.feed_rate_move: 0.1
    # set-point steps as the thesis gives them (no filter)
    setpoint_filter.melt_temperature_s: 0.0
    setpoint_filter.melt_pressure_s: 0.0
