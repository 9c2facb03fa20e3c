# Generated from tse_mpc/scenarios/speed_range.yaml: its staircase (600-6000 s) repeated
# every 6000 s, five times. Run: tse scenario bench/scenarios/speed_range_long.yaml
scenario: speed_range_long
description: 'The speed_range staircase (thesis Fig. 7.11-7.12) five times over, 30900 s of sim time:
  at 50x about 10 min of wall time, for the overload figure of the full graph (every sample, nothing lost).'
graph: closed_loop_{controller}
controller: nmpc_global
controllers:
- npi
- nmpc
- nmpc_blended
- nmpc_tuned
- nmpc_global
- mpc130
duration_s: 30900.0
real_time_factor: 50.0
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
- t: 6600.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 211.57
- t: 7500.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
- t: 8400.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.5
- t: 9300.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.25
- t: 10200.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 208.3
- t: 11100.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.5
- t: 12000.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
- t: 12600.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 211.57
- t: 13500.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
- t: 14400.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.5
- t: 15300.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.25
- t: 16200.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 208.3
- t: 17100.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.5
- t: 18000.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
- t: 18600.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 211.57
- t: 19500.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
- t: 20400.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.5
- t: 21300.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.25
- t: 22200.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 208.3
- t: 23100.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.5
- t: 24000.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
- t: 24600.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 211.57
- t: 25500.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
- t: 26400.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.5
- t: 27300.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.25
- t: 28200.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 208.3
- t: 29100.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 209.5
- t: 30000.0
  set:
    node: '{controller}'
    param: setpoint.melt_temperature
    value: 210.32
report: tse_mpc.speed_range:speed_range_report
