"""Real Crazyflies: the CRTP wire format the firmware speaks (:mod:`~derg_ros.crazyflie.crtp`),
Crazyswarm2's ``crazyflies.yaml`` (:mod:`~derg_ros.crazyflie.swarm_config`), what the
on-board controller must hold for the certificate (:mod:`~derg_ros.crazyflie.onboard`), a
virtual Crazyflie that answers cflib over UDP and flies the project's physics
(:mod:`~derg_ros.crazyflie.virtual`), and the cflib side of one drone's link
(:mod:`~derg_ros.crazyflie.link`, the only module that imports cflib).

May import: the layers below it (core, radio, config, design, runtime). Never rclpy: the
node is :mod:`derg_ros.nodes.crazyflie_bridge`.
"""
