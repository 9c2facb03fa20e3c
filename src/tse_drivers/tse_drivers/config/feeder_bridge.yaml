# Parameters of feeder_bridge (ROS 2 params file; every key is declared by the node).
# Defaults for the virtual feeder of tse_sim over Modbus TCP; for the RS-232 line set
# transport: rtu, serial_port, baudrate, parity (none | even | odd), stopbits.
/**:
  ros__parameters:
    register_map: feeder_registers
    transport: tcp
    host: 127.0.0.1
    port: 5020
    serial_port: ''
    baudrate: 19200
    parity: even
    stopbits: 1
    poll_period_s: 0.1
    timeout_s: 0.25
    retries: 2
    request_spacing_s: 0.0
    turnaround_s: 0.02
    reconnect_after_failures: 5
    command_mode: remote
    write_on_command: true
    min_command_interval_s: 0.02
    # SCHED_FIFO priority of every thread of the bridge (0: normal); 20 took the sensor ->
    # actuator p99 at load 3 below 10 ms (docs/drivers.md#latency); needs CAP_SYS_NICE
    realtime_priority: 0
    # nice value of every thread (0: normal; below 0 favours the bridge without starving
    # other processes, needs CAP_SYS_NICE; no effect under realtime_priority)
    nice: 0
    reconnect.initial_s: 0.5
    reconnect.factor: 2.0
    reconnect.max_s: 2.0
    reconnect.jitter: 0.1
    seed: 0
