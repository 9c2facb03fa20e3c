graph: closed_loop_mpc_robust
description: Simulated extruder, EWMA filter, the 2x2 MPC with its default tuning, the robust one (coupled model, long horizon, T_m set-point filter; every ch. 6 target on every plant of the mismatch set), recorder.
namespace: tse
nodes:
  - name: extruder_sim
    module: tse_sim.sim_node
    params_files: ['tse_sim:config/sim_node.params.yaml']
    wait_for_topics: [die/melt_temperature, die/melt_pressure]
  - name: ewma_filter
    module: tse_mpc.ewma_filter_node
    wait_for_topics: [die/melt_pressure/filtered]
    wait_for_subscriptions: [die/melt_pressure]
  - name: mpc_robust
    module: tse_mpc.mpc_node
    start_mode: manual
    wait_for_subscriptions: [die/melt_temperature, die/melt_pressure/filtered, drive/screw_speed, feeder/feed_rate]
  - name: recorder
    module: tse_bringup.recorder_node
