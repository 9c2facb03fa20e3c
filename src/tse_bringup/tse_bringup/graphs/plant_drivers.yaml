graph: plant_drivers
description: >-
  The real line: PLC bridge (OPC UA) and feeder bridge (Modbus), EWMA filter, MPC (starts in
  manual; switch with `mpc/enable`) and recorder, on wall time. Edit the bridges' params files
  (tse_drivers/config/plc_bridge.yaml, feeder_bridge.yaml) for the plant's addresses.
namespace: tse
nodes:
  - name: plc_bridge
    module: tse_drivers.plc_bridge_node
    params_files: ['tse_drivers:config/plc_bridge.yaml']
    parameters: {use_sim_time: false}
    wait_for_topics: [die/melt_temperature, die/melt_pressure]
  - name: feeder_bridge
    module: tse_drivers.feeder_bridge_node
    params_files: ['tse_drivers:config/feeder_bridge.yaml']
    parameters: {use_sim_time: false}
    wait_for_topics: [feeder/feed_rate]
  - name: ewma_filter
    module: tse_mpc.ewma_filter_node
    parameters: {use_sim_time: false}
  - name: mpc
    module: tse_mpc.mpc_node
    start_mode: manual
    parameters: {use_sim_time: false}
  - name: recorder
    module: tse_bringup.recorder_node
    parameters: {use_sim_time: false}
