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
caller then runs the Python path (:func:`~derg_ros.nodes.agent_tick.tick_agents`) on the
same taken message, so the two paths give the same bytes (test/test_fused_tick.py). A
batch takes the Python path whole when one of its agents must.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np

from derg_msgs_py.fixed_layout import FixedLayoutCodec
from derg_msgs_py.stream_codecs import odometry_values
from derg_ros.core.derg_step import OUT_SIZE
from derg_ros.core.governor import GovernorOutput, output_of
from derg_ros.core.model import hover_state
from derg_ros.core.reanchor import level_block
from derg_ros.nodes.direct_loop import compile_direct_loop
from derg_ros.nodes.fused_kernels import (
    FUSED_FALLBACK,
    TAKEN_STORED,
    direct_agent_tick,
    fused_agent_tick,
    fused_agents_tick,
)
from derg_ros.nodes.rcl_direct import DirectIO, rcl_failure
from derg_ros.runtime.agent import (
    AgentRuntime,
)
from derg_ros.runtime.agent_step import (
    COMPILE_STEPS,
    PaddedTables,
    primed_copies,
)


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
        self.fixed: tuple | None = None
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
        if self.fixed is None or rts[0].kernel is not self._kernel or tuple(
                rt.neighbours.version for rt in rts) != self._versions:
            self.fixed = self.fixed_arguments()
        return self._step_many(datas, take_nows, now, steps)

    def one_ready(self) -> bool:
        """derg_agent's one agent can take the fused tick (it has a v and no re-anchor is
        being confirmed); the fixed arguments are refreshed where they changed."""
        rt = self.runtimes[0]
        if rt.v is None or rt.reanchor.count:
            return False
        if self.fixed is None or rt.kernel is not self._kernel or (
                rt.neighbours.version != self._versions[0]):
            self.fixed = self.fixed_arguments()
        return True

    def _step_one(self, data: bytes | None, take_now: float, now: float, steps: int) -> bool:
        """:meth:`step` of one agent: :func:`fused_agent_tick`."""
        if not self.one_ready():
            return False
        rt = self.runtimes[0]
        table = rt.neighbours
        x_new, v_new = np.empty(12), np.empty(4)
        taken = data is not None
        if taken and not isinstance(data, bytes):
            data = bytes(data)
        reason, stored, t_odom = fused_agent_tick(
            data if taken else b'', taken, take_now, now, steps, rt.odom_stamp,
            rt.odom_refused_at, table.refused_at, table.radio_at, rt.x, rt.v, rt.goal, x_new,
            v_new, *self.fixed)
        if reason == FUSED_FALLBACK:
            return False
        self.keep(rt, 0, stored, x_new, t_odom, v_new, reason)
        self.fused += 1
        return True

    def step_direct(self, direct: DirectIO, radio_now: bool, now: float, steps: int
                    ) -> bool | tuple[bytes | None, float] | None:
        """:meth:`step` of derg_agent's one agent with its take and publishes in the same
        compiled call (:func:`~derg_ros.nodes.fused_kernels.direct_agent_tick`; ``direct``
        its rcl objects, ``radio_now``: the radio-rate copy too). True: the tick ran and
        p^v went out. Else the Python path must run it: None, nothing was taken (it takes
        itself); or (the taken message or None, the clock after the take [s])."""
        if not self.compiled or not self.one_ready():
            return None
        rt = self.runtimes[0]
        x_new, v_new = np.empty(12), np.empty(4)
        reason, stored, t_odom, size, take_now, ret = direct_agent_tick(
            *self.direct_arguments(direct, radio_now, now, steps, x_new, v_new))
        if ret:
            raise direct_failure(reason, ret)
        if reason == FUSED_FALLBACK:
            return (direct.taken_bytes() if size else None), take_now
        self.keep(rt, 0, stored, x_new, t_odom, v_new, reason)
        self.fused += 1
        return True

    def direct_arguments(self, direct: DirectIO, radio_now: bool, now: float, steps: int,
                         x_new: np.ndarray, v_new: np.ndarray) -> tuple:
        """The arguments of :func:`~derg_ros.nodes.fused_kernels.direct_agent_tick`."""
        rt = self.runtimes[0]
        table = rt.neighbours
        return (direct.io, direct.taken_row, direct.raw, direct.timespec, radio_now, now, steps,
                rt.odom_stamp, rt.odom_refused_at, table.refused_at, table.radio_at, rt.x,
                rt.v, rt.goal, x_new, v_new, self.fixed)

    def direct_io(self, subscription: object, publisher: object,
                  radio_publisher: object) -> DirectIO:
        """The :class:`~derg_ros.nodes.rcl_direct.DirectIO` of this agent's odometry
        ``subscription`` and p^v publishers (rclpy's), its p^v bytes the fused tick's."""
        return DirectIO(subscription, publisher, radio_publisher, message=self.pv_raws[0],
                        size=self.odom_codecs[0].size)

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
                v_new, reasons, stored, t_odom, *self.fixed):
            return False
        for i, rt in enumerate(rts):
            self.keep(rt, i, int(stored[i]), x_new[i], float(t_odom[i]), v_new[i],
                       int(reasons[i]))
        self.fused += 1
        return True

    def keep(self, rt: AgentRuntime, i: int, stored: int, x_new: np.ndarray, t_odom: float,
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


def direct_failure(reason: int, ret: int) -> RuntimeError:
    """The exception of rcl's code ``ret`` from the direct tick: its take failed when the
    tick's ``reason`` is :data:`FUSED_FALLBACK`, else its publish."""
    return rcl_failure('rcl_take_serialized_message' if reason == FUSED_FALLBACK
                       else 'rcl_publish_serialized_message', ret)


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
    if fused.single and fused.compiled:      # derg_agent's tick with rcl's take and publish
        placeholder = DirectIO(message=fused.pv_raws[0], size=odom_codecs[0].size,
                               placeholder=True)
        arguments = fused.direct_arguments(placeholder, True, dt, 1, np.empty(12),
                                           np.empty(4))
        direct_agent_tick.compile(tuple(numba.typeof(a) for a in arguments))
        compile_direct_loop(arguments)
