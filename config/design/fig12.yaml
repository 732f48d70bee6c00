# Offline ERG design (Algorithm 1 lines 1-4) of fig12.yaml, written by
# derg_design --write. Nodes use it when the hash of their parameters matches.
format: 2
inputs_hash: 8802673beb6c519c2fd2b90f454c0e8f70e0a486cbf8faf646bd47d27b7c449d
inputs: {mass: 0.0346, gravity: 9.81, thrust_min: 0.0, thrust_max: 0.588, k_p: 13.0,
  k_d: 5.0, epsilon: 0.5, delta_alpha: 0.349, s_a: 0.55, inertia_x: 1.731e-05, inertia_y: 1.794e-05,
  inertia_z: 3.375e-05, thrust_constant: 0.012, torque_constant: 6.84e-06, arm_length: 0.0465,
  radius: 0.08, motor_voltage_min: 0.0, motor_voltage_max: 3.5, k_r_x: 0.005, k_r_y: 0.005,
  k_r_z: 0.0003, k_omega_x: 0.001, k_omega_y: 0.001, k_omega_z: 5.0e-05, attitude_set: 1.0,
  attitude_set_tilt_error: 0.349, attitude_set_tilt_rate: 2.0, attitude_set_yaw_error: 0.17,
  attitude_set_yaw_rate: 0.3, attitude_set_motor_reserve: 0.05}
check:
  trad_lyap: {strategy: trad_lyap, starts: 400.0, in_set: 352.0, left_limits: 0.0,
    u_min: 0.6323110518440123, u_max: 3.494447704963355, limit_min: 0.0, limit_max: 3.5}
  opt_lyap: {strategy: opt_lyap, starts: 400.0, in_set: 258.0, left_limits: 0.0, u_min: 0.32717821337866815,
    u_max: 3.496264217950154, limit_min: 0.0, limit_max: 3.5}
  opt_inv: {strategy: opt_inv, starts: 400.0, in_set: 238.0, left_limits: 0.0, u_min: 0.040718747584931776,
    u_max: 3.498327111598712, limit_min: 0.0, limit_max: 3.5}
design:
  P:
  - [12.75, 0.0, 0.0, 1.25, 0.0, 0.0]
  - [0.0, 12.75, 0.0, 0.0, 1.25, 0.0]
  - [0.0, 0.0, 12.75, 0.0, 0.0, 1.25]
  - [1.25, 0.0, 0.0, 0.5, 0.0, 0.0]
  - [0.0, 1.25, 0.0, 0.0, 0.5, 0.0]
  - [0.0, 0.0, 1.25, 0.0, 0.0, 0.5]
  P_T:
  - [1.01174498704404, 0.32922206382919833]
  - [0.32922206382919833, 0.12908007603530328]
  gamma_trad: [1.0317242798376716, 1.923722663551402]
  gamma_opt_lyap: [0.26599999999999996, 0.4959757548646464]
  gamma_opt_inv: [0.32070541292700216, 0.4959757548646464]
  gamma_agent: 2.9115625000000005
  position_gain: 9.625
  thrust_limits: [0.0, 0.588]
