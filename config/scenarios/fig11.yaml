# Fig. 11: four agents teleoperated by a wand in a square formation, four walls (section 8.4.1).
# Run: derg_sim config/scenarios/fig11.yaml --out out/fig11
# The human's wand is scripted here (the paper's log is not published): fast accelerations
# towards and past the walls, a lateral dash, and a fast up-down shake that drives the motors
# to their limits; the wand then rests so the formation can be restored.
fileversion: 1
name: fig11
vehicle_config: ../crazyflie.yaml
duration: 30.0                        # [s]
agent_shape: cylinder

erg:
  dsm: opt_inv
  kappa_s: {trad_lyap: 2.5, opt_lyap: 9.45, opt_inv: 5.4}   # see fig8.yaml
  yaw_erg: true
  walls: {kappa: 1.5, zeta: 1.0, delta: 0.01}               # as in section 8.3.2
  s_a: 0.80                           # S_a [m]
  agents: {kappa: 50.0, zeta: 1.5, delta: 0.01, alpha: 0.0}

radio:
  policy: distributed                 # the paper shares p^v here
  rate: 100.0
  delay: 0.0
  loss: 0.0
  timeout: 0.1

world:
  floor: none                         # the paper flies this figure without a floor constraint
  walls:
    - {normal: [-1.0, 0.0, 0.0], offset: 3.0}
    - {normal: [1.0, 0.0, 0.0], offset: 4.8}
    - {normal: [0.0, -1.0, 0.0], offset: 2.0}
    - {normal: [0.0, 1.0, 0.0], offset: 1.5}

wand:
  face_wand: true                     # each agent yaws towards the wand
  path:                               # {t [s], position [m; world]}, linear in between
    - {t: 0.0, position: [0.9, -0.25, 1.0]}
    - {t: 2.0, position: [0.9, -0.25, 1.0]}
    - {t: 3.0, position: [3.8, -0.25, 1.3]}    # 2.9 m in 1 s, right slots past the wall
    - {t: 7.0, position: [3.8, -0.25, 1.3]}
    - {t: 8.0, position: [-1.5, -0.25, 1.5]}   # 5.3 m in 1 s, left slots at the wall
    - {t: 12.0, position: [-1.5, -0.25, 1.5]}
    - {t: 12.5, position: [0.9, 0.2, 1.0]}     # upper slots past the y wall
    - {t: 16.0, position: [0.9, 0.2, 1.0]}
    - {t: 16.4, position: [0.9, -0.25, 2.2]}   # fast shake up and down
    - {t: 16.8, position: [0.9, -0.25, 0.5]}
    - {t: 17.2, position: [0.9, -0.25, 1.8]}
    - {t: 17.6, position: [0.9, -0.25, 0.6]}
    - {t: 19.0, position: [0.9, -0.25, 1.0]}   # rest: the formation is restored

agents:                               # square formation, 2.4 m side (S_a = 0.8 needs >= 1.77 m;
  - {id: 1, offset: [1.2, 1.2, 0.0]}  # below 2.4 m the summed agent repulsion at a corner
  - {id: 2, offset: [-1.2, 1.2, 0.0]} # exceeds the attraction and the square cannot hold)
  - {id: 3, offset: [-1.2, -1.2, 0.0]}
  - {id: 4, offset: [1.2, -1.2, 0.0]}
