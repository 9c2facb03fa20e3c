graph: closed_loop_nmpc_tuned
description: thesis_ch7 plant, fuzzy scheduler, n-MPC with the project tuning (move weight 0.5 instead of the thesis 1.0), recorder.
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
  - name: nmpc_tuned
    module: tse_mpc.nmpc_node
    # the thesis's n-MPC tuning (the node's defaults are the shipped global n-MPC)
    params_files: ['tse_mpc:config/nmpc_node.thesis.params.yaml']
    start_mode: manual
    # bench/bench_multimodel_speed_range.py --move-weight 0.5: lower IAE than the n-PI on
    # every seed with the hour-scale wander on (the thesis's 1.0 is not); see the README
    parameters: {move_weight: 0.5}
    wait_for_subscriptions: [die/melt_temperature, drive/screw_speed, scheduler/weights]
  - name: recorder
    module: tse_bringup.recorder_node
