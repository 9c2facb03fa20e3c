# Tag table of the ZSK-25 PLC (schema tse-plc-tags/1): OPC UA node ids -> interface topics.
# The virtual PLC of tse_sim exposes exactly this address space.  Raw PLC values are scaled as
# topic = scale * raw + offset: barrel zones are Int16 tenths of a degree, torque an Int16 in
# 0.1 % of the rated 164 N*m (2 x 82 N*m, thesis ch. 3), pressures Float, the rest Double.
schema: tse-plc-tags/1
name: zsk25_plc
description: ZSK-25 World Lab extruder PLC (die, location A/B, drive, barrel zones).
namespace_uri: urn:tse:zsk25:plc
stale_timeout_s: 1.0
tags:
  - {topic: die/melt_temperature, node_id: "ns=2;s=ZSK25.Die.MeltTemperature",
     data_type: Double, range: [100.0, 350.0], unit: degC}
  - {topic: die/melt_pressure, node_id: "ns=2;s=ZSK25.Die.MeltPressure",
     data_type: Float, range: [0.0, 5000.0], unit: psi}
  - {topic: zone_a/melt_temperature, node_id: "ns=2;s=ZSK25.ZoneA.MeltTemperature",
     data_type: Double, range: [100.0, 350.0], unit: degC}
  - {topic: zone_a/melt_pressure, node_id: "ns=2;s=ZSK25.ZoneA.MeltPressure",
     data_type: Float, range: [0.0, 5000.0], unit: psi}
  - {topic: zone_b/melt_pressure, node_id: "ns=2;s=ZSK25.ZoneB.MeltPressure",
     data_type: Float, range: [0.0, 5000.0], unit: psi}
  # Numeric node ids for the drive (as many PLCs export them).
  - {topic: drive/screw_speed, node_id: "ns=2;i=2001", data_type: Double,
     range: [0.0, 1300.0], unit: rpm}
  - {topic: drive/torque, node_id: "ns=2;i=2002", data_type: Int16, scale: 0.164,
     range: [0.0, 300.0], unit: N*m}
  - {topic: barrel/zone1/temperature, node_id: "ns=2;s=ZSK25.Barrel.Zone1.Temperature",
     data_type: Int16, scale: 0.1, range: [0.0, 400.0], unit: degC}
  - {topic: barrel/zone2/temperature, node_id: "ns=2;s=ZSK25.Barrel.Zone2.Temperature",
     data_type: Int16, scale: 0.1, range: [0.0, 400.0], unit: degC}
  - {topic: barrel/zone3/temperature, node_id: "ns=2;s=ZSK25.Barrel.Zone3.Temperature",
     data_type: Int16, scale: 0.1, range: [0.0, 400.0], unit: degC}
  - {topic: barrel/zone4/temperature, node_id: "ns=2;s=ZSK25.Barrel.Zone4.Temperature",
     data_type: Int16, scale: 0.1, range: [0.0, 400.0], unit: degC}
  - {topic: barrel/zone5/temperature, node_id: "ns=2;s=ZSK25.Barrel.Zone5.Temperature",
     data_type: Int16, scale: 0.1, range: [0.0, 400.0], unit: degC}
commands:
  # Bounds and rate limit of the bridge itself (last line of defence): looser than every
  # shipped controller's, the MPC's N in [110, 170] rpm, 5 rpm/s (thesis ch. 6) and the
  # multimodel controllers' [95, 165] rpm (ch. 7's 100-160 with 5 rpm of room;
  # test/test_actuator_envelopes.py); 200 rpm is the machine's limit (zone 4 oscillates
  # above it, thesis ch. 3).
  - topic: drive/screw_speed/command
    node_id: "ns=2;s=ZSK25.Drive.SpeedSetpoint"
    data_type: Double
    unit: rpm
    measured_topic: drive/screw_speed
    # The set-point tag read back at every command cycle (10 Hz) and published here: what the
    # drive follows, for the controllers' bumpless start (a contract with them).
    setpoint_topic: drive/screw_speed/setpoint
    readback_tolerance: 0.001
    guard: {low: 90.0, high: 200.0, rate_limit_per_s: 10.0, watchdog_timeout_s: 3.0,
            on_timeout: hold, safe_value: 140.0, max_step_dt_s: 0.2}
