graph: closed_loop_mpc
description: Simulated extruder, EWMA filter, 2x2 MPC with the thesis tuning and recorder (thesis ch. 6).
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
  - name: mpc
    module: tse_mpc.mpc_node
    start_mode: manual
    params_files: ['tse_mpc:config/mpc_node.thesis.params.yaml']
    wait_for_subscriptions: [die/melt_temperature, die/melt_pressure/filtered, drive/screw_speed, feeder/feed_rate]
  - name: recorder
    module: tse_bringup.recorder_node
