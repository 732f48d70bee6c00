"""One agent's 500 Hz tick in one compiled call: from the odometry bytes taken to the p^v
bytes published.

derg_agent's tick runs, in Python, the odometry decode, its plausibility guard, the
re-anchor check, the hold reasons, the neighbour rules, the governor step and the encode of
p^v, each a compiled call with Python between them. On a machine shared by many agent
processes each tick starts with cold caches, and the interpreter's own work between those
calls is most of the tick (docs/compiled_kernel.md). :func:`fused_agent_tick` makes the
same calls, in the same order, inside one compiled function:

- :func:`~derg_msgs_py.codecs.odometry_state_into` (the fixed-layout odometry decode),
- :func:`~derg_ros.agent.odometry_refusal` (the plausibility guard of the stamp and state),
- :func:`~derg_ros.reanchor.sample_level` (is the state inside the certified set of v?),
- :func:`~derg_ros.agent.own_hold_reason` and
  :func:`~derg_ros.agent.neighbour_and_governor_rows` (or
  :func:`~derg_ros.governor.governor_rows` without agent constraints),
- :func:`~derg_msgs_py.codecs.encode_reference_into` (the p^v message's bytes).

Only the common tick is fused. Anything the Python path would log or treat as an
exception makes the kernel return :data:`FUSED_FALLBACK` before it changed any state: a
message of another layout or with a quaternion that is no rotation, a refused odometry, a
state outside the certified set of v (the re-anchor count), a re-anchor being confirmed,
no v yet (before the first odometry), and the ORCA filter (RVO2 runs from Python). The
caller then runs the Python path (:func:`~derg_ros.nodes.derg_agent.tick_agents`) on the
same taken message, so the two paths give the same bytes (test/test_fused_tick.py).
"""

from __future__ import annotations

import numpy as np

from derg_msgs_py.codecs import (
    FixedLayoutCodec,
    encode_reference_into,
    odometry_state_into,
    odometry_values,
)
from derg_ros.agent import (
    COMPILE_STEPS,
    HOLD_NONE,
    ODOMETRY_ACCEPTED,
    AgentRuntime,
    PaddedTables,
    neighbour_and_governor_rows,
    neighbour_reason,
    odometry_refusal,
    own_hold_reason,
)
from derg_ros.compiled import kernel
from derg_ros.governor import OUT_SIZE, OUT_V, GovernorOutput, governor_rows, output_of
from derg_ros.model import hover_state
from derg_ros.reanchor import MISMATCH_LEVEL, level_block, sample_level
from derg_ros.receiver import HOLD_FLAG, QUIET_FLAG, TOO_CLOSE_FLAG

FUSED_FALLBACK = -1
"""What :func:`fused_agent_tick` returns when the Python path must run the tick."""
TAKEN_NONE, TAKEN_STORED, TAKEN_OLDER = 0, 1, 2
"""What became of the taken odometry: none was taken, it is the newest (stored), or it was
older than the stored one (dropped without a word, as the Python path does)."""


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
    one agent; returns (hold reason or :data:`FUSED_FALLBACK`, what became of the taken
    odometry (``TAKEN_*``), the stamp of the stored odometry [s]).

    Inputs: the taken odometry ``data`` (``taken`` False: none; its codec's ``size``,
    ``checks``, ``offsets``, ``stamp_at``, work ``values`` and ``scratch``), the clock
    read after the take ``take_now`` and the tick's ``now`` [s], the ``steps`` due; the
    runtime's ``odom_stamp``, ``odom_refused_at``, ``neighbours_refused_at`` and
    ``radio_at`` [s], its timeouts [s] and clock tolerance [s]; the re-anchor level's
    ``block`` and ``gamma`` (:func:`~derg_ros.reanchor.level_block`); the stored state
    ``x_old`` (12,), v and goal (4,); the padded neighbour table (N = 1) and its rules
    (used when ``use_neighbours``); the governor kernel's rows, world, constants ``c`` and
    step ``dt`` [s]; the p^v codec's buffer and layout.

    Outputs: the decoded state in ``x_new`` (12,) (the newest when ``TAKEN_STORED``), the
    new v in ``v_new`` (4,), the step's ``OUT_*`` row in ``rows`` (1, OUT_SIZE), the p^v
    message in ``pv_raw`` stamped ``now``. On :data:`FUSED_FALLBACK` none of them, and no
    state of the caller's, was written."""
    stored = TAKEN_NONE
    t_odom = odom_stamp
    if taken:
        code, t = odometry_state_into(data, size, checks, offsets, stamp_at, values, scratch,
                                      x_new)
        if code != 1:                            # another layout, or not a rotation
            return FUSED_FALLBACK, stored, t_odom
        if odometry_refusal(x_new, t, take_now, clock_tolerance) != ODOMETRY_ACCEPTED:
            return FUSED_FALLBACK, stored, t_odom
        if t < odom_stamp:
            stored = TAKEN_OLDER
        else:
            if not sample_level(block, gamma, x_new, v) <= MISMATCH_LEVEL:   # NaN: outside
                return FUSED_FALLBACK, TAKEN_NONE, t_odom
            stored, t_odom = TAKEN_STORED, t
    x = x_new if stored == TAKEN_STORED else x_old
    reason = own_hold_reason(now, t_odom, odom_refused_at, neighbours_refused_at,
                             odom_timeout, radio_timeout, False)
    kx[0, :] = x
    kv[0, :] = v
    kr[0, :] = goal
    hold[0] = reason != HOLD_NONE
    h = steps * dt
    if use_neighbours:
        radio = np.empty(1)
        radio[0] = radio_at
        neighbour_and_governor_rows(now, stamp, received, heard, last_distance, delivered,
                                    radio, own_position, radius, timeout, decentralized, s_a,
                                    speed_bound, cylinder, kx, kv, kr, hold, index, walls,
                                    obstacles, neighbours, c, h, out, flags)
        if reason == HOLD_NONE and flags[0, HOLD_FLAG]:
            reason = neighbour_reason(flags[0, HOLD_FLAG], flags[0, TOO_CLOSE_FLAG],
                                      flags[0, QUIET_FLAG])
    else:
        governor_rows(kx, kv, kr, hold, index, walls, obstacles, neighbours, c, h, out)
    rows[:, :] = out
    for k in range(4):
        v_new[k] = out[0, OUT_V + k]
    encode_reference_into(pv_raw, pv_offsets, v_new, pv_stamp_at, now, pv_scratch)
    return reason, stored, t_odom


class FusedTick:
    """:func:`fused_agent_tick` for one agent's runtime, its odometry and p^v codecs and
    its neighbour arrays (``padding``); :meth:`step` runs a tick or says the Python path
    must."""

    def __init__(self, runtime: AgentRuntime, *, odom_codec: FixedLayoutCodec,
                 pv_codec: FixedLayoutCodec, padding: PaddedTables) -> None:
        self.runtime, self.odom_codec, self.pv_codec = runtime, odom_codec, pv_codec
        self.padding = padding
        gov = runtime.governor
        self.compiled = bool(gov.reference_filter.compiled)
        """False for ORCA: every tick takes the Python path."""
        self.use_neighbours = bool(gov.agent_constraints)
        self.block, self.gamma = level_block(gov)
        self.rows = np.zeros((1, OUT_SIZE))
        """The last fused step's row (the diagnostics read it)."""
        self.output: GovernorOutput = output_of(self.rows)
        self.no_table = (np.zeros((1, 1)), np.zeros((1, 1, 3)), np.zeros((1, 1), dtype=bool),
                         np.full((1, 1), np.inf), np.full((1, 1), -np.inf))
        self.no_flags = np.zeros((1, 3), dtype=np.bool_)
        self.fused = 0
        """Ticks run fused (the rest took the Python path)."""
        self._fixed: tuple | None = None
        self._kernel, self._version = None, -1

    def fixed_arguments(self) -> tuple:
        """The arguments of :func:`fused_agent_tick` that change only with the neighbour
        table's arrays (a packet received) or the governor kernel's rows: taken once per
        change, not per tick."""
        rt = self.runtime
        gov, table, settings = rt.governor, rt.neighbours, rt.settings
        if self.use_neighbours:
            arrays = self.padding.arrays_of((table,))
            rules = self.padding.rules_of(gov, table)
            flags = self.padding.flags
            kernel = rt.kernel_for(1, arrays[0].shape[1])
        else:
            arrays, flags = self.no_table, self.no_flags
            rules = (False, 0.0, 0.0, False, 0.0, 0.0, False)
            kernel = rt.kernel_for(1, 0)
        odom, pv, world = self.odom_codec, self.pv_codec, kernel.world
        self._kernel, self._version = kernel, table.version
        return (odom.size, odom.checks, odom.offsets, odom.stamp_at, odom.work, odom.scratch,
                settings.odom_timeout, settings.clock_tolerance, settings.radio.timeout,
                self.block, self.gamma, self.use_neighbours, *arrays, *rules, kernel.x,
                kernel.v, kernel.r, kernel.hold, kernel.index, world.walls, world.obstacles,
                kernel.neighbours, gov.constants, gov.erg.dt, kernel.out, flags, pv.raw,
                pv.offsets, pv.stamp_at, pv.scratch, self.rows)

    def step(self, data: bytes | None, take_now: float, now: float, steps: int) -> bool:
        """One tick of ``steps`` governor steps at ``now`` [s] with the odometry ``data``
        taken at ``take_now`` [s] (None: none came); False when nothing was done and the
        Python path must run the tick on the same ``data``. True: the runtime's x, stamp,
        v, hold reason and last output are those of the tick and the p^v message's bytes
        are in the p^v codec's buffer."""
        rt = self.runtime
        if rt.v is None or rt.reanchor.count or not self.compiled:
            return False
        table = rt.neighbours
        if self._fixed is None or table.version != self._version or (
                rt.kernel is not self._kernel):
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
        if stored == TAKEN_STORED:
            rt.x, rt.odom_stamp = x_new, t_odom
            anchor = rt.reanchor                   # what Reanchor.observe keeps of a sample
            anchor.previous, anchor.previous_stamp = x_new, t_odom    # inside the set
        rt.v, rt.hold_reason = v_new, reason
        rt.last_output, rt.last_row = self.output, 0
        self.fused += 1
        return True

def compile_fused_tick(runtime: AgentRuntime, *, odom_codec: FixedLayoutCodec,
                       pv_codec: FixedLayoutCodec, positions: dict[int, np.ndarray]) -> None:
    """:func:`fused_agent_tick` called once for each of
    :data:`~derg_ros.agent.COMPILE_STEPS`, with and without a taken odometry, on a fresh
    runtime of ``runtime``'s settings and governor (``runtime`` is untouched; the codecs'
    buffers are scratch): odometry at rest at the agent's start of ``positions`` [m;
    world] (id -> (3,)), every other agent of ``positions`` as a neighbour packet. So that
    numba compiles it (or loads it from its cache) before the node says ready."""
    copy = AgentRuntime(runtime.settings, runtime.governor)
    dt = copy.governor.erg.dt
    p = np.asarray(positions[copy.settings.agent_id], dtype=float)
    copy.on_odometry(hover_state(p), 0.0, 0.0)
    if copy.governor.agent_constraints:
        others = [i for i in positions if i != copy.settings.agent_id]
        points = np.array([positions[i] for i in others], dtype=float).reshape(-1, 3)
        if copy.neighbours.points.shape[1] == 6:
            points = np.hstack([points, np.zeros_like(points)])
        copy.on_neighbours(np.array(others, dtype=int), np.full(len(others), dt), points, dt)
    fused = FusedTick(copy, odom_codec=odom_codec, pv_codec=pv_codec, padding=PaddedTables())
    for k, steps in enumerate(COMPILE_STEPS):
        t = (1 + k) * dt
        data = odom_codec.encode(odometry_values(hover_state(p)), t)
        fused.step(data, t, t, steps)
        fused.step(None, t, t, steps)
