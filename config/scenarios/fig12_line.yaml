# Fig. 12, a layout found by `python -m derg_ros.tools.fig12_search --trials 80 --seed 1` (trial 55,
# results/fig12_search): five agents to a line formation at y = -1.34 and back, within the
# paper's walls, with fig12.yaml's ERG parameters. Sharing p^v (distributed) settles in
# 13.4 s at worst, sharing p (decentralized) in 31.8 s: ratio 2.38 (the paper: about 2;
# fig12.yaml's zip of two rows: 1.28). The starts are drawn and the paths cross.
# Run: derg_sim scenarios/fig12_line.yaml --policy decentralized   (and --policy distributed)
fileversion: 1
name: fig12_line
vehicle_config: ../crazyflie.yaml
duration: 61.0
agent_shape: cylinder
erg:
  dsm: opt_inv
  kappa_s: {trad_lyap: 2.5, opt_lyap: 9.45, opt_inv: 5.4}
  yaw_erg: true
  walls: {kappa: 1.5, zeta: 1.0, delta: 0.01}
  s_a: 0.55
  agents: {kappa: 50.0, zeta: 1.5, delta: 0.1, alpha: 0.1}
radio: {policy: distributed, rate: 100.0, delay: 0.0, loss: 0.0, timeout: 0.1}
world:
  floor: none                         # the paper flies this figure without a floor constraint
  walls:
  - normal: [-1.0, 0.0, 0.0]
    offset: 4.8
  - normal: [1.0, 0.0, 0.0]
    offset: 4.8
  - normal: [0.0, -1.0, 0.0]
    offset: 2.0
  - normal: [0.0, 1.0, 0.0]
    offset: 1.5
agents:
- id: 1
  start: [3.9592, 0.1383, 1.0]
  goals:
  - t: 1.0
    position: [-4.3407, -1.3422, 1.0]
  - t: 26.0
    position: [3.9592, 0.1383, 1.0]
- id: 2
  start: [0.5179, 0.4298, 1.0]
  goals:
  - t: 1.0
    position: [-2.1703, -1.3422, 1.0]
  - t: 26.0
    position: [0.5179, 0.4298, 1.0]
- id: 3
  start: [-2.5942, 0.8128, 1.0]
  goals:
  - t: 1.0
    position: [0.0, -1.3422, 1.0]
  - t: 26.0
    position: [-2.5942, 0.8128, 1.0]
- id: 4
  start: [-3.7129, -0.9054, 1.0]
  goals:
  - t: 1.0
    position: [2.1703, -1.3422, 1.0]
  - t: 26.0
    position: [-3.7129, -0.9054, 1.0]
- id: 5
  start: [1.761, -1.042, 1.0]
  goals:
  - t: 1.0
    position: [4.3407, -1.3422, 1.0]
  - t: 26.0
    position: [1.761, -1.042, 1.0]
