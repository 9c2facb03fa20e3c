scenario: grade_change
description: >-
  Grade change on the closed_loop_quality graph (issue 12): the line is brought to the 30 %
  HDPE1 grade (MI 1.83 g/10 min) under the MPC and the MI controller, then the operator asks
  for the 70 % grade (MI 3.21) at 40 min and for the 30 % grade again at 2 h 10 min. The MPC
  set-points are the grades' recipes (the steady T_m and P_m of the simulated grades at
  140 rpm and 6 kg/h: `python -m tse_sim.material`). Scored on the simulator's true MI.
graph: closed_loop_quality
duration_s: 12600.0
real_time_factor: 50.0
actions:
  - {t: 0.0, publish: {topic: feeder/blend/command, value: 0.3}}
  - {t: 0.0, set: {node: mpc, param: setpoint.melt_temperature, value: 215.3}}
  - {t: 0.0, set: {node: mpc, param: setpoint.melt_pressure, value: 598.9}}
  - {t: 600.0, call: {service: mpc/enable, type: SetBool, data: true}}
  - {t: 900.0, call: {service: quality_controller/enable, type: SetBool, data: true}}
  - {t: 2400.0, set: {node: quality_controller, param: setpoint.melt_index, value: 3.21}}
  - {t: 2400.0, set: {node: mpc, param: setpoint.melt_temperature, value: 212.84}}
  - {t: 2400.0, set: {node: mpc, param: setpoint.melt_pressure, value: 440.6}}
  - {t: 7800.0, set: {node: quality_controller, param: setpoint.melt_index, value: 1.83}}
  - {t: 7800.0, set: {node: mpc, param: setpoint.melt_temperature, value: 215.3}}
  - {t: 7800.0, set: {node: mpc, param: setpoint.melt_pressure, value: 598.9}}
report: tse_mpc.quality_report:quality_report
