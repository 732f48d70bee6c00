# Fig. 12: five agents from a pentagon to a line and back, crossing each other (section 8.4.2).
# Run with --policy distributed (share p^v) and --policy decentralized (share p).
# The paper gives no coordinates; these are ours. Two rows (y = 1.0 and -1.5) zip into one
# line at y = -0.25 and back, each agent keeping its x order. (Reversing the order is not
# possible when sharing p: the middle agent's worst-case exclusion, 2 R_a + 3 S_a + delta_a =
# 1.91 m, leaves no gap to either y wall, and the crossing agents deadlock.) Spacing: every goal pair is >= 2.15 m apart, so
# that with the decentralized worst-case reference (C_ik = d - 2R_a - 3S_a = 0.34 m > delta_a)
# the summed repulsion at each goal stays below the unit attraction and the goal is reached
# (a denser line, such as 1.8 m spacing, is not admissible when sharing p).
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
  floor: none                         # the paper flies this figure without a floor constraint
  walls:
    - {normal: [-1.0, 0.0, 0.0], offset: 4.8}
    - {normal: [1.0, 0.0, 0.0], offset: 4.8}
    - {normal: [0.0, -1.0, 0.0], offset: 2.0}
    - {normal: [0.0, 1.0, 0.0], offset: 1.5}

agents:                               # two rows zip into one line, and back
  - {id: 1, start: [-3.2, 1.0, 1.0], goals: [{t: 1.0, position: [-4.3, -0.25, 1.0]}, {t: 26.0, position: [-3.2, 1.0, 1.0]}]}
  - {id: 2, start: [-1.6, -1.5, 1.0], goals: [{t: 1.0, position: [-2.15, -0.25, 1.0]}, {t: 26.0, position: [-1.6, -1.5, 1.0]}]}
  - {id: 3, start: [0.0, 1.0, 1.0], goals: [{t: 1.0, position: [0.0, -0.25, 1.0]}, {t: 26.0, position: [0.0, 1.0, 1.0]}]}
  - {id: 4, start: [1.6, -1.5, 1.0], goals: [{t: 1.0, position: [2.15, -0.25, 1.0]}, {t: 26.0, position: [1.6, -1.5, 1.0]}]}
  - {id: 5, start: [3.2, 1.0, 1.0], goals: [{t: 1.0, position: [4.3, -0.25, 1.0]}, {t: 26.0, position: [3.2, 1.0, 1.0]}]}
