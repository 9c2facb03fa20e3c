graph: closed_loop_virtual_devices
description: >-
  The MPC closed loop through real field protocols: the simulated extruder behind a virtual
  PLC (OPC UA, 127.0.0.1:4840) and a virtual K-Tron-like feeder (Modbus TCP, 127.0.0.1:5020),
  the PLC and feeder bridges, EWMA filter, MPC and recorder. Same topics as closed_loop_mpc.
namespace: tse
nodes:
  - name: virtual_devices
    module: tse_sim.virtual_devices_node
    parameters:
      profile: thesis_ch6
      seed: 0
      real_time_factor: 1.0
      opcua.port: 4840
      modbus.tcp_port: 5020
    wait_for_topics: [virtual_devices/applied/screw_speed]
  - name: plc_bridge
    module: tse_drivers.plc_bridge_node
    params_files: ['tse_drivers:config/plc_bridge.yaml']
    parameters: {url: 'opc.tcp://127.0.0.1:4840/tse/plc/'}
    wait_for_topics: [die/melt_temperature, die/melt_pressure]
  - name: feeder_bridge
    module: tse_drivers.feeder_bridge_node
    params_files: ['tse_drivers:config/feeder_bridge.yaml']
    parameters: {transport: tcp, port: 5020}
    wait_for_topics: [feeder/feed_rate]
  - name: ewma_filter
    module: tse_mpc.ewma_filter_node
    wait_for_topics: [die/melt_pressure/filtered]
    wait_for_subscriptions: [die/melt_pressure]
  - name: mpc
    module: tse_mpc.mpc_node
    start_mode: auto
    wait_for_subscriptions: [die/melt_temperature, die/melt_pressure/filtered, drive/screw_speed, feeder/feed_rate]
    parameters: {start_auto: true}     # AUTO at once: the bridges then leave remote_waiting
  - name: recorder
    module: tse_bringup.recorder_node
