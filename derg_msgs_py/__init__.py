"""Message vocabulary of derg_ros over common_interfaces.

Agent i lives in namespace ``/cf{i}`` (the Crazyswarm2 convention). Topic names are here;
QoS profiles in :mod:`derg_msgs_py.qos`; codecs between numpy arrays and messages in
:mod:`derg_msgs_py.codecs`. Quaternions are ROS's (x, y, z, w) everywhere.

May import: :mod:`derg_ros.core` (the compiled codecs' helpers and the rotation
conventions) and ROS's message packages; nothing of the simulator.
"""

WAND_TOPIC = '/wand/pose'
"""geometry_msgs/PoseStamped of the teleop wand [m; world]."""
MOTORS_TOPIC = '/sim_world/motors'
"""std_msgs/Float64MultiArray (N, 4) commanded motor voltages [V], sim_world, 500 Hz."""
CLEARANCE_TOPIC = '/sim_world/clearance'
"""std_msgs/Float64MultiArray :data:`~derg_msgs_py.codecs.CLEARANCE_FIELDS`: sim_world's
smallest pair distance, obstacle clearance (9) and wall clearance (8) [m] over every
physics step since its last message, 50 Hz (the flight's own minima, whatever the
recorder missed)."""
STATUS_TOPIC = '/derg/status'
"""diagnostic_msgs/DiagnosticStatus: each node's ready, real-time, playing, progress and
stopping events, with its pid (:mod:`derg_ros.nodes.status`); latched."""
ROS_DIAGNOSTICS_TOPIC = '/diagnostics'
"""diagnostic_msgs/DiagnosticArray, ROS's own diagnostics topic (rqt_robot_monitor,
Foxglove's diagnostics panel): each agent's state in words and its diagnostics as key/value
pairs, 1 Hz."""
WORLD_FRAME = 'world'
"""Frame of every pose, goal and shared point."""
AGENT_NODE = 'derg_agent'
"""Name of an agent's node, in its namespace: ``/cf{i}/derg_agent``."""
ODOM, PV, GOAL, NEIGHBOURS, DIAGNOSTICS = 'odom', 'pv', 'goal', 'neighbours', 'derg_diagnostics'
"""An agent's topics relative to its namespace (the agent node uses these; other nodes the
absolute ``*_topic(i)`` names below)."""
STATE_RATES = ('full', 'radio')
"""The rates the recorder logs the odometry and p^v at (its ``states``): 500 Hz, or their
radio-rate copies (``/cf{i}/radio/odom``, ``/cf{i}/radio/pv``), so that it reads no 500 Hz
stream of them."""
RADIO_ODOM, RADIO_PV = 'radio/odom', 'radio/pv'
"""The radio-rate copies of ``odom`` and ``pv``, relative to the agent's namespace: what the
radio hears of the vehicle and of its agent (:func:`radio_odom_topic`, :func:`radio_pv_topic`)."""


def agent_namespace(agent_id: int) -> str:
    """``/cf{i}``."""
    if agent_id < 0:
        raise ValueError(f'agent id must be >= 0, got {agent_id}')
    return f'/cf{agent_id}'


def body_frame(agent_id: int) -> str:
    """``cf{i}``: child frame of the odometry (twist in the body frame, REP 105)."""
    return agent_namespace(agent_id)[1:]


def odom_topic(agent_id: int) -> str:
    """nav_msgs/Odometry of agent i, 500 Hz."""
    return f'{agent_namespace(agent_id)}/{ODOM}'


def pv_topic(agent_id: int) -> str:
    """geometry_msgs/PoseStamped applied reference p^v of agent i, 500 Hz."""
    return f'{agent_namespace(agent_id)}/{PV}'


def goal_topic(agent_id: int) -> str:
    """geometry_msgs/PoseStamped desired reference r_i."""
    return f'{agent_namespace(agent_id)}/{GOAL}'


def neighbours_topic(agent_id: int) -> str:
    """std_msgs/Float64MultiArray of the neighbours heard by agent i (radio_bridge, 100 Hz)."""
    return f'{agent_namespace(agent_id)}/{NEIGHBOURS}'


def diagnostics_topic(agent_id: int) -> str:
    """std_msgs/Float64MultiArray of agent i's Delta, its terms and rho, 50 Hz."""
    return f'{agent_namespace(agent_id)}/{DIAGNOSTICS}'


def radio_odom_topic(agent_id: int) -> str:
    """nav_msgs/Odometry of agent i at the scenario's radio rate (every k-th message of
    :func:`odom_topic`, the same bytes; sim_world), for radio_bridge: a 500 Hz stream costs
    each of its readers every message, whatever rate the reader takes it at."""
    return f'{agent_namespace(agent_id)}/{RADIO_ODOM}'


def mocap_pose_topic(agent_id: int) -> str:
    """geometry_msgs/PoseStamped of drone i from a motion-capture system (world frame), which
    crazyflie_bridge forwards to the drone's estimator (Crazyswarm2's ``/cf{i}/pose``)."""
    return f'{agent_namespace(agent_id)}/pose'


def radio_pv_topic(agent_id: int) -> str:
    """geometry_msgs/PoseStamped p^v of agent i at the scenario's radio rate (every k-th
    message of :func:`pv_topic`, the same bytes; the agent), for radio_bridge."""
    return f'{agent_namespace(agent_id)}/{RADIO_PV}'
