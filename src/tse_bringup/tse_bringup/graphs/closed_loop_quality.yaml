graph: closed_loop_quality
description: >-
  Product quality: simulated extruder with its blend feeder and melt-index lab, EWMA filter,
  2x2 MPC on T_m and P_m, melt-index soft sensor, MI controller moving the blend, recorder.
namespace: tse
nodes:
  - name: extruder_sim
    module: tse_sim.sim_node
    params_files: ['tse_sim:config/sim_node.params.yaml']
    wait_for_topics: [die/melt_temperature, die/melt_pressure, feeder/blend]
  - name: ewma_filter
    module: tse_mpc.ewma_filter_node
    wait_for_topics: [die/melt_pressure/filtered]
    wait_for_subscriptions: [die/melt_pressure]
  - name: mpc
    module: tse_mpc.mpc_node
    start_mode: manual
    params_files: ['tse_mpc:config/mpc_node.thesis.params.yaml']
    wait_for_subscriptions: [die/melt_temperature, die/melt_pressure/filtered, drive/screw_speed, feeder/feed_rate]
  - name: soft_sensor
    module: tse_mpc.soft_sensor_node
    params_files: ['tse_mpc:config/soft_sensor_node.params.yaml']
    wait_for_subscriptions: [die/melt_temperature, die/melt_pressure, drive/screw_speed, feeder/feed_rate]
  - name: quality_controller
    module: tse_mpc.quality_controller_node
    start_mode: manual
    wait_for_subscriptions: [quality/melt_index, feeder/blend]
  - name: recorder
    module: tse_bringup.recorder_node
