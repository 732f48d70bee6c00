# Fig. 9: the Fig. 8 position steps together with yaw steps (paper section 8.3.1).
# With the yaw ERG (56) the yaw goes -90 deg <-> 270 deg; with --no-yaw-erg the paper used
# 0 deg <-> 120 deg, given here as yaw_no_erg_deg and picked by the runner.
fileversion: 1
name: fig9
vehicle_config: ../crazyflie.yaml
duration: 14.0                        # [s]

erg:
  dsm: opt_inv
  kappa_s: {trad_lyap: 2.5, opt_lyap: 9.45, opt_inv: 5.4}   # see fig8.yaml
  yaw_erg: true
  kappa_s_yaw: 1.8                    # kappa_{s,psi} of (56) [rad/s]
  eta: 0.05
  eta_psi: 0.05

world: {floor: none}                  # no floor, as in the paper

agents:
  - id: 1
    start: [4.0, 1.0, 0.25]
    start_yaw_deg: -90.0
    start_yaw_no_erg_deg: 0.0
    goals:
      - {t: 1.0, position: [0.5, -1.0, 2.5], yaw_deg: 270.0, yaw_no_erg_deg: 120.0}
      - {t: 6.0, position: [4.0, 1.0, 1.25], yaw_deg: -90.0, yaw_no_erg_deg: 0.0}
