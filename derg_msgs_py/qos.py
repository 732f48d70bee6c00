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

STATE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE)
GOAL_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
GOAL_LATCHED_SUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                  reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)
GOAL_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
WAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
