"""An agent's 500 Hz tick in one compiled call, from the odometry bytes taken to the p^v
bytes published: derg_agent's one agent (:func:`fused_agent_tick`) and derg_swarm's
batch (:func:`fused_agents_tick`), made of the same inlined steps
(:func:`taken_odometry`, :func:`governed_row_into`, :func:`step_rows`,
:func:`published_row`).

derg_agent's tick runs, in Python, the odometry decode, its plausibility guard, the
re-anchor check, the hold reasons, the neighbour rules, the governor step and the encode of
p^v, each a compiled call with Python between them. On a machine shared by many agent
processes each tick starts with cold caches, and the interpreter's own work between those
calls is most of the tick (docs/compiled_kernel.md). :func:`fused_agent_tick` makes the
same calls, in the same order, inside one compiled function:

- :func:`~derg_msgs_py.stream_codecs.odometry_state_into` (the fixed-layout odometry decode),
- :func:`~derg_ros.runtime.agent.odometry_refusal` (the plausibility guard of the stamp and state),
- :func:`~derg_ros.core.reanchor.sample_level` (is the state inside the certified set of v?),
- :func:`~derg_ros.runtime.agent.own_hold_reason` and
  :func:`~derg_ros.runtime.agent_step.neighbour_and_governor_rows` (or
  :func:`~derg_ros.core.derg_step.governor_rows` without agent constraints),
- :func:`~derg_msgs_py.stream_codecs.encode_reference_into` (the p^v message's bytes).

Only the common tick is fused. Anything the Python path would log or treat as an
exception makes the kernel return :data:`FUSED_FALLBACK` before it changed any state: a
message of another layout or with a quaternion that is no rotation, a refused odometry, a
state outside the certified set of v (the re-anchor count), a re-anchor being confirmed,
no v yet (before the first odometry), and the ORCA filter (RVO2 runs from Python). The
caller then runs the Python path (:func:`~derg_ros.nodes.derg_agent.tick_agents`) on the
same taken message, so the two paths give the same bytes (test/test_fused_tick.py). A
batch takes the Python path whole when one of its agents must.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from derg_msgs_py.fixed_layout import FixedLayoutCodec
from derg_msgs_py.stream_codecs import encode_reference_into, odometry_state_into, odometry_values
from derg_ros.core.compiled import inline_kernel, kernel
from derg_ros.core.derg_step import OUT_SIZE, OUT_V, governor_rows
from derg_ros.core.governor import GovernorOutput, output_of
from derg_ros.core.model import hover_state
from derg_ros.core.reanchor import MISMATCH_LEVEL, level_block, sample_level
from derg_ros.radio.receiver import HOLD_FLAG, QUIET_FLAG, TOO_CLOSE_FLAG
from derg_ros.runtime.agent import (
    HOLD_NONE,
    ODOMETRY_ACCEPTED,
    AgentRuntime,
    odometry_refusal,
    own_hold_reason,
)
from derg_ros.runtime.agent_step import (
    COMPILE_STEPS,
    PaddedTables,
    neighbour_and_governor_rows,
    neighbour_reason,
    primed_copies,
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


class FusedTick:
    """The fused tick of a group of agents (derg_agent's one, :func:`fused_agent_tick`;
    derg_swarm's N, :func:`fused_agents_tick`): their runtimes, odometry codecs, p^v
    layout and neighbour arrays (``padding``). :meth:`step` runs a tick or says the Python
    path must; :meth:`message` is agent i's p^v message of the last fused tick."""

    def __init__(self, runtimes: Sequence[AgentRuntime], *,
                 odom_codecs: Sequence[FixedLayoutCodec], pv_codec: FixedLayoutCodec,
                 padding: PaddedTables) -> None:
        self.runtimes = list(runtimes)
        self.odom_codecs, self.pv_codec, self.padding = list(odom_codecs), pv_codec, padding
        n = len(self.runtimes)
        self.single = n == 1
        """One agent (derg_agent): :func:`fused_agent_tick`, else :func:`fused_agents_tick`."""
        gov = self.runtimes[0].governor
        self.compiled = bool(gov.reference_filter.compiled)
        """False for ORCA: every tick takes the Python path."""
        self.use_neighbours = bool(gov.agent_constraints)
        self.block, self.gamma = level_block(gov)
        self.rows = np.zeros((n, OUT_SIZE))
        """The last fused step's rows (the diagnostics read them)."""
        self.output: GovernorOutput = output_of(self.rows)
        self.no_table = (np.zeros((n, 1)), np.zeros((n, 1, 3)), np.zeros((n, 1), dtype=bool),
                         np.full((n, 1), np.inf), np.full((n, 1), -np.inf))
        self.no_flags = np.zeros((n, 3), dtype=np.bool_)
        self.pv_raws = np.tile(pv_codec.raw, (n, 1))
        """Each agent's p^v message (the codec's template, rewritten by each tick)."""
        if n > 1:
            self.sizes = np.array([c.size for c in self.odom_codecs], dtype=np.int64)
            self.raws = np.zeros((n, int(self.sizes.max())), dtype=np.uint8)
            width = max(len(c.checks) for c in self.odom_codecs)
            self.checks = np.zeros((n, width, 2), dtype=np.int64)
            for i, codec in enumerate(self.odom_codecs):
                self.checks[i, :len(codec.checks)] = codec.checks
            self.n_checks = np.array([len(c.checks) for c in self.odom_codecs],
                                     dtype=np.int64)
            self.offsets = np.array([c.offsets for c in self.odom_codecs], dtype=np.int64)
            self.stamp_at = np.array([c.stamp_at for c in self.odom_codecs], dtype=np.int64)
        self.fused = 0
        """Ticks run fused (the rest took the Python path)."""
        self._fixed: tuple | None = None
        self._kernel, self._versions = None, (-1,)

    def fixed_arguments(self) -> tuple:
        """The arguments of the fused kernel that change only with the neighbour tables'
        arrays (a packet received) or the governor kernel's rows: taken once per change,
        not per tick."""
        rts = self.runtimes
        lead, n = rts[0], len(rts)
        gov, settings = lead.governor, lead.settings
        tables = tuple(rt.neighbours for rt in rts)
        if self.use_neighbours:
            arrays = self.padding.arrays_of(tables)
            rules = self.padding.rules_of(gov, tables[0])
            flags = self.padding.flags
            kernel = lead.kernel_for(n, arrays[0].shape[1])
        else:
            arrays, flags = self.no_table, self.no_flags
            rules = (False, 0.0, 0.0, False, 0.0, 0.0, False)
            kernel = lead.kernel_for(n, 0)
        self._kernel, self._versions = kernel, tuple(t.version for t in tables)
        pv, world = self.pv_codec, kernel.world
        if n == 1:
            odom = self.odom_codecs[0]
            codec = (odom.size, odom.checks, odom.offsets, odom.stamp_at, odom.work,
                     odom.scratch)
        else:
            odom = self.odom_codecs[0]
            codec = (self.sizes, self.checks, self.n_checks, self.offsets, self.stamp_at,
                     odom.work, odom.scratch)
        return (*codec, settings.odom_timeout, settings.clock_tolerance,
                settings.radio.timeout, self.block, self.gamma, self.use_neighbours, *arrays,
                *rules, kernel.x, kernel.v, kernel.r, kernel.hold, kernel.index, world.walls,
                world.obstacles, kernel.neighbours, gov.constants, gov.erg.dt, kernel.out,
                flags, self.pv_raws[0] if n == 1 else self.pv_raws, pv.offsets, pv.stamp_at,
                pv.scratch, self.rows)

    def step(self, datas: Sequence[bytes | None], take_nows: Sequence[float], now: float,
             steps: int) -> bool:
        """One tick of ``steps`` governor steps at ``now`` [s] with each agent's odometry
        taken (``datas``, None where none came) at ``take_nows`` [s]; False when nothing
        was done and the Python path must run the tick on the same messages. True: each
        runtime's x, stamp, v, hold reason and last output are those of the tick, and
        :meth:`message` gives each p^v message."""
        if not self.compiled:
            return False
        if self.single:
            return self._step_one(datas[0], take_nows[0], now, steps)
        rts = self.runtimes
        if any(rt.v is None or rt.reanchor.count for rt in rts):
            return False
        if self._fixed is None or rts[0].kernel is not self._kernel or tuple(
                rt.neighbours.version for rt in rts) != self._versions:
            self._fixed = self.fixed_arguments()
        return self._step_many(datas, take_nows, now, steps)

    def _step_one(self, data: bytes | None, take_now: float, now: float, steps: int) -> bool:
        """:meth:`step` of one agent: :func:`fused_agent_tick`."""
        rt = self.runtimes[0]
        if rt.v is None or rt.reanchor.count:
            return False
        table = rt.neighbours
        if self._fixed is None or rt.kernel is not self._kernel or (
                table.version != self._versions[0]):
            self._fixed = self.fixed_arguments()
        x_new, v_new = np.empty(12), np.empty(4)
        taken = data is not None
        if taken and not isinstance(data, bytes):
            data = bytes(data)
        reason, stored, t_odom = fused_agent_tick(
            data if taken else b'', taken, take_now, now, steps, rt.odom_stamp,
            rt.odom_refused_at, table.refused_at, table.radio_at, rt.x, rt.v, rt.goal, x_new,
            v_new, *self._fixed)
        if reason == FUSED_FALLBACK:
            return False
        self._keep(rt, 0, stored, x_new, t_odom, v_new, reason)
        self.fused += 1
        return True

    def _step_many(self, datas: Sequence[bytes | None], take_nows: Sequence[float],
                   now: float, steps: int) -> bool:
        """:meth:`step` of N agents: :func:`fused_agents_tick`."""
        rts, n = self.runtimes, len(self.runtimes)
        taken = np.zeros(n, dtype=np.bool_)
        for i, data in enumerate(datas):
            if data is not None:
                if len(data) != self.sizes[i]:
                    return False                  # another layout: the Python path
                self.raws[i, :len(data)] = np.frombuffer(data, dtype=np.uint8)
                taken[i] = True
        x_new, v_new = np.empty((n, 12)), np.empty((n, 4))
        reasons, stored = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64)
        t_odom = np.empty(n)
        tables = [rt.neighbours for rt in rts]
        if not fused_agents_tick(
                self.raws, taken, np.array(take_nows, dtype=float), now, steps,
                np.array([rt.odom_stamp for rt in rts]),
                np.array([rt.odom_refused_at for rt in rts]),
                np.array([t.refused_at for t in tables]),
                np.array([t.radio_at for t in tables]), np.array([rt.x for rt in rts]),
                np.array([rt.v for rt in rts]), np.array([rt.goal for rt in rts]), x_new,
                v_new, reasons, stored, t_odom, *self._fixed):
            return False
        for i, rt in enumerate(rts):
            self._keep(rt, i, int(stored[i]), x_new[i], float(t_odom[i]), v_new[i],
                       int(reasons[i]))
        self.fused += 1
        return True

    def _keep(self, rt: AgentRuntime, i: int, stored: int, x_new: np.ndarray, t_odom: float,
              v_new: np.ndarray, reason: int) -> None:
        """Agent i's runtime after a fused tick, as the Python path leaves it."""
        if stored == TAKEN_STORED:
            rt.x, rt.odom_stamp = x_new, t_odom
            anchor = rt.reanchor                   # what Reanchor.observe keeps of a sample
            anchor.previous, anchor.previous_stamp = x_new, t_odom    # inside the set
        rt.v, rt.hold_reason = v_new, reason
        rt.last_output, rt.last_row = self.output, i

    def message(self, i: int) -> bytes:
        """Agent i's p^v message of the last fused tick."""
        return self.pv_raws[i].tobytes()


def compile_fused_tick(runtimes: Sequence[AgentRuntime], *,
                       odom_codecs: Sequence[FixedLayoutCodec], pv_codec: FixedLayoutCodec,
                       positions: dict[int, np.ndarray]) -> None:
    """The fused tick of ``runtimes`` (:class:`FusedTick`: one agent's kernel or the
    batch's) called once for each of :data:`~derg_ros.runtime.agent_step.COMPILE_STEPS`,
    with and without taken odometry, on fresh runtimes of the same settings and governor
    (the runtimes given are untouched; the codecs' buffers are scratch):
    :func:`~derg_ros.runtime.agent_step.primed_copies` of them at ``positions``, then
    odometry at rest at each start. So that numba compiles it (or loads it from its cache)
    before the node says ready."""
    copies = primed_copies(runtimes, positions=positions)
    dt = copies[0].governor.erg.dt
    fused = FusedTick(copies, odom_codecs=odom_codecs, pv_codec=pv_codec,
                      padding=PaddedTables())
    for k, steps in enumerate(COMPILE_STEPS):
        t = (1 + k) * dt
        datas = [codec.encode(odometry_values(hover_state(np.asarray(
            positions[rt.settings.agent_id], dtype=float))), t)
            for rt, codec in zip(copies, odom_codecs)]
        fused.step(datas, [t] * len(copies), t, steps)
        fused.step([None] * len(copies), [t] * len(copies), t, steps)
