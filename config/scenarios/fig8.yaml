# Fig. 8: point-to-point transitions under input constraints only (paper section 8.3.1).
# Run: derg_sim config/scenarios/fig8.yaml --out out/fig8 --dsm trad_lyap|opt_lyap|opt_inv
fileversion: 1
name: fig8
vehicle_config: ../crazyflie.yaml     # relative to this file
duration: 25.0                        # simulated time [s]

erg:
  dsm: opt_inv                        # trad_lyap (47) | opt_lyap (53) | opt_inv (55)
  kappa_s:                            # kappa_s per strategy (section 8.3.1)
    trad_lyap: 2.5
    opt_lyap: 9.45
    opt_inv: 5.4                      # see the note below
  epsilon: 0.5                        # eps of P (17), in (0, 1)
  delta_alpha: 0.349                  # Delta alpha [rad] of the LMI (50)
  yaw_erg: true                       # govern yaw with (56)
  kappa_s_yaw: 1.8                    # kappa_{s,psi} [rad/s]
  eta: 0.05                           # smoothing radius of (27) [m]
  eta_psi: 0.05                       # [rad]
  dt: 0.002                           # governor period [s] (500 Hz)

world: {floor: none}                  # no walls, no obstacles; no floor, as in the paper

agents:
  - id: 1
    start: [4.0, 1.0, 0.25]           # hover position [m; world]
    start_yaw: 0.0                    # [rad]
    goals:                            # r = (position [m], yaw [rad]) from t [s] on
      - {t: 0.5, position: [0.5, -1.0, 2.5], yaw: 0.0}
      - {t: 12.5, position: [4.0, 1.0, 1.25], yaw: 0.0}
