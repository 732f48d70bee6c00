"""QoS profiles of the derg_ros topics.

- State streams (odometry, p^v, motors, neighbour data): best effort, keep last 1. A late
  sample is worth nothing at 500 Hz; the newest one is all a consumer reads.
- Goals: the agent subscribes once, reliable and volatile, keep last 10. A volatile
  reader matches every writer, so no publisher is refused and nobody warns of
  incompatible QoS: not ``ros2 topic pub`` (its "default" profile is reliable and
  volatile), not ``derg_goal`` (reliable, transient local), not an agent that joins late.
  A transient local reader would refuse volatile writers, and both sides would warn.
  ``derg_goal`` waits until every agent's reader has matched before it plays, then
  repeats the current goals every second. So a late joiner has its goal within a second.
  Until then it holds where it is, which is the safe action.
- Wand: best effort, keep last 1 (a 100 Hz stream; matches any publisher).
- Diagnostics: best effort, keep last 10.
- Clearance minima (``/sim_world/clearance``): reliable, keep last 100. Each message
  holds the minima of its window only, so a lost one would lose a window; a reliable
  writer still matches a best-effort reader.
- Status (``/derg/status``): reliable, transient local, keep last 20: a supervisor that
  joins late still hears what each node said.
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
GOAL_PUB_QOS = keep_last(10, reliable=True, latched=True)
WAND_QOS = keep_last(1, reliable=False)
DIAGNOSTICS_QOS = keep_last(10, reliable=False)
CLEARANCE_QOS = keep_last(100, reliable=True)
STATUS_QOS = keep_last(20, reliable=True, latched=True)
ROS_DIAGNOSTICS_QOS = keep_last(10, reliable=True)
