"""Message vocabulary of derg_ros over common_interfaces: topic names (more to come).

Agent i lives in namespace ``/cf{i}`` (the Crazyswarm2 convention).
"""


def agent_namespace(agent_id: int) -> str:
    """``/cf{i}``."""
    if agent_id < 0:
        raise ValueError(f'agent id must be >= 0, got {agent_id}')
    return f'/cf{agent_id}'


def odom_topic(agent_id: int) -> str:
    """nav_msgs/Odometry of agent i, 500 Hz."""
    return f'{agent_namespace(agent_id)}/odom'


def pv_topic(agent_id: int) -> str:
    """geometry_msgs/PoseStamped applied reference p^v of agent i, 500 Hz."""
    return f'{agent_namespace(agent_id)}/pv'


def goal_topic(agent_id: int) -> str:
    """geometry_msgs/PoseStamped desired reference r_i."""
    return f'{agent_namespace(agent_id)}/goal'


WAND_TOPIC = '/wand/pose'
