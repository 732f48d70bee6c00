# Fig. 10: point-to-point transitions with two walls (paper section 8.3.2). The first two
# waypoints lie outside the walls (steady-state inadmissible, the paper's stars).
fileversion: 1
name: fig10
vehicle_config: ../crazyflie.yaml
duration: 30.0                        # [s]; waypoint times are ours (the paper gives none)

erg:
  dsm: opt_inv
  kappa_s: {trad_lyap: 2.5, opt_lyap: 9.45, opt_inv: 5.4}   # see fig8.yaml
  yaw_erg: true
  walls:
    kappa: 1.5                        # kappa_w of (58)
    zeta: 1.0                         # influence margin zeta_w [m]
    delta: 0.01                       # static safety margin delta_w [m]

world:
  floor: none                         # the paper flies this figure without a floor constraint
  walls:                              # c_hat^T p <= offset - R_a; normal points outwards
    - {normal: [1.0, 0.0, 0.0], offset: 4.8}
    - {normal: [0.0, -1.0, 0.0], offset: 2.0}

agents:
  - id: 1
    start: [4.0, 1.0, 0.25]
    goals:
      - {t: 0.5, position: [1.5, -2.5, 1.5], admissible: false}
      - {t: 10.0, position: [5.5, -2.5, 1.5], admissible: false}
      - {t: 20.0, position: [4.0, 1.0, 1.0]}
