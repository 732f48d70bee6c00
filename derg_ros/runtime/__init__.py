"""One agent as the nodes run it, without ROS (:mod:`~derg_ros.runtime.agent`), the
batched step of agents (:mod:`~derg_ros.runtime.agent_step`), and the fixed-rate pacing
of the 500 Hz loops (:mod:`~derg_ros.runtime.pacing`).

May import: the layers below it (core, radio, config, design).
"""
