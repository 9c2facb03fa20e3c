# The thesis's own n-MPC (section 7.5.3: the local MPC moves fused with the scheduler's
# weights, P 10, M 1, weights 1 / 1 / 0.01), loaded by the graphs that reproduce ch. 7
# (closed_loop_nmpc, closed_loop_nmpc_blended, closed_loop_nmpc_tuned, closed_loop_mpc130).
# The node's defaults are the shipped n-MPC on the global model eq. 7.3, chosen on the ch. 7
# mismatch set (tse_mpc.nmpc_node); this file sets every value in which the thesis differs
# from them. On that set it meets the target (IAE <= 1.1 x the n-PI's, TV(N) <= a third of
# it) on 2 of 10 plants, the global n-MPC on 10 of 10; on the nominal plant its IAE over
# speed_range is 1707.4 degC*s against the n-PI's 1438.3 and the global's 869.4
# (docs/results/mismatch_ch7.md).
/**:
  ros__parameters:
    variant: fused
    horizon: 10
    control_horizon: 1
    move_weight: 1.0
    disturbance_noise_ratio: 1.0
    global_solver: trf
