scenario: pp_disturbance
description: >-
  A handful of polypropylene added to the feed 5 min after the controller starts (thesis
  Fig. 6.5): T_m falls, P_m rises; the controller brings both back.
graph: closed_loop_{controller}
controller: mpc
controllers: [mpc, mpc_tuned, mpc_robust, pi]
duration_s: 1200.0
real_time_factor: 20.0
actions:
  - {t: 5.0, call: {service: '{controller}/enable', type: SetBool, data: true}}
  - {t: 305.0, call: {service: extruder_sim/event/polypropylene, type: Trigger}}
report: tse_mpc.closed_loop_report:closed_loop_report
