graph: closed_loop_pi
description: Simulated extruder, EWMA filter, decentralised PI baseline and recorder.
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
  - name: pi
    module: tse_mpc.pi_node
    start_mode: manual
    wait_for_subscriptions: [die/melt_temperature, die/melt_pressure/filtered, drive/screw_speed, feeder/feed_rate]
  - name: recorder
    module: tse_bringup.recorder_node
