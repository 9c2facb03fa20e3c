# Parameters of plc_bridge (ROS 2 params file; every key is declared by the node).
# Defaults for the virtual PLC of tse_sim on this machine; for a real PLC set url, security.*
/**:
  ros__parameters:
    tag_table: plc_tags
    url: opc.tcp://127.0.0.1:4840/tse/plc/
    acquisition: subscription
    publishing_interval_ms: 100.0
    sampling_interval_ms: 100.0
    poll_period_s: 0.1
    request_timeout_s: 2.0
    connect_timeout_s: 5.0
    health_check_s: 1.0
    command_period_s: 0.1
    one_way: false
    command_mode: remote
    write_on_command: true
    min_command_interval_s: 0.02
    # SCHED_FIFO priority of every thread of the bridge (0: normal); 20 took the sensor ->
    # actuator p99 at load 3 below 10 ms (docs/drivers.md#latency); needs CAP_SYS_NICE
    realtime_priority: 0
    # nice value of every thread (0: normal; below 0 favours the bridge without starving
    # other processes, needs CAP_SYS_NICE; no effect under realtime_priority)
    nice: 0
    max_clock_skew_s: 1.0
    max_age_s: 2.0
    require_source_timestamp: true
    accept_uncertain: false
    reconnect.initial_s: 0.5
    reconnect.factor: 2.0
    reconnect.max_s: 2.0
    reconnect.jitter: 0.1
    seed: 0
    security.policy: None
    security.mode: None
    security.certificate: ''
    security.private_key: ''
    security.private_key_password: ''
    security.server_certificate: ''
    security.username: ''
    security.password: ''
    security.application_uri: urn:tse:plc_bridge
