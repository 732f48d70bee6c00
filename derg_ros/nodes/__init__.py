"""ROS 2 nodes, thin wrappers over the core: parameters, streams, timers and codecs.

derg_agent, derg_swarm, sim_world, radio_bridge, derg_recorder, derg_goal, wand_teleop and
the derg_run launcher. See docs/ros_interfaces.md for the public API.

May import: every layer below it and derg_msgs_py. With derg_msgs_py, the only layer that
imports rclpy or ROS messages.
"""
