"""The receiving side of the radio: what an agent makes of the packets it heard.

The stale-data rules of a receiver (:func:`neighbour_rows_into`: which senders are used,
with what extra margin, and when the receiver holds), the worst-case point of Remark 1 for
the decentralized policy, and :class:`NeighbourTable`, one agent's checked record of its
neighbours in the graph. :mod:`derg_ros.radio.channel` is the sending side (delivery, delay,
jitter, loss, range); the offline simulator and the nodes both use these rules."""

from __future__ import annotations

import math

import numpy as np

from derg_ros.core.compiled import kernel, lead_of, rows
from derg_ros.core.navigation import NEIGHBOUR_COLUMNS, NEIGHBOUR_VELOCITY
from derg_ros.radio.link import POLICIES, metric_gap

WORST_CASE_EPSILON = 1e-6
"""[m] How far from p^v_i the worst-case point is kept when p^v_i lies within S_a of p_k:
the constraint's normal stays defined (pointing away from p_k) and its clearance is the
worst one, -2 R_a - 2 S_a."""


@kernel
def worst_case_point(p_k: np.ndarray, p_v_i: np.ndarray, s_a: float, cylinder: bool
                     ) -> tuple[float, float, float, float]:
    """(d, w_x, w_y, w_z): d = ||p_k - p^v_i|| (agents' metric) [m] and w the point of
    the set {p^v_k : ||p_k - p^v_k|| <= S_a} (38) closest to p^v_i [m; world]: what agent i
    must assume of neighbour k's reference when it knows only k's position (Remark 1,
    decentralized).

    With u = (p_k - p^v_i) / d, it is p_k - min(S_a, d - eps) u. For d > S_a this is
    Remark 1's p_k - S_a (p_k - p^v_i) / ||p_k - p^v_i||. For d <= S_a, Remark 1's formula
    would put the point behind p^v_i, at S_a - d on the far side from p_k, so the repulsion
    (35) and the projection normal would point towards p_k and pull the agents together
    (two agents hovering 0.25 m apart with S_a = 0.7 collided in 0.35 s). There p^v_i is
    itself a possible p^v_k: the constraint is violated at its worst, and the point is taken
    eps from p^v_i on the side of p_k, so the normal points away from p_k
    (:data:`WORST_CASE_EPSILON`); :func:`neighbour_rows` then holds v. For cylinders the
    shift is horizontal.
    """
    d, g_x, g_y, g_z = metric_gap(p_k, p_v_i, cylinder)
    shift = min(s_a, max(d - WORST_CASE_EPSILON, 0.0)) / max(d, 1e-300)
    return d, p_k[0] - shift * g_x, p_k[1] - shift * g_y, p_k[2] - shift * g_z


@kernel
def _worst_case_rows(p_k: np.ndarray, p_v_i: np.ndarray, s_a: float, cylinder: bool,
                     out: np.ndarray) -> None:
    for i in range(p_k.shape[0]):
        for q in range(p_k.shape[1]):
            _, out[i, q, 0], out[i, q, 1], out[i, q, 2] = worst_case_point(
                p_k[i, q], p_v_i[i], s_a, cylinder)


def worst_case_reference(p_k: np.ndarray, p_v_i: np.ndarray, s_a: float, *,
                         cylinder: bool = False) -> np.ndarray:
    """:func:`worst_case_point` of neighbours' positions p_k (..., K, 3) seen from
    p_v_i (..., 3): (..., K, 3)."""
    p_k = np.asarray(p_k, dtype=np.float64)
    lead = lead_of(p_k[..., 0, :], p_v_i, widths=(3, 3))
    k = p_k.shape[-2]
    out = np.empty((math.prod(lead), k, 3))
    _worst_case_rows(rows(p_k, lead, (k, 3)), rows(p_v_i, lead, 3), float(s_a),
                     bool(cylinder), out)
    return out.reshape(lead + (k, 3))


HOLD_FLAG, TOO_CLOSE_FLAG, QUIET_FLAG = 0, 1, 2
"""Columns of the per-receiver flags of :func:`neighbour_rows_into`."""


@kernel
def neighbour_rows_into(t: float, stamp: np.ndarray, received: np.ndarray,
                        heard: np.ndarray, last_distance: np.ndarray,
                        delivered_age: np.ndarray, radio_age: float, p_v: np.ndarray,
                        radius: float, timeout: float, decentralized: bool, s_a: float,
                        speed_bound: float, cylinder: bool, compact: bool,
                        out: np.ndarray, flags: np.ndarray) -> int:
    """The receiver's rules of :meth:`RadioState.neighbours` for one receiver with K slots.

    ``stamp`` (K,) send times [s], ``received`` (K, D) last shared points [m; world]
    (D = 6: and the senders' velocities [m/s; world]),
    ``heard`` (K,) slots that ever delivered, ``last_distance`` (K,) the distance bound at
    the last delivery [m], ``delivered_age`` (K,) time since each slot last arrived [s],
    ``radio_age`` time since the receiver last heard the radio at all [s] (NaN: never),
    ``p_v`` (3,) the receiver's reference; distances in the agents' metric.

    Writes packed rows (:data:`~derg_ros.core.navigation.NEIGHBOUR_COLUMNS`: point, 1.0 where
    used, stale-data margin v_max age, velocity or 0) into ``out``: with ``compact``, the
    used slots in
    their order into ``out[:count]`` and the rest unused (valid 0); without, every slot at
    its own row. Also the receiver's ``flags`` (3,) bool: hold, too close, quiet.
    Returns ``count``, the number of used slots.

    - An age is never taken below 0: a stamp up to the clock tolerance ahead counts as
      sent now (:class:`NeighbourTable` refuses later ones).
    - Slot k is used while its age <= ``timeout`` and its point (the worst-case point of
      (38) when positions are shared, :func:`worst_case_point`) is within
      ``radius + v_max age`` of p^v_i. Decentralized: a fresh neighbour whose position lies
      within S_a of p^v_i holds v (too close).
    - A sender silent for longer than ``timeout`` holds v if it was too deep inside the
      range to have left it since (distance bound at delivery + 2 v_max timeout < radius),
      or if its rows still arrive (``delivered_age`` <= ``timeout``: in range, with data
      too old to use). A sender near the edge that fell silent is taken to have left.
    - That last rule is right only while the radio itself is heard: with ``radio_age`` >
      ``timeout`` the radio is quiet, and the receiver holds (quiet). Without it a graph
      whose neighbour stream stalled (an overloaded process, a stopped radio_bridge)
      dropped the senders near the edge and flew on towards them.
    """
    hold, too_close = False, False
    count = 0
    for q in range(stamp.shape[0]):
        age = max(t - stamp[q], 0.0)
        fresh = age <= timeout
        if decentralized:
            d_own, w_x, w_y, w_z = worst_case_point(received[q], p_v, s_a, cylinder)
            if heard[q] and fresh and d_own <= s_a:
                too_close = True
        else:
            w_x, w_y, w_z = received[q, 0], received[q, 1], received[q, 2]
        if heard[q] and not fresh and (last_distance[q] + 2.0 * speed_bound * timeout
                                       < radius or delivered_age[q] <= timeout):
            hold = True
        used = heard[q] and fresh and (metric_gap((w_x, w_y, w_z), p_v, cylinder)[0]
                                       <= radius + speed_bound * age)
        if used or not compact:
            row = count if compact else q
            out[row, 0], out[row, 1], out[row, 2] = w_x, w_y, w_z
            out[row, 3] = 1.0 if used else 0.0
            out[row, 4] = speed_bound * age
            for c in range(3):
                out[row, NEIGHBOUR_VELOCITY + c] = (received[q, 3 + c]
                                                    if received.shape[1] >= 6 else 0.0)
        if used:
            count += 1
    if compact:
        for q in range(count, out.shape[0]):
            out[q, 3] = 0.0
    quiet = radio_age > timeout                     # NaN (never heard) is not quiet
    flags[HOLD_FLAG] = hold or too_close or quiet
    flags[TOO_CLOSE_FLAG] = too_close
    flags[QUIET_FLAG] = quiet
    return count


@kernel
def _neighbour_rows(t: float, stamp: np.ndarray, received: np.ndarray, heard: np.ndarray,
                    last_distance: np.ndarray, delivered_age: np.ndarray,
                    radio_age: np.ndarray, p_v: np.ndarray, radius: float, timeout: float,
                    decentralized: bool, s_a: float, speed_bound: float, cylinder: bool,
                    compact: bool, out: np.ndarray, flags: np.ndarray) -> int:
    most = 0
    for i in range(stamp.shape[0]):
        most = max(most, neighbour_rows_into(
            t, stamp[i], received[i], heard[i], last_distance[i], delivered_age[i],
            radio_age[i], p_v[i], radius, timeout, decentralized, s_a, speed_bound,
            cylinder, compact, out[i], flags[i]))
    return most


def neighbour_rows(t: float, stamp: np.ndarray, received: np.ndarray, heard: np.ndarray,
                   last_distance: np.ndarray, p_v: np.ndarray, radius: float, timeout: float,
                   policy: str, s_a: float, speed_bound: float, *, cylinder: bool = False,
                   delivered_age: np.ndarray | None = None,
                   radio_age: np.ndarray | None = None, compact: bool = True
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`neighbour_rows_into` for receivers of any leading shape (...): ``stamp``,
    ``heard``, ``last_distance``, ``delivered_age`` (..., K), ``received`` (..., K, D),
    ``p_v`` (..., 3), ``radio_age`` (...) (None: never heard, no quiet rule;
    ``delivered_age`` None: never more recent than the stamp).

    Returns (packed (..., K', 8), hold, too_close, quiet (...)). With ``compact`` the used
    slots of each receiver come first, in their order, and K' is the largest count of used
    slots of any receiver (at least 1, at most K); without, slot k is sender k's (K' = K).
    An unused slot adds exactly nothing to (35)-(36) (its clearance is +inf) and its
    constraint never binds in the projection, so :func:`~derg_ros.core.governor.governor_step`
    gives the same result, bit for bit, on the K' slots as on all K: in a 16 m cube a
    5.9 m radius holds a fraction of the swarm (the campaign's dense cells).
    """
    if policy not in POLICIES:
        raise ValueError(f'policy must be one of {POLICIES}, got {policy!r}')
    stamp = np.asarray(stamp, dtype=np.float64)
    lead, k = stamp.shape[:-1], stamp.shape[-1]
    count = math.prod(lead)
    if delivered_age is None:
        delivered_age = np.full(lead + (k,), np.inf)
    if radio_age is None:
        radio_age = np.full(lead, np.nan)
    heard = np.asarray(heard)
    if heard.shape != lead + (k,) or heard.dtype != np.bool_ or not heard.flags.c_contiguous:
        heard = np.ascontiguousarray(np.broadcast_to(heard, lead + (k,)), dtype=np.bool_)
    out = np.empty((count, k, NEIGHBOUR_COLUMNS))
    flags = np.empty((count, 3), dtype=np.bool_)
    received = np.asarray(received, dtype=np.float64)
    most = _neighbour_rows(
        float(t), rows(stamp, lead, k), rows(received, lead, (k, received.shape[-1])),
        heard.reshape(count, k), rows(last_distance, lead, k), rows(delivered_age, lead, k),
        rows(radio_age, lead).reshape(count), rows(p_v, lead, 3), float(radius),
        float(timeout), policy == 'decentralized', float(s_a), float(speed_bound),
        bool(cylinder), bool(compact), out, flags)
    kept = (min(k, max(1, most)) if k else 0) if compact else k
    packed = out[:, :kept].reshape(lead + (kept, NEIGHBOUR_COLUMNS))
    flags = flags.reshape(lead + (3,))
    return packed, flags[..., HOLD_FLAG], flags[..., TOO_CLOSE_FLAG], flags[..., QUIET_FLAG]


