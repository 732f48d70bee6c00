# Three agents swap places in the Fig. 12 room: the end-to-end test of the ROS graph.
# Run: derg_run scenarios/swarm3.yaml --out out/swarm3   (or derg_sim for the offline twin)
fileversion: 1
name: swarm3
vehicle_config: ../crazyflie.yaml
duration: 14.0                        # [s]
agent_shape: cylinder

erg:
  dsm: opt_inv
  kappa_s: {trad_lyap: 2.5, opt_lyap: 9.45, opt_inv: 5.4}   # see fig8.yaml
  yaw_erg: true
  walls: {kappa: 1.5, zeta: 1.0, delta: 0.01}
  s_a: 0.55
  agents: {kappa: 50.0, zeta: 1.5, delta: 0.1, alpha: 0.1}

radio: {policy: distributed, rate: 100.0, delay: 0.0, loss: 0.0, timeout: 0.1}

world:
  walls:
    - {normal: [-1.0, 0.0, 0.0], offset: 4.8}
    - {normal: [1.0, 0.0, 0.0], offset: 4.8}
    - {normal: [0.0, -1.0, 0.0], offset: 2.0}
    - {normal: [0.0, 1.0, 0.0], offset: 1.5}

agents:                               # a triangle turns by 120 degrees
  - {id: 1, start: [-2.0, -0.9, 1.0], goals: [{t: 1.0, position: [2.0, -0.9, 1.0]}]}
  - {id: 2, start: [2.0, -0.9, 1.0], goals: [{t: 1.0, position: [0.0, 0.4, 1.2]}]}
  - {id: 3, start: [0.0, 0.4, 1.2], goals: [{t: 1.0, position: [-2.0, -0.9, 1.0]}]}
