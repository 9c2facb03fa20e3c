scenario: open_loop_steps
description: >-
  Simulated extruder with the recorder, open loop: screw speed 140 -> 150 rpm at 1 min,
  feed 6 -> 7 kg/h at 5 min, both back at 9 min (the thesis's step tests, ch. 4).
graph: sim_recorded
duration_s: 780.0
real_time_factor: 50.0
actions:
  - {t: 0.0, publish: {topic: drive/screw_speed/command, value: 140.0}}
  - {t: 0.0, publish: {topic: feeder/feed_rate/command, value: 6.0}}
  - {t: 60.0, publish: {topic: drive/screw_speed/command, value: 150.0}}
  - {t: 300.0, publish: {topic: feeder/feed_rate/command, value: 7.0}}
  - {t: 540.0, publish: {topic: drive/screw_speed/command, value: 140.0}}
  - {t: 540.0, publish: {topic: feeder/feed_rate/command, value: 6.0}}
report: tse_bringup.open_loop_report:open_loop_report
