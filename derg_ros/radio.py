"""The Crazyflie radio as the agents see it: 100 Hz, range-limited, delayed and lossy.

The same model runs in the offline simulator and in the ``radio_bridge`` node, so that the
offline results predict the ROS graph. Every array has leading world axes ``(M, ...)``.

Each radio tick (every ``period`` seconds), for every ordered pair (receiver i, sender k) in
range, the sender's shared point of ``delay`` seconds ago arrives unless the packet is lost
(independently, probability ``loss``). The receiver keeps the latest packet of each sender
and its stamp (the time it was sent).

Shared point: p^v_k in the distributed policy, p_k in the decentralized one (Remark 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from derg_ros.navigation import NeighbourSet, norm, take_slots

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


def default_radius(zeta_a: float, r_a: float, s_a: float) -> float:
    """zeta_a + 2 R_a + 4 S_a, Remark 1."""
    return zeta_a + 2.0 * r_a + 4.0 * s_a


def worst_case_reference(p_k: np.ndarray, p_v_i: np.ndarray, s_a: float) -> np.ndarray:
    """p_k^{v,WC} = p_k - S_a (p_k - p_i^v) / ||p_k - p_i^v||, Remark 1 (decentralized).

    p_k (..., K, 3) positions of neighbours, p_v_i (..., 3) own reference.
    """
    diff = p_k - p_v_i[..., None, :]
    return p_k - s_a * diff / np.maximum(norm(diff), 1e-12)[..., None]


class RadioState:
    """What every receiver last heard from every sender, for M worlds of N agents."""

    def __init__(self, params: RadioParams, shared0: np.ndarray, dt: float, radius: float):
        """``shared0`` (M, N, 3) is the initial shared point (known to all at t = 0)."""
        if params.policy not in POLICIES:
            raise ValueError(f'policy must be one of {POLICIES}, got {params.policy!r}')
        if not 0.0 <= params.loss < 1.0:
            raise ValueError(f'loss must be in [0, 1), got {params.loss}')
        self.params = params
        self.radius = radius
        self.dt = dt
        self.tick_steps = max(1, int(round(1.0 / (params.rate * dt))))
        self.delay_steps = int(round(params.delay / dt))
        m, n, _ = shared0.shape
        self.history = np.repeat(shared0[None], self.delay_steps + 1, axis=0)
        self.received = np.repeat(shared0[:, None, :, :], n, axis=1)  # (M, N_rx, N_tx, 3)
        self.stamp = np.zeros((m, n, n))
        self.heard = ~np.eye(n, dtype=bool)[None].repeat(m, axis=0)
        self.spread = 0.0
        self.last_distance = norm(shared0[:, None, :, :] - shared0[:, :, None, :])
        self.rng = np.random.default_rng(params.seed)
        self.step_index = 0

    def keep_worlds(self, keep: np.ndarray) -> None:
        """Drop the worlds not in the (M,) mask ``keep`` (the simulator retires them)."""
        self.history = self.history[:, keep]
        self.received, self.stamp = self.received[keep], self.stamp[keep]
        self.heard, self.last_distance = self.heard[keep], self.last_distance[keep]

    def update(self, t: float, shared: np.ndarray, positions: np.ndarray,
               spread: float = 0.0) -> None:
        """Record this step's shared points; deliver packets on radio ticks.

        ``positions`` (M, N, 3) decide who is in range of whom. ``spread`` bounds
        ||p_k - shared_k|| (S_a for a shared p^v, 0 for a shared p); with it the receiver
        keeps an upper bound of the distance between the two vehicles at each delivery.
        """
        self.history = np.roll(self.history, 1, axis=0)
        self.history[0] = shared
        k = self.step_index
        self.step_index += 1
        if k % self.tick_steps:
            return
        sent = self.history[min(self.delay_steps, k)]  # (M, N_tx, 3), sent at t - delay
        gap = positions[:, :, None, :] - positions[:, None, :, :]
        in_range = norm(gap) <= self.radius
        n = shared.shape[1]
        delivered = in_range & ~np.eye(n, dtype=bool)
        if self.params.loss > 0.0:
            delivered &= self.rng.random(delivered.shape) >= self.params.loss
        self.received = np.where(delivered[..., None], sent[:, None, :, :], self.received)
        self.stamp = np.where(delivered, t - min(self.delay_steps, k) * self.dt, self.stamp)
        bound = norm(sent[:, None, :, :] - positions[:, :, None, :]) + spread
        self.last_distance = np.where(delivered, bound, self.last_distance)

    def neighbours(self, t: float, p_v: np.ndarray, s_a: float,
                   speed_bound: float) -> tuple[NeighbourSet, np.ndarray]:
        """Each agent's view of its neighbours and whether it must hold (stale data).

        With ``age`` the time since sender k's last packet was sent, ``D`` the distance from
        p^v_i to the last known point and ``v_max = speed_bound``:

        - k is used while ``age <= timeout`` and ``D <= radius + v_max age``, with the extra
          clearance ``v_max age`` (how far k's shared point can have moved since);
        - a sender silent for longer than ``timeout`` that, at its last packet, was close
          enough to the edge of the range to have left it within ``timeout``
          (distance bound at delivery + 2 v_max timeout >= radius) is taken to have left:
          were it in range its packets would arrive every tick;
        - a sender silent for longer than ``timeout`` that was too deep inside the range to
          have left it: the link has failed, and the receiver holds v until it hears again.

        ``p_v`` (M, N, 3) are the receivers' references. Returns the NeighbourSet
        (M, N, N) (self masked out) and the (M, N) hold mask.
        """
        return neighbour_view(t, self.stamp, self.received, self.heard, self.last_distance,
                              p_v, self.radius, self.params.timeout, self.params.policy, s_a,
                              speed_bound)


def neighbour_view(t: float, stamp: np.ndarray, received: np.ndarray, heard: np.ndarray,
                   last_distance: np.ndarray, p_v: np.ndarray, radius: float, timeout: float,
                   policy: str, s_a: float, speed_bound: float
                   ) -> tuple[NeighbourSet, np.ndarray]:
    """The receiver's rules of :meth:`RadioState.neighbours`, on arrays (..., K).

    ``stamp`` send times [s], ``received`` last shared points (..., K, 3), ``heard`` slots that
    ever delivered, ``last_distance`` the distance bound at the last delivery [m], ``p_v``
    (..., 3) the receiver's reference. Returns (NeighbourSet, hold (...)).
    """
    age = t - stamp
    points = received
    if policy == 'decentralized':
        points = worst_case_reference(points, p_v, s_a)
    dist = norm(points - p_v[..., None, :])
    fresh = age <= timeout
    used = heard & fresh & (dist <= radius + speed_bound * age)
    inside = last_distance + 2.0 * speed_bound * timeout < radius
    hold = (heard & ~fresh & inside).any(axis=-1)
    return NeighbourSet(points, used, speed_bound * np.maximum(age, 0.0)), hold


def in_range_only(neighbours: NeighbourSet) -> NeighbourSet:
    """The same NeighbourSet with the slots no receiver uses dropped, (..., K') with K' the
    largest count of used slots of any receiver (at least 1).

    Each receiver keeps its used slots in their order, and pads with unused ones. An unused
    slot adds exactly nothing to (35)-(36) (its clearance is +inf) and its constraint can
    never bind in the projection, so :func:`~derg_ros.governor.governor_step` gives the same
    result, bit for bit, on fewer slots: in a 16 m cube a 5.9 m radius holds a fraction of
    the swarm (the campaign's dense cells).
    """
    valid = neighbours.valid
    k = valid.shape[-1]
    kept = max(1, int(valid.sum(axis=-1).max(initial=0)))
    if kept >= k:
        return neighbours
    order = np.argsort(~valid, axis=-1, kind='stable')[..., :kept]   # used slots first
    margin = neighbours.margin
    if np.ndim(margin):
        margin = take_slots(np.broadcast_to(margin, valid.shape), order)
    return NeighbourSet(take_slots(neighbours.points, order), take_slots(valid, order),
                        margin)


class NeighbourTable:
    """One receiver's record of its neighbours (the ``derg_agent`` side of the radio).

    Slots are created as agent ids are first heard. :meth:`receive` stores a packet;
    :func:`derg_ros.agent.step_agents` stacks the tables of the agents it steps and applies
    :func:`neighbour_view` to all of them at once.
    """

    def __init__(self, own_id: int, params: RadioParams, radius: float, spread: float):
        """``spread`` bounds ||p_k - shared_k||: S_a when p^v is shared, 0 when p is."""
        self.own_id = own_id
        self.params = params
        self.radius = radius
        self.spread = spread
        self.slots: dict[int, int] = {}
        self.stamp = np.zeros(0)
        self.points = np.zeros((0, 3))
        self.last_distance = np.zeros(0)
        self.version = 0
        """Counts the calls to :meth:`receive` that stored something (for caches)."""

    def receive(self, ids: np.ndarray, stamps: np.ndarray, points: np.ndarray,
                position: np.ndarray) -> list[str]:
        """Store packets (ids (K,), send times (K,), points (K, 3)); ``position`` is the
        receiver's own position [m]. Returns a message for each row refused (non-finite,
        own id), which the caller logs; older packets than the stored one are ignored."""
        problems = []
        finite = np.isfinite(points).all(axis=-1) & np.isfinite(stamps)
        distance = norm(points - position) + self.spread     # one call for every row
        for k, stamp, point, ok, dist in zip(ids.tolist(), stamps.tolist(), points, finite,
                                             distance.tolist()):
            k = int(k)
            if k == self.own_id:
                problems.append(f'neighbour data lists this agent (id {k}) itself')
                continue
            if not ok:
                problems.append(f'neighbour {k}: non-finite point {point.tolist()} or stamp')
                continue
            if k not in self.slots:
                self.slots[k] = len(self.slots)
                self.stamp = np.append(self.stamp, -np.inf)
                self.points = np.vstack([self.points, point])
                self.last_distance = np.append(self.last_distance, np.inf)
            j = self.slots[k]
            if stamp >= self.stamp[j]:
                self.stamp[j] = stamp
                self.points[j] = point
                self.last_distance[j] = dist
                self.version += 1
        return problems
