graph: sim_recorded
description: Simulated extruder with the rosbag2 recorder (open loop; commands from the operator).
namespace: tse
nodes:
  - name: extruder_sim
    module: tse_sim.sim_node
    params_files: ['tse_sim:config/sim_node.params.yaml']
    wait_for_topics: [die/melt_temperature, die/melt_pressure]
  - name: recorder
    module: tse_bringup.recorder_node
