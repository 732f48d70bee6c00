# Crazyswarm2's crazyflies.yaml schema (its crazyflie/config/crazyflies.yaml): the nine
# drones of scenarios/fig13.yaml as virtual Crazyflies on UDP (derg_virtual_cf serves them;
# crazyflie_bridge flies them). For real drones: radio URIs (radio://0/80/2M/E7E7E7E7<id>)
# and the initial positions where they stand. docs/crazyflies.md.
fileversion: 1
robots:
  cf1:
    enabled: true
    uri: udp://127.0.0.1:19850
    initial_position: [-1.2, -0.9, 0.0]    # [m; world], on the floor beneath its start
    type: cf21
  cf2:
    enabled: true
    uri: udp://127.0.0.1:19851
    initial_position: [0.0, -0.9, 0.0]    # [m; world], on the floor beneath its start
    type: cf21
  cf3:
    enabled: true
    uri: udp://127.0.0.1:19852
    initial_position: [1.2, -0.9, 0.0]    # [m; world], on the floor beneath its start
    type: cf21
  cf4:
    enabled: true
    uri: udp://127.0.0.1:19853
    initial_position: [-1.2, 0.1, 0.0]    # [m; world], on the floor beneath its start
    type: cf21
  cf5:
    enabled: true
    uri: udp://127.0.0.1:19854
    initial_position: [0.0, 0.1, 0.0]    # [m; world], on the floor beneath its start
    type: cf21
  cf6:
    enabled: true
    uri: udp://127.0.0.1:19855
    initial_position: [1.2, 0.1, 0.0]    # [m; world], on the floor beneath its start
    type: cf21
  cf7:
    enabled: true
    uri: udp://127.0.0.1:19856
    initial_position: [-1.2, 1.1, 0.0]    # [m; world], on the floor beneath its start
    type: cf21
  cf8:
    enabled: true
    uri: udp://127.0.0.1:19857
    initial_position: [0.0, 1.1, 0.0]    # [m; world], on the floor beneath its start
    type: cf21
  cf9:
    enabled: true
    uri: udp://127.0.0.1:19858
    initial_position: [1.2, 1.1, 0.0]    # [m; world], on the floor beneath its start
    type: cf21
robot_types:
  cf21:
    motion_capture:
      enabled: false   # true: /cf{i}/pose (mocap) goes to the estimator
    big_quad: false
    battery:
      voltage_warning: 3.4   # [V] below it (1 s mean): the agent holds, the drone lands
      voltage_critical: 3.2  # [V] below it: motors stopped
all:
  firmware_params:
    commander:
      enHighLevel: 0
