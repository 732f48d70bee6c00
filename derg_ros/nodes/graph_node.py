"""What :func:`~derg_ros.nodes.lifecycle.run_node` reads of a node, declared once: the
:class:`GraphNode` base every node of the graph derives from, with each attribute's default.
A node that hosts others, refuses a second of its name, bounds its teardown otherwise,
compiles its tick before ready or ticks at 500 Hz says so by setting the attribute."""

from __future__ import annotations

from collections.abc import Callable

from rclpy.node import Node
from rclpy.timer import Timer

from derg_ros.nodes.status import StatusPublisher

TEARDOWN_LIMIT = 5.0
"""Seconds from the stop signal (SIGINT / SIGTERM) within which a node's stop ends: the tick
thread joined, the last status, the rclpy / Fast DDS teardown; past it the process ends
without the rest. With :data:`~derg_ros.nodes.teardown.TEARDOWN_STACKS_AFTER` less than
derg_run's 8 s grace, after which it would be killed. A node whose teardown writes (the
recorder's final drain) sets ``teardown_limit = None``."""


class GraphNode(Node):
    """An rclpy node that :func:`~derg_ros.nodes.lifecycle.run_node` runs."""

    hosted_nodes: tuple[Node, ...] | list[Node] = ()
    """The nodes this one hosts in its process (derg_swarm's agents): added to the executor,
    checked for misspelt parameters and named in the status."""
    refuses_duplicates: bool = False
    """A second node of the same name on the graph refuses to start (the agents)."""
    teardown_limit: float | None = TEARDOWN_LIMIT
    """Seconds the stop may take (:mod:`~derg_ros.nodes.teardown`); None for a node whose
    teardown writes (the recorder's final drain)."""
    status_publisher: StatusPublisher | None = None
    """Set by ``run_node`` once the node is ready: its lines on /derg/status."""
    tick_timer: Timer | None = None
    """The 500 Hz tick's timer, which ``run_node`` moves into a tick thread."""
    compile_tick: Callable[[], None] | None = None
    """What compiles every kernel of the tick before the node says ready (None: nothing)."""
    pacing_reported: bool = False
    """Whether the tick statistics are written (a teardown cut short after that lost
    nothing)."""

    def hosted_names(self) -> list[str]:
        """The fully qualified names of this node and those it hosts."""
        return [n.get_fully_qualified_name() for n in (self, *self.hosted_nodes)]
