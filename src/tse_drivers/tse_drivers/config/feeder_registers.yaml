# Register map of the loss-in-weight feeder (schema tse-feeder-registers/1), modelled on a
# K-Tron KCM/KSL-type controller: IEEE-754 floats over two registers with the low word first
# (configurable, devices differ), status and alarm words, a scaled integer.  The virtual
# feeder of tse_sim serves exactly this map.
schema: tse-feeder-registers/1
name: ktron_like
description: Loss-in-weight feeder, set-point written, actual feed rate read back (thesis ch. 3).
device_id: 1
stale_timeout_s: 1.0
max_block_gap: 4
fields:
  - {name: setpoint, address: 0, kind: float32, word_order: little, access: rw,
     unit: kg/h, range: [0.0, 25.0]}
  - {name: actual_feed_rate, address: 2, kind: float32, word_order: little,
     unit: kg/h, range: [0.0, 25.0], topic: feeder/feed_rate}
  - {name: motor_speed, address: 4, kind: uint16, scale: 0.1, unit: '%',
     range: [0.0, 110.0]}
  - name: status
    address: 8
    kind: bits16
    bits: {running: 0, remote: 1, alarm: 2, gravimetric: 3}
  - name: alarms
    address: 9
    kind: bits16
    bits: {drive_fault: 0, low_level: 1, deviation: 2, interlock: 3}
command:
  field: setpoint
  topic: feeder/feed_rate/command
  # The set-point register as read at every poll (10 Hz), published for the controllers'
  # bumpless start (a contract with them).
  setpoint_topic: feeder/feed_rate/setpoint
  readback_tolerance: 0.001
  # The bridge's own limits: looser than the MPC's F in [2, 10] kg/h, 0.1 kg/h per s.
  guard: {low: 1.0, high: 12.0, rate_limit_per_s: 0.5, watchdog_timeout_s: 3.0,
          on_timeout: hold, safe_value: 6.0, max_step_dt_s: 0.2}
