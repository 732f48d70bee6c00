"""The compiled kernels of the fused tick (:class:`~derg_ros.nodes.fused_tick.FusedTick`):
one agent's (:func:`fused_agent_tick`) or a batch's (:func:`fused_agents_tick`) whole 500 Hz
tick in one call (decode the odometry taken, judge it, the receivers' rules and the
governor's rows, encode each p^v message), built of inlined steps."""

from __future__ import annotations

from typing import Any

import numpy as np

from derg_msgs_py.stream_codecs import encode_reference_into, odometry_state_into
from derg_ros.core.compiled import inline_kernel, kernel
from derg_ros.core.derg_step import OUT_V, governor_rows
from derg_ros.core.reanchor import MISMATCH_LEVEL, sample_level
from derg_ros.nodes.rcl_direct import (
    CLOCK_REALTIME,
    IO_CLOCK,
    IO_PUBLISH,
    IO_PV_MSG,
    IO_PV_PUB,
    IO_RADIO_PUB,
    IO_RAW,
    IO_SUB,
    IO_TAKEN,
    IO_TIMESPEC,
    RCL_RET_OK,
    c_call3,
    take_into,
)
from derg_ros.radio.receiver import HOLD_FLAG, QUIET_FLAG, TOO_CLOSE_FLAG
from derg_ros.runtime.agent import (
    HOLD_NONE,
    ODOMETRY_ACCEPTED,
    odometry_refusal,
    own_hold_reason,
)
from derg_ros.runtime.agent_step import (
    neighbour_and_governor_rows,
    neighbour_reason,
)

FUSED_FALLBACK = -1
"""What :func:`fused_agent_tick` returns when the Python path must run the tick."""
TAKEN_NONE, TAKEN_STORED, TAKEN_OLDER = 0, 1, 2
"""What became of the taken odometry: none was taken, it is the newest (stored), or it was
older than the stored one (dropped without a word, as the Python path does)."""


@inline_kernel
def taken_odometry(data: Any, taken: bool, size: int, checks: np.ndarray,
                   offsets: np.ndarray, stamp_at: np.ndarray, values: np.ndarray,
                   scratch: np.ndarray, take_now: float, odom_stamp: float,
                   clock_tolerance: float, block: np.ndarray, gamma: float, v: np.ndarray,
                   x_new: np.ndarray) -> tuple[int, float]:
    """What becomes of one agent's taken odometry ``data`` (``taken`` False: none came):
    (``TAKEN_*``, the stamp of the stored odometry [s]), or (:data:`FUSED_FALLBACK`, ...)
    when the Python path must take it: another layout or a quaternion that is no rotation
    (its codec's ``size``, ``checks``, ``offsets``, ``stamp_at``; ``values`` and
    ``scratch`` work), a state refused by the guard at ``take_now`` [s] (``clock_tolerance``
    [s]), or a newer state outside the certified set of v (``block``, ``gamma``). The
    decoded state goes into ``x_new`` (12,)."""
    if not taken:
        return TAKEN_NONE, odom_stamp
    code, t = odometry_state_into(data, size, checks, offsets, stamp_at, values, scratch,
                                  x_new)
    if code != 1:                                # another layout, or not a rotation
        return FUSED_FALLBACK, odom_stamp
    if odometry_refusal(x_new, t, take_now, clock_tolerance) != ODOMETRY_ACCEPTED:
        return FUSED_FALLBACK, odom_stamp
    if t < odom_stamp:
        return TAKEN_OLDER, odom_stamp
    if not sample_level(block, gamma, x_new, v) <= MISMATCH_LEVEL:      # NaN: outside
        return FUSED_FALLBACK, odom_stamp
    return TAKEN_STORED, t


@inline_kernel
def governed_row_into(i: int, stored: int, x_new: np.ndarray, x_old: np.ndarray,
                      v: np.ndarray, goal: np.ndarray, now: float, odom_stamp: float,
                      odom_refused_at: float, neighbours_refused_at: float,
                      odom_timeout: float, radio_timeout: float, kx: np.ndarray,
                      kv: np.ndarray, kr: np.ndarray, hold: np.ndarray) -> int:
    """Row i of the governor kernel's inputs for one agent: its state (the taken one when
    ``stored`` is ``TAKEN_STORED``, else ``x_old``), v and goal, and its own hold at
    ``now`` [s] (:func:`~derg_ros.runtime.agent.own_hold_reason`, returned)."""
    x = x_new if stored == TAKEN_STORED else x_old
    reason = own_hold_reason(now, odom_stamp, odom_refused_at, neighbours_refused_at,
                             odom_timeout, radio_timeout, False)
    kx[i, :] = x
    kv[i, :] = v
    kr[i, :] = goal
    hold[i] = reason != HOLD_NONE
    return reason


@inline_kernel
def step_rows(now: float, steps: int, dt: float, use_neighbours: bool, stamp: np.ndarray,
              received: np.ndarray, heard: np.ndarray, last_distance: np.ndarray,
              delivered: np.ndarray, radio_at: np.ndarray, own_position: bool, radius: float,
              timeout: float, decentralized: bool, s_a: float, speed_bound: float,
              cylinder: bool, kx: np.ndarray, kv: np.ndarray, kr: np.ndarray,
              hold: np.ndarray, index: np.ndarray, walls: np.ndarray, obstacles: np.ndarray,
              neighbours: np.ndarray, c: np.ndarray, out: np.ndarray,
              flags: np.ndarray) -> None:
    """The batch's step of ``steps`` x ``dt`` [s] at ``now`` [s]: the neighbour rules and
    the governor (:func:`~derg_ros.runtime.agent_step.neighbour_and_governor_rows`) with agent
    constraints, the governor alone (:func:`~derg_ros.core.derg_step.governor_rows`) without."""
    h = steps * dt
    if use_neighbours:
        neighbour_and_governor_rows(now, stamp, received, heard, last_distance, delivered,
                                    radio_at, own_position, radius, timeout, decentralized,
                                    s_a, speed_bound, cylinder, kx, kv, kr, hold, index, walls,
                                    obstacles, neighbours, c, h, out, flags)
    else:
        governor_rows(kx, kv, kr, hold, index, walls, obstacles, neighbours, c, h, out)


@inline_kernel
def published_row(i: int, reason: int, use_neighbours: bool, flags: np.ndarray,
                  out: np.ndarray, v_new: np.ndarray, pv_raw: np.ndarray,
                  pv_offsets: np.ndarray, pv_stamp_at: np.ndarray, now: float,
                  pv_scratch: np.ndarray) -> int:
    """Agent i after the step: its hold reason (its own, else its neighbour flags'
    :func:`~derg_ros.runtime.agent_step.neighbour_reason`, returned), its new v from row i
    of ``out`` into ``v_new`` (4,), and its p^v message stamped ``now`` [s] into
    ``pv_raw``."""
    if use_neighbours and reason == HOLD_NONE and flags[i, HOLD_FLAG]:
        reason = neighbour_reason(flags[i, HOLD_FLAG], flags[i, TOO_CLOSE_FLAG],
                                  flags[i, QUIET_FLAG])
    for k in range(4):
        v_new[k] = out[i, OUT_V + k]
    encode_reference_into(pv_raw, pv_offsets, v_new, pv_stamp_at, now, pv_scratch)
    return reason


@kernel
def fused_agent_tick(data: bytes, taken: bool, take_now: float, now: float, steps: int,
                     odom_stamp: float, odom_refused_at: float, neighbours_refused_at: float,
                     radio_at: float, x_old: np.ndarray, v: np.ndarray, goal: np.ndarray,
                     x_new: np.ndarray, v_new: np.ndarray, size: int, checks: np.ndarray,
                     offsets: np.ndarray, stamp_at: np.ndarray, values: np.ndarray,
                     scratch: np.ndarray, odom_timeout: float, clock_tolerance: float,
                     radio_timeout: float, block: np.ndarray, gamma: float,
                     use_neighbours: bool, stamp: np.ndarray, received: np.ndarray,
                     heard: np.ndarray, last_distance: np.ndarray, delivered: np.ndarray,
                     own_position: bool, radius: float, timeout: float, decentralized: bool,
                     s_a: float, speed_bound: float, cylinder: bool, kx: np.ndarray,
                     kv: np.ndarray, kr: np.ndarray, hold: np.ndarray, index: np.ndarray,
                     walls: np.ndarray, obstacles: np.ndarray, neighbours: np.ndarray,
                     c: np.ndarray, dt: float, out: np.ndarray, flags: np.ndarray,
                     pv_raw: np.ndarray, pv_offsets: np.ndarray, pv_stamp_at: np.ndarray,
                     pv_scratch: np.ndarray, rows: np.ndarray) -> tuple[int, int, float]:
    """One agent's tick, Algorithm 1 with its guards, as :func:`tick_agents` runs it for
    one agent (derg_agent); returns (hold reason or :data:`FUSED_FALLBACK`, what became of
    the taken odometry (``TAKEN_*``), the stamp of the stored odometry [s]).

    Inputs: the taken odometry ``data`` (``taken`` False: none; its codec's ``size``,
    ``checks``, ``offsets``, ``stamp_at``, work ``values`` and ``scratch``), the clock
    read after the take ``take_now`` and the tick's ``now`` [s], the ``steps`` due; the
    runtime's ``odom_stamp``, ``odom_refused_at``, ``neighbours_refused_at`` and
    ``radio_at`` [s], its timeouts [s] and clock tolerance [s]; the re-anchor level's
    ``block`` and ``gamma`` (:func:`~derg_ros.core.reanchor.level_block`); the stored state
    ``x_old`` (12,), v and goal (4,); the padded neighbour table (N = 1) and its rules
    (used when ``use_neighbours``); the governor kernel's rows, world, constants ``c`` and
    step ``dt`` [s]; the p^v codec's buffer and layout.

    Outputs: the decoded state in ``x_new`` (12,) (the newest when ``TAKEN_STORED``), the
    new v in ``v_new`` (4,), the step's ``OUT_*`` row in ``rows`` (1, OUT_SIZE), the p^v
    message in ``pv_raw`` stamped ``now``. On :data:`FUSED_FALLBACK` none of them, and no
    state of the caller's, was written."""
    stored, t_odom = taken_odometry(data, taken, size, checks, offsets, stamp_at, values,
                                    scratch, take_now, odom_stamp, clock_tolerance, block,
                                    gamma, v, x_new)
    if stored == FUSED_FALLBACK:
        return FUSED_FALLBACK, TAKEN_NONE, odom_stamp
    reason = governed_row_into(0, stored, x_new, x_old, v, goal, now, t_odom,
                               odom_refused_at, neighbours_refused_at, odom_timeout,
                               radio_timeout, kx, kv, kr, hold)
    radio = np.empty(1)
    radio[0] = radio_at
    step_rows(now, steps, dt, use_neighbours, stamp, received, heard, last_distance,
              delivered, radio, own_position, radius, timeout, decentralized, s_a,
              speed_bound, cylinder, kx, kv, kr, hold, index, walls, obstacles, neighbours, c,
              out, flags)
    rows[:, :] = out
    reason = published_row(0, reason, use_neighbours, flags, out, v_new, pv_raw, pv_offsets,
                           pv_stamp_at, now, pv_scratch)
    return reason, stored, t_odom


@kernel
def fused_agents_tick(raws: np.ndarray, taken: np.ndarray, take_now: np.ndarray, now: float,
                      steps: int, odom_stamp: np.ndarray, odom_refused_at: np.ndarray,
                      neighbours_refused_at: np.ndarray, radio_at: np.ndarray,
                      x_old: np.ndarray, v: np.ndarray, goal: np.ndarray, x_new: np.ndarray,
                      v_new: np.ndarray, reasons: np.ndarray, stored: np.ndarray,
                      t_odom: np.ndarray, sizes: np.ndarray, checks: np.ndarray,
                      n_checks: np.ndarray, offsets: np.ndarray, stamp_at: np.ndarray,
                      values: np.ndarray, scratch: np.ndarray, odom_timeout: float,
                      clock_tolerance: float, radio_timeout: float, block: np.ndarray,
                      gamma: float, use_neighbours: bool, stamp: np.ndarray,
                      received: np.ndarray, heard: np.ndarray, last_distance: np.ndarray,
                      delivered: np.ndarray, own_position: bool, radius: float,
                      timeout: float, decentralized: bool, s_a: float, speed_bound: float,
                      cylinder: bool, kx: np.ndarray, kv: np.ndarray, kr: np.ndarray,
                      hold: np.ndarray, index: np.ndarray, walls: np.ndarray,
                      obstacles: np.ndarray, neighbours: np.ndarray, c: np.ndarray,
                      dt: float, out: np.ndarray, flags: np.ndarray, pv_raws: np.ndarray,
                      pv_offsets: np.ndarray, pv_stamp_at: np.ndarray,
                      pv_scratch: np.ndarray, rows: np.ndarray) -> bool:
    """:func:`fused_agent_tick` of N agents in one batch (derg_swarm), with the same
    per-agent calls, each agent's inputs a row (the odometry ``raws`` (N, S), its codec's
    ``sizes``, ``checks`` (N, C, 2) of which ``n_checks`` are used, ``offsets`` and
    ``stamp_at``; the stamps and times (N,); x, v, goal) and one step of the batch; the
    hold reasons, ``TAKEN_*`` and stored stamps into ``reasons``, ``stored`` and
    ``t_odom`` (N,), the new states and v into ``x_new`` (N, 12) and ``v_new`` (N, 4), each
    p^v message into a row of ``pv_raws``. False when any agent's tick must take the Python
    path (nothing was written then), else True."""
    n = raws.shape[0]
    for i in range(n):
        got, t = taken_odometry(raws[i, :sizes[i]], taken[i], sizes[i],
                                checks[i, :n_checks[i]], offsets[i], stamp_at[i], values,
                                scratch, take_now[i], odom_stamp[i], clock_tolerance, block,
                                gamma, v[i], x_new[i])
        if got == FUSED_FALLBACK:
            return False
        stored[i], t_odom[i] = got, t
    for i in range(n):
        reasons[i] = governed_row_into(i, stored[i], x_new[i], x_old[i], v[i], goal[i], now,
                                       t_odom[i], odom_refused_at[i],
                                       neighbours_refused_at[i], odom_timeout, radio_timeout,
                                       kx, kv, kr, hold)
    step_rows(now, steps, dt, use_neighbours, stamp, received, heard, last_distance,
              delivered, radio_at, own_position, radius, timeout, decentralized, s_a,
              speed_bound, cylinder, kx, kv, kr, hold, index, walls, obstacles, neighbours, c,
              out, flags)
    rows[:, :] = out
    for i in range(n):
        reasons[i] = published_row(i, reasons[i], use_neighbours, flags, out, v_new[i],
                                   pv_raws[i], pv_offsets, pv_stamp_at, now, pv_scratch)
    return True


@kernel
def direct_agent_tick(io: np.ndarray, taken_message: np.ndarray, raw: np.ndarray,
                      timespec: np.ndarray, radio_now: bool, now: float, steps: int,
                      odom_stamp: float, odom_refused_at: float,
                      neighbours_refused_at: float, radio_at: float, x_old: np.ndarray,
                      v: np.ndarray, goal: np.ndarray, x_new: np.ndarray, v_new: np.ndarray,
                      fixed: tuple) -> tuple[int, int, float, int, float, int]:
    """derg_agent's whole tick in one call: take the newest odometry from rcl (the
    :class:`~derg_ros.nodes.rcl_direct.DirectIO` ``io``), read the system clock after the
    take, run :func:`fused_agent_tick` on it (``fixed``: its arguments from ``size`` on:
    :meth:`~derg_ros.nodes.fused_tick.FusedTick.fixed_arguments`), and publish the p^v
    bytes it wrote (and, with ``radio_now``, their radio-rate copy).

    Returns (hold reason or :data:`FUSED_FALLBACK`, ``TAKEN_*``, stored stamp [s], bytes
    taken (0: none), the clock after the take ``take_now`` [s], rcl's return code of a take
    or publish that failed (else 0)). On :data:`FUSED_FALLBACK` nothing was published and
    the taken message waits in ``taken_message`` for the Python path."""
    ret, size = take_into(io, io[IO_SUB], io[IO_TAKEN], taken_message, io[IO_RAW], raw.size)
    if ret:
        return FUSED_FALLBACK, TAKEN_NONE, odom_stamp, 0, now, ret
    c_call3(io[IO_CLOCK], CLOCK_REALTIME, io[IO_TIMESPEC], 0)   # 2 arguments; the 3rd unread
    take_now = timespec[0] + 1e-9 * timespec[1]
    if size > raw.size:                          # another layout: the Python path
        return FUSED_FALLBACK, TAKEN_NONE, odom_stamp, size, take_now, 0
    reason, stored, t_odom = fused_agent_tick(
        raw[:size], size > 0, take_now, now, steps, odom_stamp, odom_refused_at,
        neighbours_refused_at, radio_at, x_old, v, goal, x_new, v_new, *fixed)
    if reason == FUSED_FALLBACK:
        return FUSED_FALLBACK, stored, t_odom, size, take_now, 0
    ret = c_call3(io[IO_PUBLISH], io[IO_PV_PUB], io[IO_PV_MSG], 0)
    if ret == RCL_RET_OK and radio_now:
        ret = c_call3(io[IO_PUBLISH], io[IO_RADIO_PUB], io[IO_PV_MSG], 0)
    return reason, stored, t_odom, size, take_now, ret
