"""Field bridges: OPC UA to the extruder PLC and Modbus RTU/TCP to the loss-in-weight feeder."""
