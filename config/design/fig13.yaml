# Offline ERG design (Algorithm 1 lines 1-4) of fig13.yaml, written by
# derg_design --write. Nodes use it when the hash of their parameters matches.
format: 1
inputs_hash: 62523f5dd7b85c91e04b0c0821e8bbe1cc2cbc2154cd21a0e6279f7300e3bed8
inputs: {mass: 0.0346, gravity: 9.81, thrust_min: 0.0, thrust_max: 0.588, k_p: 13.0,
  k_d: 5.0, epsilon: 0.5, delta_alpha: 0.349, s_a: 0.25}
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
  gamma_agent: 0.6015625
  position_gain: 9.625
  thrust_limits: [0.0, 0.588]
