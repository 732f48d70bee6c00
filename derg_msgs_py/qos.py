"""QoS profiles of the derg_ros topics.

- State streams (odometry, p^v, motors, neighbour data): best effort, keep last 1. A late
  sample is worth nothing at 500 Hz; the newest one is all a consumer reads.
- Goals: ``derg_goal`` publishes reliable and transient local, so a goal sent before the
  agent's side of discovery is done still arrives (from the writer's history). The agent
  subscribes twice: transient local (those latched goals) and volatile (any other
  publisher, ``ros2 topic pub`` included); a goal heard on both is applied once.
- Wand: best effort, keep last 1 (a 100 Hz stream; matches any publisher).
- Diagnostics: best effort, keep last 10.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def keep_last(depth: int, reliable: bool, latched: bool = False) -> QoSProfile:
    """A KEEP_LAST profile: reliable or best effort, transient local (latched) or volatile."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=(ReliabilityPolicy.RELIABLE if reliable
                                   else ReliabilityPolicy.BEST_EFFORT),
                      durability=(DurabilityPolicy.TRANSIENT_LOCAL if latched
                                  else DurabilityPolicy.VOLATILE))


STATE_QOS = keep_last(1, reliable=False)
GOAL_SUB_QOS = keep_last(10, reliable=True)
GOAL_LATCHED_SUB_QOS = keep_last(1, reliable=True, latched=True)
GOAL_PUB_QOS = keep_last(10, reliable=True, latched=True)
WAND_QOS = keep_last(1, reliable=False)
DIAGNOSTICS_QOS = keep_last(10, reliable=False)
