"""QoS profiles of the derg_ros topics.

- State streams (odometry, p^v, motors, neighbour data): best effort, keep last 1. A late
  sample is worth nothing at 500 Hz; the newest one is all a consumer reads.
- Goals: the agent subscribes reliable and volatile, depth 10, which matches every
  publisher (``ros2 topic pub`` included). ``derg_goal`` publishes reliable and transient
  local, so a goal is not lost to a slow discovery.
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
GOAL_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
WAND_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.BEST_EFFORT,
                             durability=DurabilityPolicy.VOLATILE)
