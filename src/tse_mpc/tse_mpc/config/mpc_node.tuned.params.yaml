# The project's tuning of the 2x2 MPC (graph closed_loop_mpc_tuned, `--controller mpc_tuned`).
# It sets every value in which it differs from the node's defaults (the robust tuning,
# tse_mpc.mpc_node). Chosen with bench/bench_mpc_tuning.py (5 seeds, the scenario
# metrics) so that the MPC beats the SIMC PI baseline on the IAE of both controlled variables
# in regulation, tm_step, pm_step and pp_disturbance; see the README's MPC section.
/**:
  ros__parameters:
    # The thesis drops the N -> P_m path (eq. 6.6); without it the filter reads the pressure
    # transient of every speed move as a disturbance and the feed loop chases it (24 s dead
    # time), which doubles the P_m excursion of a fast T_m step.
    model_file: thesis_ch6_coupled
    # 1 degC of T_m costs as much as 55 psi of P_m (sqrt(3 / 0.001)); the pressure loop stays
    # as fast as the feed rate limit allows, because a feed move's effect on P_m (about
    # 45 psi per kg/h for 45 of the 70 samples) still dwarfs the feed move weight.
    weights.melt_temperature: 3.0
    weights.melt_pressure: 0.001
    # 100x lighter than the thesis on moves of u1 = N^1.8 (about 94 units per rpm at 140 rpm):
    # the speed loop then settles a 1 degC step in about 50 s instead of about 140 s.
    weights.screw_speed_move: 0.0001
    weights.feed_rate_move: 0.1
    prediction_horizon: 70
    control_horizon: 1
    # set-point steps unfiltered (the node's default filters T_m set-point changes, 120 s)
    setpoint_filter.melt_temperature_s: 0.0
