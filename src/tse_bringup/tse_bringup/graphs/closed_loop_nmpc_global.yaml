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
    # bench/bench_multimodel_speed_range.py --controllers nmpc_global reads these parameters;
    # see the README (speed_range) for how they were chosen
    # global_solver: the bounded Gauss-Newton plans as trf does at about half the compute
    # (docs/multimodel.md)
    # realtime_priority: every thread of the controller under SCHED_FIFO 20, so that the
    # simulator and the recorder beside it on 2 cores do not stretch a step (a warning and
    # normal scheduling where the system refuses it)
    parameters: {variant: global, horizon: 100, control_horizon: 6, move_weight: 0.3,
                 input_weight: 0.01, disturbance_noise_ratio: 0.2,
                 global_solver: gauss_newton, realtime_priority: 20}
    wait_for_subscriptions: [die/melt_temperature, drive/screw_speed, scheduler/weights]
  - name: recorder
    module: tse_bringup.recorder_node
