graph: sim
description: Simulated ZSK-25 extruder alone (publishes /clock and every measurement topic).
namespace: tse
nodes:
  - name: extruder_sim
    module: tse_sim.sim_node
    params_files: ['tse_sim:config/sim_node.params.yaml']
    wait_for_topics: [die/melt_temperature, die/melt_pressure]
