# Fig. 13: nine agents through the 3-D formations U, C, B (the initials of the University of
# Colorado Boulder, in the vertical x-z plane), a line, and back to the start (section 8.4.2).
# Goal times are the paper's; the coordinates are ours (the paper gives none). Agents are
# spheres here, since letters in a vertical plane stack agents above each other.
fileversion: 1
name: fig13
vehicle_config: ../crazyflie.yaml
duration: 105.0                       # [s]
agent_shape: sphere

erg:
  dsm: opt_inv
  kappa_s: {trad_lyap: 2.5, opt_lyap: 9.45, opt_inv: 5.4}   # see fig8.yaml
  yaw_erg: true
  walls: {kappa: 1.5, zeta: 1.0, delta: 0.01}
  s_a: 0.25                           # S_a [m]
  # zeta_a is ours: with the 1.0 m formation spacing, zeta_a = 0.3 keeps every goal outside
  # its neighbours' influence (C_ik = 1.0 - 2 R_a - 2 S_a = 0.34 m), so the NF's fixed point
  # is the goal; with zeta_a = 1.5 the repulsions would hold agents off their letters.
  agents: {kappa: 50.0, zeta: 0.3, delta: 0.01, alpha: 0.2}

radio:
  policy: distributed
  rate: 100.0
  delay: 0.0
  loss: 0.0

world:
  floor: none                         # the paper flies this figure without a floor constraint
  walls:
    - {normal: [-1.0, 0.0, 0.0], offset: 4.8}
    - {normal: [1.0, 0.0, 0.0], offset: 4.8}
    - {normal: [0.0, -1.0, 0.0], offset: 2.0}
    - {normal: [0.0, 1.0, 0.0], offset: 1.5}

agents:
- id: 1
  start: &id001 [-1.2, -0.9, 0.5]
  goals:
  - t: 3.0
    position: [-1.0, 0.0, 1.5]
  - t: 28.0
    position: [-1.0, 0.0, 0.5]
  - t: 53.0
    position: [-1.0, 0.0, 0.5]
  - t: 71.0
    position: [-4.0, 0.0, 1.5]
  - t: 89.0
    position: *id001
- id: 2
  start: &id002 [0.0, -0.9, 0.5]
  goals:
  - t: 3.0
    position: [-1.0, 0.0, 2.5]
  - t: 28.0
    position: [-1.0, 0.0, 1.5]
  - t: 53.0
    position: [-1.0, 0.0, 1.5]
  - t: 71.0
    position: [-3.0, 0.0, 1.5]
  - t: 89.0
    position: *id002
- id: 3
  start: &id003 [1.2, -0.9, 0.5]
  goals:
  - t: 3.0
    position: [-1.0, 0.0, 3.5]
  - t: 28.0
    position: [-1.0, 0.0, 2.5]
  - t: 53.0
    position: [-1.0, 0.0, 3.5]
  - t: 71.0
    position: [-2.0, 0.0, 1.5]
  - t: 89.0
    position: *id003
- id: 4
  start: &id004 [-1.2, 0.1, 0.5]
  goals:
  - t: 3.0
    position: [-1.0, 0.0, 4.5]
  - t: 28.0
    position: [-1.0, 0.0, 3.5]
  - t: 53.0
    position: [-1.0, 0.0, 4.5]
  - t: 71.0
    position: [-1.0, 0.0, 1.5]
  - t: 89.0
    position: *id004
- id: 5
  start: &id005 [0.0, 0.1, 0.5]
  goals:
  - t: 3.0
    position: [1.0, 0.0, 1.5]
  - t: 28.0
    position: [-1.0, 0.0, 4.5]
  - t: 53.0
    position: [0.0, 0.0, 4.5]
  - t: 71.0
    position: [0.0, 0.0, 1.5]
  - t: 89.0
    position: *id005
- id: 6
  start: &id006 [1.2, 0.1, 0.5]
  goals:
  - t: 3.0
    position: [1.0, 0.0, 2.5]
  - t: 28.0
    position: [0.0, 0.0, 4.5]
  - t: 53.0
    position: [1.0, 0.0, 3.5]
  - t: 71.0
    position: [1.0, 0.0, 1.5]
  - t: 89.0
    position: *id006
- id: 7
  start: &id007 [-1.2, 1.1, 0.5]
  goals:
  - t: 3.0
    position: [1.0, 0.0, 3.5]
  - t: 28.0
    position: [1.0, 0.0, 4.5]
  - t: 53.0
    position: [0.0, 0.0, 2.5]
  - t: 71.0
    position: [2.0, 0.0, 1.5]
  - t: 89.0
    position: *id007
- id: 8
  start: &id008 [0.0, 1.1, 0.5]
  goals:
  - t: 3.0
    position: [1.0, 0.0, 4.5]
  - t: 28.0
    position: [0.0, 0.0, 0.5]
  - t: 53.0
    position: [1.0, 0.0, 1.5]
  - t: 71.0
    position: [3.0, 0.0, 1.5]
  - t: 89.0
    position: *id008
- id: 9
  start: &id009 [1.2, 1.1, 0.5]
  goals:
  - t: 3.0
    position: [0.0, 0.0, 0.5]
  - t: 28.0
    position: [1.0, 0.0, 0.5]
  - t: 53.0
    position: [0.0, 0.0, 0.5]
  - t: 71.0
    position: [4.0, 0.0, 1.5]
  - t: 89.0
    position: *id009
