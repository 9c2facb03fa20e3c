scenario: tm_step
description: T_m set-point 211 -> 212 degC after 2 min (thesis Fig. 6.6); P_m held at 350 psi.
graph: closed_loop_{controller}
controller: mpc
controllers: [mpc, mpc_tuned, mpc_robust, pi]
duration_s: 900.0
real_time_factor: 20.0
actions:
  - {t: 5.0, call: {service: '{controller}/enable', type: SetBool, data: true}}
  - {t: 120.0, set: {node: '{controller}', param: setpoint.melt_temperature, value: 212.0}}
report: tse_mpc.closed_loop_report:closed_loop_report
