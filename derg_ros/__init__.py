"""derg_ros: Distributed Explicit Reference Governor for nano-quadrotor swarms.

The core (this package, minus ``nodes``) never imports rclpy.
"""

__version__ = '0.1.0'
