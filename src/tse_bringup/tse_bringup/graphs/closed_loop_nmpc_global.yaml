graph: closed_loop_nmpc_global
description: thesis_ch7 plant, fuzzy scheduler, n-MPC on the global model eq. 7.3 (nonlinear, 400 s horizon, 6 move blocks), recorder.
namespace: tse
nodes:
  - name: extruder_sim
    module: tse_sim.sim_node
    params_files: ['tse_sim:config/sim_node.params.yaml']
    parameters: {profile: thesis_ch7}
    wait_for_topics: [die/melt_temperature]
  - name: scheduler
    module: tse_mpc.scheduler_node
    wait_for_topics: [scheduler/weights]
  - name: nmpc_global
    module: tse_mpc.nmpc_node
    start_mode: manual
    # the node's defaults are this controller (global model eq. 7.3, Gauss-Newton planner,
    # P 100, 6 move blocks, move weight 0.15, ratio 0.2: why, tse_mpc.nmpc_node.nmpc_specs);
    # bench/bench_multimodel_speed_range.py --controllers nmpc_global builds it from this
    # node's parameters.
    # not realtime_priority here: under SCHED_FIFO beside a simulator at x50 and two busy
    # loops the controller's 500 Hz (wall) of sim-time traffic starved the simulator and the
    # runs went invalid (docs/design-notes/2026-12-24-realtime-priority.md). step_priority
    # 20: SCHED_FIFO only while a step computes (at 20x step p99 4.6-8.5 ms against 10-21 ms
    # at the normal policy); nice -10: the rest of the node's threads favoured without
    # starving anyone (at 20x no held set-point jump at the drive in 3 of 3 seeds, against
    # 1 of 3). Both fall back to the normal policy, with a warning, where not granted.
    parameters: {step_priority: 20, nice: -10}
    wait_for_subscriptions: [die/melt_temperature, drive/screw_speed, scheduler/weights]
  - name: recorder
    module: tse_bringup.recorder_node
