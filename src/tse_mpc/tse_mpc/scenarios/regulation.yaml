scenario: regulation
description: >-
  20 min at the nominal point (T_m 211 degC, P_m 350 psi) with the slow T_m heat-loss drift
  and the plant's noise (thesis Fig. 6.4); manual -> auto transfer at 5 s.
graph: closed_loop_{controller}
controller: mpc
controllers: [mpc, mpc_tuned, mpc_robust, pi]
duration_s: 1200.0
real_time_factor: 20.0
actions:
  - {t: 5.0, call: {service: '{controller}/enable', type: SetBool, data: true}}
report: tse_mpc.closed_loop_report:closed_loop_report
