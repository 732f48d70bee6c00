# Crazyflie 2.1 model and pre-stabilizing controller gains (paper section 8.1-8.2).
# Units are SI throughout. Loaded by derg_ros.config.vehicle.load_vehicle_config().
fileversion: 1

vehicle:
  mass: 0.0346                         # m [kg]
  inertia: [17.31e-6, 17.94e-6, 33.75e-6]  # diag(J) [kg m^2], body frame
  thrust_constant: 0.012               # K_T [N/V^2], eq. (6)
  torque_constant: 6.84e-6             # K_tau [N m/V^2], eq. (6), yaw row
  arm_length: 0.0465                   # d [m], motor axis to centre of mass
  radius: 0.08                         # R_a [m], collision radius
  motor_voltage_min: 0.0               # U_min [V], eq. (7)
  motor_voltage_max: 3.5               # U_max [V], eq. (7)
  gravity: 9.81                        # g [m/s^2]

control:
  k_p: 13.0                            # K_P = k_p I [1/s^2], eq. (12)
  k_d: 5.0                             # K_D = k_d I [1/s], eq. (12)
  k_r: [0.005, 0.005, 0.0003]          # diag(K_R) [N m/rad], eq. (15)
  k_omega: [0.001, 0.001, 0.00005]     # diag(K_omega) [N m s/rad], eq. (15)
