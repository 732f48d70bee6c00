"""An agent's table of what it heard from its neighbours: one slot per agent id of the
scenario, each packet's rows checked and stored by the compiled :func:`receive_rows`
(refusals counted and named by cause), and the silent ones listed; the receiver's rules of
:mod:`derg_ros.radio.receiver` then judge the table at each step."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from derg_ros.core.compiled import kernel, writable
from derg_ros.core.plausibility import (
    CLOCK_TOLERANCE,
    MAX_ROWS_PER_AGENT,
    stamp_in_future,
    step_is_plausible,
)
from derg_ros.radio.link import RadioParams, metric_gap

REFUSED_ROWS = {3: 'own id', 4: 'unknown id', 5: 'not finite', 6: 'implausible velocity',
                7: 'future stamp', 8: 'conflicting rows', 9: 'implausible jump'}
"""Codes of :func:`receive_rows` for a refused row, and their causes."""
RECEIVED, REORDERED, NEW_SENDER = 0, 1, 2
"""Codes of :func:`receive_rows` for a row that is not refused: stored; older than the
stored one (dropped, the sender counted as delivered); its sender has no slot yet."""
(OWN_ID, UNKNOWN_ID, NOT_FINITE, TOO_FAST, FUTURE_STAMP, CONFLICTING_ROWS,
 IMPLAUSIBLE_JUMP) = REFUSED_ROWS


@kernel
def receive_rows(start: int, ids: np.ndarray, stamps: np.ndarray, points: np.ndarray,
                 position: np.ndarray, now: float, own_id: int, allowed: np.ndarray,
                 any_id: bool, slot_ids: np.ndarray, stamp: np.ndarray, stored: np.ndarray,
                 last_distance: np.ndarray, delivered: np.ndarray, spread: float,
                 speed_bound: float, cylinder: bool, clock_tolerance: float,
                 timeout: float, codes: np.ndarray, detail: np.ndarray) -> tuple[int, bool]:
    """The rules of :meth:`NeighbourTable.receive` for the rows ``start``... of one message,
    in order, each against its sender's slot as the rows before it left it; the stores in
    place. ``ids`` (K,) int, ``stamps`` (K,) send times [s], ``points`` (K, D) [m; world]
    (D = 6: and velocities [m/s]), ``position`` (3,) the receiver's [m]; the table's
    ``slot_ids`` (S,), ``stamp`` (S,), ``stored`` (S, D), ``last_distance`` (S,) and
    ``delivered`` (S,); ``allowed`` the scenario's ids (unless ``any_id``).

    Writes each row's code (:data:`REFUSED_ROWS`, or :data:`RECEIVED`, :data:`REORDERED`)
    into ``codes`` and, for the speed rules, (distance [m] or speed [m/s], stamp
    difference [s]) into ``detail`` (K, 2). Stops at the first row whose sender has no
    slot (code :data:`NEW_SENDER`): returns (that row, whether anything was stored), or
    (K, ...) when every row was judged. A row refused is never stored."""
    anything = False
    width = points.shape[1]
    for q in range(start, ids.shape[0]):
        k = ids[q]
        if k == own_id:
            codes[q] = OWN_ID
            continue
        if not any_id:
            known = False
            for a in allowed:
                if a == k:
                    known = True
                    break
            if not known:
                codes[q] = UNKNOWN_ID
                continue
        finite = np.isfinite(stamps[q])
        for c in range(width):
            finite = finite and np.isfinite(points[q, c])
        if not finite:
            codes[q] = NOT_FINITE
            continue
        if width > 3:
            speed = np.sqrt(points[q, 3] ** 2 + points[q, 4] ** 2 + points[q, 5] ** 2)
            if speed > speed_bound:
                codes[q], detail[q, 0] = TOO_FAST, speed
                continue
        if stamp_in_future(stamps[q], now, clock_tolerance):
            codes[q] = FUTURE_STAMP
            continue
        j = -1
        for s in range(slot_ids.shape[0]):
            if slot_ids[s] == k:
                j = s
                break
        if j < 0:
            codes[q] = NEW_SENDER
            return q, anything
        step = np.sqrt((points[q, 0] - stored[j, 0]) ** 2 + (points[q, 1] - stored[j, 1]) ** 2
                       + (points[q, 2] - stored[j, 2]) ** 2)
        detail[q, 0], detail[q, 1] = step, stamps[q] - stamp[j]
        plausible = step_is_plausible(step, abs(stamps[q] - stamp[j]), speed_bound)
        if stamps[q] < stamp[j]:
            # reordered: the newer packet is kept, but the sender is in range; one sender's
            # rows obey the speed bound in either order, so an older row this far from the
            # stored one is a second source
            delivered[j] = now
            anything = True
            codes[q] = REORDERED if plausible else CONFLICTING_ROWS
            continue
        if now - stamp[j] <= timeout and not plausible:
            codes[q] = IMPLAUSIBLE_JUMP
            continue
        stamp[j] = stamps[q]
        for c in range(width):
            stored[j, c] = points[q, c]
        last_distance[j] = metric_gap(points[q], position, cylinder)[0] + spread
        delivered[j] = now
        anything = True
        codes[q] = RECEIVED
    return ids.shape[0], anything


class NeighbourTable:
    """One receiver's record of its neighbours (the ``derg_agent`` side of the radio).

    Slots are created as agent ids of the scenario are first heard. :meth:`receive` checks
    and stores a packet; :func:`derg_ros.runtime.agent_step.step_agents` stacks the tables
    of the agents it steps and applies :func:`neighbour_rows` to all of them at once.

    Refused (each counted in :attr:`refusals` by cause, and :attr:`refused_at` set, which
    holds the receiver for one ``timeout``): a message of more than
    :data:`~derg_ros.core.plausibility.MAX_ROWS_PER_AGENT` rows per agent of the scenario; rows
    that list the receiver itself or an id outside the scenario, are not finite, are
    stamped beyond the clock tolerance in the future, move the sender's point faster than
    ``speed_bound`` allows since its last fresh packet, or share a velocity faster than it
    (a table that keeps velocities; a message of points of another width is refused whole,
    as 'layout'). A refused row is never stored, so
    a stamp can never lock the slot against later packets. An older packet than the stored
    one (reordered by jitter) is dropped without a refusal, unless its point is farther
    from the stored one than ``speed_bound`` allows between their stamps: one sender's
    rows obey the bound in either order, so that is refused as 'conflicting rows' (two
    sources for one id), and the receiver holds while they keep coming.

    It also keeps when each slot last arrived (:attr:`delivered`) and when the radio was
    last heard at all (:attr:`radio_at`), for the in-range and quiet-radio rules of
    :func:`neighbour_rows_into`.
    """

    def __init__(self, own_id: int, params: RadioParams, radius: float, spread: float, *,
                 ids: Sequence[int] | None = None, speed_bound: float = np.inf,
                 cylinder: bool = False, clock_tolerance: float = CLOCK_TOLERANCE,
                 velocities: bool = False):
        """``spread`` bounds ||p_k - shared_k||: S_a when p^v is shared, 0 when p is.
        ``velocities``: each point also carries its sender's velocity [m/s; world]
        (points (K, 6), for the second-order CBF).
        ``ids`` are the scenario's agents (None: any id), ``speed_bound`` [m/s] the fastest
        a shared point can move (the reference speed bound for p^v, the vehicle's for p)."""
        self.own_id = own_id
        self.params = params
        self.radius = radius
        self.spread = spread
        self.ids = None if ids is None else frozenset(int(i) for i in ids)
        self.max_rows = (MAX_ROWS_PER_AGENT * max(1, len(self.ids)) if self.ids is not None
                         else None)
        self.speed_bound = speed_bound
        self.cylinder = cylinder
        self.clock_tolerance = clock_tolerance
        self.slots: dict[int, int] = {}
        """Each sender's slot by id, in the order they were first heard."""
        self._slot_ids = np.zeros(0, dtype=np.int64)
        self._allowed = np.array(sorted(self.ids or ()), dtype=np.int64)
        self.stamp = np.zeros(0)
        self.points = np.zeros((0, 6 if velocities else 3))
        """The last shared point of each slot (K, 3) [m; world], or (K, 6) with the
        velocity [m/s; world]."""
        self.last_distance = np.zeros(0)
        self.delivered = np.zeros(0)
        """Receive time [s] of each slot's last row (a repeated or reordered one included)."""
        self.radio_at = np.nan
        """Receive time [s] of the last message within the row bound, empty ones included
        (radio_bridge's heartbeat); NaN until the first."""
        self.version = 0
        """Counts the calls to :meth:`receive` that stored something (for caches)."""
        self.refusals: dict[str, int] = {}
        """Refused rows (or messages) per cause."""
        self.refused_at = -np.inf
        """Receive time [s] of the last refusal."""

    def silent(self, now: float) -> list[tuple[int, float]]:
        """The senders heard before whose newest point is older than the timeout at
        ``now`` [s], as (id, stamp of that point [s]), the longest silent first: who a
        receiver that holds on stale neighbour data (:func:`neighbour_rows_into`'s rule)
        is waiting for."""
        timeout = self.params.timeout
        out = [(i, float(self.stamp[j])) for i, j in self.slots.items()
               if np.isfinite(self.stamp[j]) and now - self.stamp[j] > timeout]
        return sorted(out, key=lambda e: e[1])

    def refuse(self, cause: str, now: float, count: int = 1) -> None:
        """Count ``count`` refused rows of ``cause`` received at ``now`` [s] (also for a
        message its caller could not decode); the receiver holds for one timeout."""
        self.refusals[cause] = self.refusals.get(cause, 0) + count
        self.refused_at = max(self.refused_at, now)

    def _refuse(self, cause: str, message: str, now: float,
                problems: list[tuple[str, str]], count: int = 1) -> None:
        self.refuse(cause, now, count)
        problems.append((cause, message))

    def receive(self, ids: np.ndarray, stamps: np.ndarray, points: np.ndarray,
                position: np.ndarray, now: float) -> list[tuple[str, str]]:
        """Check and store packets (ids (K,), send times (K,) [s], points (K, 3) [m;
        world], or (K, 6) with the velocities [m/s; world] where the table keeps them);
        ``position`` is the receiver's own position [m], ``now`` its clock [s].
        Returns (cause, message) for each refusal, which the caller logs (rate-limited per
        cause)."""
        problems: list[tuple[str, str]] = []
        if self.max_rows is not None and len(ids) > self.max_rows:
            self._refuse('too many rows', f'neighbour data of {len(ids)} rows refused (at '
                         f'most {self.max_rows} for {len(self.ids)} agents)', now, problems,
                         len(ids))
            return problems
        self.radio_at = now
        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != self.points.shape[1]:
            self._refuse('layout', f'neighbour points of shape {points.shape}, expected '
                         f'(K, {self.points.shape[1]})', now, problems, len(ids))
            return problems
        ids = np.ascontiguousarray(ids, dtype=np.int64)
        stamps = writable(np.ascontiguousarray(stamps, dtype=np.float64))
        points = writable(np.ascontiguousarray(points))
        position = writable(np.ascontiguousarray(position, dtype=np.float64))
        codes = np.empty(len(ids), dtype=np.int64)
        detail = np.zeros((len(ids), 2))
        q, stored = 0, False
        while q < len(ids):
            q, more = receive_rows(
                q, ids, stamps, points, position, now, self.own_id, self._allowed,
                self.ids is None, self._slot_ids, self.stamp, self.points, self.last_distance,
                self.delivered, self.spread, self.speed_bound, self.cylinder,
                self.clock_tolerance, self.params.timeout, codes, detail)
            stored |= more
            if q < len(ids):                     # a sender first heard: its slot, then on
                self._add_slot(int(ids[q]))
        if stored:
            self.version += 1
        for q in np.flatnonzero(codes > NEW_SENDER):
            self._refuse(REFUSED_ROWS[codes[q]], self._refusal(
                codes[q], int(ids[q]), float(stamps[q]), points[q], detail[q], now), now,
                problems)
        return problems

    def _add_slot(self, k: int) -> None:
        """A slot for sender ``k``, never heard (stamp -inf: not used until it is stored)."""
        self.slots[k] = len(self.slots)
        self._slot_ids = np.append(self._slot_ids, k)
        self.stamp = np.append(self.stamp, -np.inf)
        self.points = np.vstack([self.points, np.zeros((1, self.points.shape[1]))])
        self.last_distance = np.append(self.last_distance, np.inf)
        self.delivered = np.append(self.delivered, -np.inf)

    def _refusal(self, code: int, k: int, stamp: float, point: np.ndarray,
                 detail: np.ndarray, now: float) -> str:
        """The message of a row :func:`receive_rows` refused with ``code``."""
        bound = f'{self.speed_bound:g} m/s'
        if code == OWN_ID:
            return f'neighbour data lists this agent (id {k}) itself'
        if code == UNKNOWN_ID:
            return f'neighbour id {k} is not an agent of the scenario {sorted(self.ids)}'
        if code == NOT_FINITE:
            return f'neighbour {k}: non-finite point {point.tolist()} or stamp {stamp}'
        if code == TOO_FAST:
            return (f'neighbour {k}: velocity {np.round(point[3:], 3).tolist()} is faster '
                    f'than {bound}')
        if code == FUTURE_STAMP:
            return (f'neighbour {k}: stamp {stamp:.3f} s is {stamp - now:.3f} s ahead of '
                    'this clock')
        if code == CONFLICTING_ROWS:
            return (f'neighbour {k}: a row {-detail[1]:.3f} s older than the stored one is '
                    f'{detail[0]:.3f} m from it (bound {bound}): two sources for one id?')
        return (f'neighbour {k}: point {np.round(point[:3], 3).tolist()} is '
                f'{detail[0]:.3f} m from its last one, {detail[1]:.3f} s before (bound '
                f'{bound})')
