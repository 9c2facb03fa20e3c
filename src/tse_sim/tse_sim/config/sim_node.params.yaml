# Parameters of the simulated extruder (node extruder_sim). `ros2 param describe` lists all.
/**:
  ros__parameters:
    profile: thesis_ch6          # packaged profile (thesis_ch6 | thesis_ch7) or a YAML path
    seed: 0                      # seed of every noise source
    noise: true                  # false: deterministic plant
    real_time_factor: 1.0        # sim seconds per wall second (1..200)
    event:
      die_blockage:
        pressure_jump_psi: 100.0   # die blockage event size
