# The paper's model of drone-models' cf2x_T350 (drone_models:first_principles:cf2x_T350),
# made by derg_design --identified (derg_ros.config.plant.identified_vehicle):
# mass, inertia, voltage limits (the identified thrust limits) as identified; K_T and
# K_tau from the motor maps at hover; d = sqrt(2) L. The map's slope at hover is
# 0.08490 N/V on the plant against 0.09375 N/V in this model.
# PSC gains and R_a: crazyflie.yaml.
fileversion: 1
identified: drone_models:first_principles:cf2x_T350
vehicle:
  mass: 0.0379
  inertia:
  - 1.68e-05
  - 1.68e-05
  - 2.98e-05
  thrust_constant: 0.023641290935682405
  torque_constant: 0.00012562959157946658
  arm_length: 0.04600436718399679
  radius: 0.08
  motor_voltage_min: 0.7923569483985868
  motor_voltage_max: 2.8408753376853757
  gravity: 9.81
control:
  k_p: 13.0
  k_d: 5.0
  k_r:
  - 0.005
  - 0.005
  - 0.0003
  k_omega:
  - 0.001
  - 0.001
  - 5.0e-05
