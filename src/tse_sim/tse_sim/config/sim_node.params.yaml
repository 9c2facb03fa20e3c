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
    lab:                         # simulated MI lab (profiles with a material section)
      interval_s: 1800.0         # a container every 30 min (0: on demand only, ~/lab/sample)
      delay_s: 1200.0            # result 20 min after the container is full
      container_s: 50.0          # 50 s containers, as in the thesis's blend runs
      repeatability_pct: 3.0     # +-3 % as a 2-sigma band
