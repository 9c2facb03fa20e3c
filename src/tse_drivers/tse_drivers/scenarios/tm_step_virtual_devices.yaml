scenario: tm_step_virtual_devices
description: T_m set-point 211 -> 212 degC after 2 min (thesis Fig. 6.6); P_m held at 350 psi. Through the virtual PLC (OPC UA) and feeder (Modbus TCP) and the bridges, real time.
graph: closed_loop_virtual_devices
controller: mpc
duration_s: 900.0
real_time_factor: 1.0
actions:
  - {t: 5.0, call: {service: '{controller}/enable', type: SetBool, data: true}}
  - {t: 120.0, set: {node: '{controller}', param: setpoint.melt_temperature, value: 212.0}}
report: tse_mpc.closed_loop_report:closed_loop_report
