graph: ident_excitation
description: >-
  Identification experiment (thesis ch. 4-5): simulated extruder, the excitation node playing
  an RBS into one command (designed from its design.* parameters, or from sequence files), and
  the recorder. Open loop; the recorder keeps the measurements, the commands and the
  excitation metadata.
namespace: tse
nodes:
  - name: extruder_sim
    module: tse_sim.sim_node
    params_files: ['tse_sim:config/sim_node.params.yaml']
    wait_for_topics: [die/melt_temperature, die/melt_pressure]
  - name: excitation
    module: tse_ident.excitation_node
    parameters:
      exit_when_done: false      # stay up after the sequence (the launcher stops the graph)
      period_s: 0.5              # command period in sim time: 2 Hz is enough for 60 s holds
      start_delay_s: 60.0        # one minute at the nominal point before the first value
  - name: recorder
    module: tse_bringup.recorder_node
    parameters:
      # what identification needs: the die signals, the actuators, the excitation metadata;
      # a scenario adds the command topic its excitation node publishes (a topic the
      # recorder discovers only after the start costs samples at 100-200x real time)
      topics: [die/melt_temperature, die/melt_pressure, drive/screw_speed, feeder/feed_rate,
               'excitation/*', events]
      fsync: false               # a simulation run: flushed every 0.25 s is enough
