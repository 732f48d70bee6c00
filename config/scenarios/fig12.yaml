# Fig. 12: five agents from a pentagon to a line and back, crossing each other (section 8.4.2).
# Run with --policy distributed (share p^v) and --policy decentralized (share p).
# The paper gives no coordinates; these are ours: agents cross to the opposite end of the line.
fileversion: 1
name: fig12
vehicle_config: ../crazyflie.yaml
duration: 61.0                        # [s]
agent_shape: cylinder                 # cylinder (xy distance) | sphere

erg:
  dsm: opt_inv
  kappa_s: {trad_lyap: 2.5, opt_lyap: 9.45, opt_inv: 5.4}   # see fig8.yaml
  yaw_erg: true
  walls: {kappa: 1.5, zeta: 1.0, delta: 0.01}
  s_a: 0.55                           # S_a [m], eq. (38)
  agents: {kappa: 50.0, zeta: 1.5, delta: 0.1, alpha: 0.1}   # kappa_a, zeta_a [m], delta_a [m], alpha_a

radio:
  policy: distributed                 # distributed (p^v) | decentralized (p)
  rate: 100.0                         # [Hz]
  delay: 0.0                          # [s]
  loss: 0.0                           # packet loss probability
  timeout: 0.1                        # hold v when data of a neighbour in range is older [s]

world:
  walls:
    - {normal: [-1.0, 0.0, 0.0], offset: 4.8}
    - {normal: [1.0, 0.0, 0.0], offset: 4.8}
    - {normal: [0.0, -1.0, 0.0], offset: 2.0}
    - {normal: [0.0, 1.0, 0.0], offset: 1.5}

agents:
  - {id: 1, start: [0.0, 1.15, 1.0], goals: [{t: 1.0, position: [0.0, -0.25, 1.0]}, {t: 26.0, position: [0.0, 1.15, 1.0]}]}
  - {id: 2, start: [1.331, 0.183, 1.0], goals: [{t: 1.0, position: [-3.6, -0.25, 1.0]}, {t: 26.0, position: [1.331, 0.183, 1.0]}]}
  - {id: 3, start: [0.823, -1.383, 1.0], goals: [{t: 1.0, position: [-1.8, -0.25, 1.0]}, {t: 26.0, position: [0.823, -1.383, 1.0]}]}
  - {id: 4, start: [-0.823, -1.383, 1.0], goals: [{t: 1.0, position: [1.8, -0.25, 1.0]}, {t: 26.0, position: [-0.823, -1.383, 1.0]}]}
  - {id: 5, start: [-1.331, 0.183, 1.0], goals: [{t: 1.0, position: [3.6, -0.25, 1.0]}, {t: 26.0, position: [-1.331, 0.183, 1.0]}]}
