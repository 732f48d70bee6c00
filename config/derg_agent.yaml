# derg_agent parameters (ROS 2 params file; fileversion 1).
# ros2 run derg_ros derg_agent --ros-args -p id:=3 --params-file config/derg_agent.yaml
# Every key is a declared, typed parameter; a wrong type stops the node at start, naming it.
/**:
  ros__parameters:
    scenario: scenarios/fig13.yaml   # world, agents, radio; absolute or under share/derg_ros/config
    mode: goal                       # goal (/cf{i}/goal) | teleop (/wand/pose + offset)
    offset: [0.0, 0.0, 0.0]          # teleop formation offset from the wand [m; world]
    policy: distributed              # distributed (share p^v) | decentralized (share p)
    odom_timeout: 0.05               # odometry older than this holds p^v [s]
    neighbour_timeout: 0.1           # a silent neighbour in range holds p^v after [s]
    diagnostics_rate: 50.0           # [Hz]
    erg:
      dsm: opt_inv                   # trad_lyap (47) | opt_lyap (53) | opt_inv (55)
      kappa_s: 5.4                   # see config/scenarios/fig8.yaml
      epsilon: 0.5                   # eps of P (17)
      delta_alpha: 0.349             # [rad], LMI (50)
      yaw_erg: true
      kappa_s_yaw: 1.8               # [rad/s]
      eta: 0.05                      # [m]
      eta_psi: 0.05                  # [rad]
      s_a: 0.25                      # S_a [m], (38); Fig. 13
      dt: 0.002                      # [s]
      reference_speed_max: 3.0       # [m/s]; the stale-data margin relies on it
      certificate: sampled           # sampled | proven (the proven 12-state set, docs/proven_set.md)
      walls: {kappa: 1.5, zeta: 1.0, delta: 0.01, alpha: 0.0}
      obstacles: {kappa: 20.0, zeta: 1.0, delta: 0.01, alpha: 0.0}
      agents: {kappa: 50.0, zeta: 0.3, delta: 0.01, alpha: 0.2}
