"""The radio link's parameters and its metric: rate, range, timeout, loss, delay and the
sharing policy of the Crazyflie radio, and the distance range is measured in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from derg_ros.core.compiled import kernel

POLICIES = ('distributed', 'decentralized')


@dataclass(frozen=True)
class RadioParams:
    """Radio and neighbour-data handling."""

    policy: str = 'distributed'
    """'distributed' shares p^v, 'decentralized' shares p (Remark 1)."""
    rate: float = 100.0
    """Packet rate [Hz]."""
    delay: float = 0.0
    """Latency [s] from sending to delivery."""
    loss: float = 0.0
    """Probability that a packet is lost, in [0, 1)."""
    radius: float | None = None
    """Communication radius [m]; None means zeta_a + 2 R_a + 4 S_a (Remark 1)."""
    timeout: float = 0.1
    """Neighbour data older than this [s], from a sender that may be in range, holds v."""
    seed: int = 0
    jitter: float = 0.0
    """Extra latency [s] of each packet, uniform in [0, jitter]: packets can then arrive out
    of order (a receiver keeps the newer point)."""


def ticks_per_packet(*, tick_rate: float, radio_rate: float) -> int:
    """Ticks of a node running at ``tick_rate`` [Hz] between two of its radio-rate copies
    (``/cf{i}/radio/odom`` from sim_world, ``/cf{i}/radio/pv`` from an agent) at
    ``radio_rate`` [Hz], at least 1: the radio takes the newest copy at each of its ticks,
    so a shared point is at most one packet period older than at the full rate."""
    return max(1, round(tick_rate / radio_rate))


def default_radius(zeta_a: float, r_a: float, s_a: float) -> float:
    """zeta_a + 2 R_a + 4 S_a, Remark 1."""
    return zeta_a + 2.0 * r_a + 4.0 * s_a


@kernel
def metric_gap(a: np.ndarray | tuple[float, float, float], b: np.ndarray, cylinder: bool
               ) -> tuple[float, float, float, float]:
    """(||a - b||, g_x, g_y, g_z) of two points (arrays (3,) or 3-tuples) [m; world]:
    g = a - b (z zeroed for cylinders) and its length in the agents' metric
    (:func:`~derg_ros.core.world.agent_distance`) [m]. Scalars out, as
    :func:`derg_ros.core.world.unit_offset` (which normalises; this keeps the raw gap)."""
    g_x, g_y = a[0] - b[0], a[1] - b[1]
    g_z = 0.0 if cylinder else a[2] - b[2]
    return np.sqrt(g_x * g_x + g_y * g_y + g_z * g_z), g_x, g_y, g_z
