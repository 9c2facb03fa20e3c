scenario: pm_step_virtual_devices
description: P_m set-point 350 -> 370 psi after 2 min (thesis Fig. 6.7); T_m held at 211 degC. Through the virtual PLC (OPC UA) and feeder (Modbus TCP) and the bridges, real time.
graph: closed_loop_virtual_devices
controller: mpc
duration_s: 900.0
real_time_factor: 1.0
actions:
  - {t: 5.0, call: {service: '{controller}/enable', type: SetBool, data: true}}
  - {t: 120.0, set: {node: '{controller}', param: setpoint.melt_pressure, value: 370.0}}
report: tse_mpc.closed_loop_report:closed_loop_report
