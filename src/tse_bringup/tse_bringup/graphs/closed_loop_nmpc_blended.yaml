graph: closed_loop_nmpc_blended
description: thesis_ch7 plant, fuzzy scheduler, n-MPC blending the local models into one prediction model, recorder.
namespace: tse
nodes:
  - name: extruder_sim
    module: tse_sim.sim_node
    params_files: ['tse_sim:config/sim_node.params.yaml']
    parameters: {profile: thesis_ch7}
    wait_for_topics: [die/melt_temperature]
  - name: scheduler
    module: tse_mpc.scheduler_node
    wait_for_topics: [scheduler/weights]
  - name: nmpc_blended
    module: tse_mpc.nmpc_node
    # the thesis's n-MPC tuning (the node's defaults are the shipped global n-MPC)
    params_files: ['tse_mpc:config/nmpc_node.thesis.params.yaml']
    start_mode: manual
    wait_for_subscriptions: [die/melt_temperature, drive/screw_speed, scheduler/weights]
    parameters: {variant: blended}
  - name: recorder
    module: tse_bringup.recorder_node
