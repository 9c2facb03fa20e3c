graph: closed_loop_mpc130
description: thesis_ch7 plant, a single linear MPC designed at 130 rpm (regime 2), recorder.
namespace: tse
nodes:
  - name: extruder_sim
    module: tse_sim.sim_node
    params_files: ['tse_sim:config/sim_node.params.yaml']
    parameters: {profile: thesis_ch7}
    wait_for_topics: [die/melt_temperature]
  - name: mpc130
    module: tse_mpc.nmpc_node
    # the thesis's n-MPC tuning (the node's defaults are the shipped global n-MPC)
    params_files: ['tse_mpc:config/nmpc_node.thesis.params.yaml']
    start_mode: manual
    wait_for_subscriptions: [die/melt_temperature, drive/screw_speed]
    parameters: {regimes: [regime2]}
  - name: recorder
    module: tse_bringup.recorder_node
