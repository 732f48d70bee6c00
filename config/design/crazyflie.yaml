# Offline ERG design (Algorithm 1 lines 1-4) of crazyflie.yaml, written by
# derg_design --write. Nodes use it when the hash of their parameters matches.
format: 1
inputs_hash: 5e0c2d71a0f1a3c2e3b380cb1226e55823c0bc63346385adb3ef7917117f7bf7
inputs: {mass: 0.0346, gravity: 9.81, thrust_min: 0.0, thrust_max: 0.588, k_p: 13.0,
  k_d: 5.0, epsilon: 0.5, delta_alpha: 0.349, s_a: 0.8}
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
  gamma_agent: 6.160000000000001
  position_gain: 9.625
  thrust_limits: [0.0, 0.588]
