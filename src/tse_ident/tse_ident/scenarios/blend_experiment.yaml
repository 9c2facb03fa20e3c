scenario: blend_experiment
description: >-
  The steady-state blend runs of thesis sec. 4.4.2 on the simulated extruder: 30, 50 and 70 %
  HDPE1 in HDPE2 at 150 rpm and 5 kg/h, 20 containers of 50 s at the die (7, 7, 6) taken
  10 min after each blend change, their melt index and viscosity from the lab 20 min later;
  then the log-log correlation of MI and viscosity with six process outputs (Fig. 4.3-4.4)
  and the ranked controlled-variable recommendation (sec. 4.6.1).
graph: sim_recorded
duration_s: 4260.0             # the last container ends at 2990 s, its result at 4190 s
real_time_factor: 50.0
overrides:
  extruder_sim:
    lab.interval_s: 0.0        # containers on demand only (the actions below)
actions:
  - {t: 0.0, publish: {topic: drive/screw_speed/command, value: 149.0}}   # 150 rpm actual (+1 rpm drive offset)
  - {t: 0.0, publish: {topic: feeder/feed_rate/command, value: 5.0}}
  - {t: 0.0, publish: {topic: feeder/blend/command, value: 0.3}}
  - {t: 600.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 660.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 720.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 780.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 840.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 900.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 960.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 1020.0, publish: {topic: feeder/blend/command, value: 0.5}}
  - {t: 1620.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 1680.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 1740.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 1800.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 1860.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 1920.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 1980.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 2040.0, publish: {topic: feeder/blend/command, value: 0.7}}
  - {t: 2640.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 2700.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 2760.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 2820.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 2880.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
  - {t: 2940.0, call: {service: extruder_sim/lab/sample, type: Trigger}}
report: tse_ident.blend_experiment_report:blend_experiment_report
