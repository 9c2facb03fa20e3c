scenario: speed_range
description: T_m set-point staircase that takes N across the three ch. 7 regimes and back (Fig. 7.11-7.12), on the thesis_ch7 plant.
graph: closed_loop_{controller}
controller: nmpc
controllers:
- npi
- nmpc
- nmpc_blended
- nmpc_tuned
- nmpc_global
- mpc130
duration_s: 6900.0
real_time_factor: 20.0
actions:
- t: 5.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
- t: 5.0
  call:
    service: '{controller}/enable'
    type: SetBool
    data: true
- t: 600.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 211.57
- t: 1500.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
- t: 2400.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.5
- t: 3300.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.25
- t: 4200.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 208.3
- t: 5100.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.5
- t: 6000.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
report: tse_mpc.speed_range:speed_range_report
