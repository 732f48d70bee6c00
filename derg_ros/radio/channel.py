"""The Crazyflie radio as the agents see it: 100 Hz, range-limited, delayed and lossy.

The same model runs in the offline simulator and in the ``radio_bridge`` node, so that the
offline results predict the ROS graph. Every array has leading world axes ``(M, ...)``.

Each radio tick (every ``period`` seconds), for every ordered pair (receiver i, sender k) in
range, the sender's shared point of ``delay`` seconds ago arrives unless the packet is lost
(independently, probability ``loss``). The receiver keeps the latest packet of each sender
and its stamp (the time it was sent).

Shared point: p^v_k in the distributed policy, p_k in the decentralized one (Remark 1).
The link's parameters and metric are :mod:`derg_ros.radio.link`'s; what a receiver makes
of its packets, :mod:`derg_ros.radio.receiver`'s.
"""

from __future__ import annotations

import numpy as np

from derg_ros.core.compiled import kernel
from derg_ros.core.navigation import NeighbourSet
from derg_ros.core.world import agent_distance
from derg_ros.radio.link import POLICIES, RadioParams, metric_gap


@kernel
def _deliver(t: float, sent_stamp: np.ndarray, sent: np.ndarray, positions: np.ndarray,
             radius: float, cylinder: bool, loss: float, draws: np.ndarray, spread: float,
             received: np.ndarray, stamp: np.ndarray, delivered: np.ndarray,
             last_distance: np.ndarray, counts: np.ndarray) -> None:
    """One radio tick of :meth:`RadioState.update`, in place on the receivers' records
    (M, N_rx, N_tx, ...): every sender's point ``sent`` (M, N, D), stamped ``sent_stamp``
    (M, N) [s; NaN: nothing to send], reaches every other agent within ``radius`` of it
    (``positions`` (M, N, 3), agents' metric; a NaN position reaches no one) unless its
    draw in ``draws`` (M, N_rx, N_tx; empty without loss) is below ``loss``, or the
    receiver already holds a newer point of that sender (a packet overtaken by jitter); the
    distance bound at delivery is the point's distance from the receiver plus ``spread``.
    ``counts`` (3,) adds the packets sent, delivered and lost."""
    for w in range(sent.shape[0]):
        for k in range(sent.shape[1]):
            if not np.isfinite(sent_stamp[w, k]):
                continue
            counts[0] += 1.0
            for i in range(sent.shape[1]):
                if i == k or not metric_gap(positions[w, i], positions[w, k],
                                            cylinder)[0] <= radius:
                    continue
                if loss > 0.0 and draws[w, i, k] < loss:
                    counts[2] += 1.0
                    continue
                if sent_stamp[w, k] < stamp[w, i, k]:
                    continue
                counts[1] += 1.0
                for c in range(sent.shape[2]):
                    received[w, i, k, c] = sent[w, k, c]
                stamp[w, i, k] = sent_stamp[w, k]
                delivered[w, i, k] = t
                last_distance[w, i, k] = metric_gap(sent[w, k], positions[w, i],
                                                    cylinder)[0] + spread


class RadioState:
    """What every receiver last heard from every sender, for M worlds of N agents."""

    def __init__(self, params: RadioParams, shared0: np.ndarray, dt: float, radius: float,
                 *, cylinder: bool = False):
        """``shared0`` (M, N, D) is the initial shared point (known to all at t = 0): its
        position (3) [m; world], then D = 6 with the velocity [m/s; world] where the filter
        shares it (:attr:`~derg_ros.core.params.FilterParams.shares_velocities`);
        ``cylinder``: agents are vertical cylinders, ranged in xy (:func:`agent_distance`)."""
        if params.policy not in POLICIES:
            raise ValueError(f'policy must be one of {POLICIES}, got {params.policy!r}')
        if not 0.0 <= params.loss < 1.0:
            raise ValueError(f'loss must be in [0, 1), got {params.loss}')
        self.params = params
        self.radius = radius
        self.cylinder = cylinder
        self.dt = dt
        self.tick_steps = max(1, int(round(1.0 / (params.rate * dt))))
        self.delay_steps = int(round(params.delay / dt))
        m, n, _ = shared0.shape
        self.history = np.repeat(shared0[None], self.delay_steps + 1, axis=0)
        self.received = np.repeat(shared0[:, None, :, :], n, axis=1)  # (M, N_rx, N_tx, D)
        self.stamp = np.zeros((m, n, n))
        self.delivered = np.zeros((m, n, n))
        """Time [s] of each slot's last delivery (the radio tick it arrived at)."""
        self.heard = ~np.eye(n, dtype=bool)[None].repeat(m, axis=0)
        point0 = shared0[..., :3]
        self.last_distance = agent_distance(point0[:, None, :, :] - point0[:, :, None, :],
                                            cylinder=cylinder)
        self.rng = np.random.default_rng(params.seed)
        self.step_index = 0
        self.stamp_history = np.full((self.delay_steps + 1, m, n), np.nan)
        """The stamps [s] given with the shared points (:meth:`update`), newest first."""
        self.in_flight: list[list[np.ndarray]] = []
        """With jitter: packets sent and not yet arrived, [arrival (M, N) [s], stamp (M, N),
        points (M, N, D)] per radio tick, oldest first."""
        self.counts = np.zeros(3)
        """Packets sent, delivered (receiver-packet pairs) and lost so far."""

    def keep_worlds(self, keep: np.ndarray) -> None:
        """Drop the worlds not in the (M,) mask ``keep`` (the simulator retires them)."""
        self.history = self.history[:, keep]
        self.stamp_history = self.stamp_history[:, keep]
        self.received, self.stamp = self.received[keep], self.stamp[keep]
        self.delivered = self.delivered[keep]
        self.heard, self.last_distance = self.heard[keep], self.last_distance[keep]
        self.in_flight = [[a[keep] for a in packet] for packet in self.in_flight]

    def update(self, t: float, shared: np.ndarray, positions: np.ndarray,
               spread: float = 0.0, *, stamps: np.ndarray | None = None) -> None:
        """Record this step's shared points; deliver packets on radio ticks.

        ``positions`` (M, N, 3) decide who is in range of whom, at delivery. ``spread``
        bounds ||p_k - shared_k|| (S_a for a shared p^v, 0 for a shared p); with it the
        receiver keeps an upper bound of the distance between the two vehicles at each
        delivery. ``stamps`` (M, N) [s]: when each shared point was taken (radio_bridge:
        the message stamps; NaN for a sender not heard yet, which sends nothing); without
        them a point is stamped with the time it was recorded here.

        Without jitter a radio tick at t delivers the points recorded ``delay`` before it
        (whole steps of dt). With jitter each tick sends the newest points, and each packet
        arrives at the first update (every step of dt, not only the ticks) at or after
        t + delay + U(0, jitter): a jitter shorter than the radio period is not rounded up
        to a whole period. (radio_bridge updates once a tick, so there dt is the period.)
        """
        k = self.step_index
        self.step_index += 1
        tick = k % self.tick_steps == 0
        if self.params.jitter > 0.0:
            self._update_jittered(t, tick, shared, positions, spread, stamps)
            return
        self.history = np.roll(self.history, 1, axis=0)
        self.history[0] = shared
        if stamps is not None:
            self.stamp_history = np.roll(self.stamp_history, 1, axis=0)
            self.stamp_history[0] = stamps
        if not tick:
            return
        m, n, _ = shared.shape
        where = np.ascontiguousarray(positions, dtype=np.float64)
        if stamps is not None:     # the points taken delay ago (none in the first delay)
            back = self.delay_steps
            sent_stamp = self.stamp_history[back]
        else:                      # offline: shared0 stands for the points before t = 0
            back = min(self.delay_steps, k)
            sent_stamp = np.full((m, n), t - back * self.dt)
        self._deliver(t, sent_stamp, self.history[back], where, spread)

    def _update_jittered(self, t: float, tick: bool, shared: np.ndarray,
                         positions: np.ndarray, spread: float,
                         stamps: np.ndarray | None) -> None:
        """:meth:`update` with jitter: a tick sends the newest points (no history is
        kept), and every update delivers the packets in flight that are due by t."""
        if tick:
            m, n, _ = shared.shape
            sent_stamp = (np.array(stamps, dtype=float) if stamps is not None
                          else np.full((m, n), t))
            arrival = t + self.params.delay + self.rng.uniform(0.0, self.params.jitter, (m, n))
            self.in_flight.append([arrival, sent_stamp, np.array(shared, dtype=float)])
        where = None
        for packet in self.in_flight:
            due = packet[0] <= t + 1e-9
            if due.any():
                if where is None:
                    where = np.ascontiguousarray(positions, dtype=np.float64)
                self._deliver(t, np.where(due, packet[1], np.nan), packet[2], where, spread)
                packet[0] = np.where(due, np.inf, packet[0])
        if where is not None:
            self.in_flight = [p for p in self.in_flight if np.isfinite(p[0]).any()]

    def _deliver(self, t: float, sent_stamp: np.ndarray, sent: np.ndarray,
                 positions: np.ndarray, spread: float) -> None:
        m, n, _ = sent.shape
        draws = (self.rng.random((m, n, n)) if self.params.loss > 0.0
                 else np.zeros((0, 0, 0)))
        _deliver(t, np.ascontiguousarray(sent_stamp, dtype=np.float64),
                 np.ascontiguousarray(sent), positions, self.radius, self.cylinder,
                 self.params.loss, draws, spread, self.received, self.stamp, self.delivered,
                 self.last_distance, self.counts)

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
          have left it: the link has failed, and the receiver holds v until it hears again;
        - a sender whose packets still arrive but carry a point older than ``timeout`` (a
          delay longer than the timeout here; in the graph, a p^v stream that stalls on its
          way to the radio) is in range with data too old to use: the receiver holds v.

        The offline radio ticks for every receiver, so it is never quiet
        (:func:`neighbour_rows_into`'s ``radio_age``).

        ``p_v`` (M, N, 3) are the receivers' references. Returns the NeighbourSet
        (M, N, N) (slot k is sender k's; self masked out) and the (M, N) hold mask.
        """
        packed, hold = self.neighbour_rows(t, p_v, s_a, speed_bound, compact=False)
        return NeighbourSet(packed[..., :3], packed[..., 3] > 0.5, packed[..., 4]), hold

    def neighbour_rows(self, t: float, p_v: np.ndarray, s_a: float, speed_bound: float, *,
                       compact: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`neighbours` as the packed rows (M, N, K', 8) the governor takes
        (:func:`neighbour_rows`: with ``compact`` the used slots first, K' the most any
        receiver uses), and the (M, N) hold mask."""
        from derg_ros.radio.receiver import neighbour_rows  # the receiver's rules import ours
        packed, hold, _, _ = neighbour_rows(
            t, self.stamp, self.received, self.heard, self.last_distance, p_v, self.radius,
            self.params.timeout, self.params.policy, s_a, speed_bound,
            cylinder=self.cylinder, delivered_age=t - self.delivered, compact=compact)
        return packed, hold
