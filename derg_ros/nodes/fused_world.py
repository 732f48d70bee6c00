"""sim_world's intake of the agents' p^v in one compiled call: every message taken this
tick decoded, put through the :class:`~derg_ros.core.plausibility.ReferenceGuard`'s rules and
held, from the taken bytes to the zero-order hold.

The Python path (:func:`~derg_ros.nodes.streams.guarded_newest`) decodes each message,
stacks the rows, runs the guard's rules and updates the hold, with numpy and Python between
compiled calls: about 100 µs a tick for nine agents, half of sim_world's tick on this
machine (docs/compiled_kernel.md). :func:`guarded_references_into` makes the same calls in
one compiled function: :func:`~derg_msgs_py.stream_codecs.reference_state_into` (the decode),
:func:`~derg_ros.core.reanchor.sample_level` (the vehicle's certified level against the new
p^v) and :func:`~derg_ros.core.plausibility.guard_cause` (the guard's rules, the one
implementation :meth:`ReferenceGuard.check_all` runs too).

Only a clean tick is fused: when any message taken is of another layout, does not decode,
or breaks a rule, the function returns False before it changed anything, and sim_world
runs the Python path on the same messages (which logs and counts each refusal).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from derg_msgs_py.fixed_layout import FixedLayoutCodec
from derg_msgs_py.stream_codecs import (
    OdometryMessages,
    decode_reference,
    odometry_values,
    reference_state_into,
    reference_values,
)
from derg_ros.core.compiled import kernel
from derg_ros.core.control import PSC_OUT, PSC_OUT_VOLTAGES, PSC_WORK, pre_stabilizing_control_into
from derg_ros.core.governor_constants import Governor
from derg_ros.core.identified_plant import identified_rk4_into
from derg_ros.core.model import STATE_DIM, rk4_into
from derg_ros.core.plausibility import ReferenceGuard, guard_cause
from derg_ros.core.reanchor import (
    MISMATCH_LEVEL,
    level_block,
    outside_certified_set,
    sample_level,
)
from derg_ros.core.world import clearance_minima_into
from derg_ros.nodes.rcl_direct import DirectStreams, compile_direct_streams
from derg_ros.nodes.streams import PolledStream, guarded_newest


@kernel
def guarded_references_into(raw: np.ndarray, ks: np.ndarray, size: int, checks: np.ndarray,
                            offsets: np.ndarray, stamp_at: np.ndarray, values: np.ndarray,
                            scratch: np.ndarray, now: float, tolerance: float,
                            speed_bound: float, walls: np.ndarray, obstacles: np.ndarray,
                            radius: float, x: np.ndarray, block: np.ndarray, gamma: float,
                            level_limit: float, guard_point: np.ndarray,
                            guard_stamp: np.ndarray, v: np.ndarray, taken_at: np.ndarray
                            ) -> bool:
    """The p^v messages ``raw`` (M, size) of the agents ``ks`` (M,) taken at ``now`` [s],
    decoded with a pose codec's layout (``size``, ``checks``, ``offsets``, ``stamp_at``;
    ``values`` and ``scratch`` its work), each checked by the guard's rules
    (:func:`~derg_ros.core.plausibility.guard_cause`: ``tolerance`` [s], ``speed_bound``
    [m/s], the world's ``walls`` (W, 4) and ``obstacles`` (O, 5) for a vehicle of
    ``radius`` [m], and the vehicle's certified level against the new p^v, from its state
    in ``x`` (N, 12) and the form ``block``, ``gamma``, at most ``level_limit``). When
    every one is accepted: each agent's guard point (N, 3) and stamp (N,), zero-order hold
    ``v`` (N, 4) and ``taken_at`` (N,) [s] updated, True. Otherwise False, nothing
    written."""
    m = ks.shape[0]
    refs, stamps = np.empty((m, 4)), np.empty(m)
    for j in range(m):
        code, t = reference_state_into(raw[j], size, checks, offsets, stamp_at, values,
                                       scratch, refs[j])
        if code != 1:
            return False
        k = ks[j]
        level = sample_level(block, gamma, x[k], refs[j])
        if guard_cause(refs[j, :3], t, guard_point[k], guard_stamp[k], now, tolerance,
                       speed_bound, walls, obstacles, radius, level, True,
                       level_limit) != 0:
            return False
        stamps[j] = t
    for j in range(m):
        k = ks[j]
        for c in range(3):
            guard_point[k, c] = refs[j, c]
        guard_stamp[k] = stamps[j]
        for c in range(4):
            v[k, c] = refs[j, c]
        taken_at[k] = now
    return True


class FusedIntake:
    """:func:`guarded_references_into` for sim_world's guard, p^v codec and governor:
    :meth:`take` holds the p^v taken in a tick, or says the Python path must."""

    def __init__(self, guard: ReferenceGuard, *, codec: FixedLayoutCodec,
                 governor: Governor) -> None:
        if guard.state_level is None or guard.level_limit != MISMATCH_LEVEL:
            raise ValueError('the fused intake checks the certified level at MISMATCH_LEVEL')
        self.guard, self.codec = guard, codec
        self.block, self.gamma = level_block(governor)
        self.fused = 0
        """Ticks whose p^v were taken fused."""

    def take(self, taken: Sequence[bytes | None], now: float, *, x: np.ndarray,
             v: np.ndarray, taken_at: np.ndarray) -> bool:
        """Hold the p^v ``taken`` (one entry an agent, None where none came) received at
        ``now`` [s], for vehicles in states ``x`` (N, 12): ``v`` (N, 4) and ``taken_at``
        (N,) updated in place. False when nothing was done (a message is not clean) and
        the Python path must take the same messages."""
        ks = [k for k, data in enumerate(taken) if data is not None]
        if not ks:
            return True
        codec = self.codec
        datas = [taken[k] for k in ks]
        if any(len(data) != codec.size for data in datas):
            return False
        raw = np.frombuffer(bytearray().join(datas),     # writable, as the direct rows
                            dtype=np.uint8).reshape(len(ks), codec.size)
        return self.take_rows(raw, np.array(ks, dtype=np.int64), now, x=x, v=v,
                              taken_at=taken_at)

    def take_direct(self, streams: DirectStreams, now: float, *, x: np.ndarray,
                    v: np.ndarray, taken_at: np.ndarray) -> bool:
        """:meth:`take` of the messages ``streams`` took (its rows, not bytes)."""
        ks = streams.rows_of(self.codec.size)
        if ks is None:
            return False
        return not len(ks) or self.take_rows(streams.raw[ks], ks, now, x=x, v=v,
                                             taken_at=taken_at)

    def take_rows(self, raw: np.ndarray, ks: np.ndarray, now: float, *, x: np.ndarray,
                  v: np.ndarray, taken_at: np.ndarray) -> bool:
        """:meth:`take` of M messages of the codec's layout, rows of ``raw`` (M, size),
        from agents ``ks`` (M,)."""
        codec, guard = self.codec, self.guard
        if not guarded_references_into(
                raw, ks, codec.size, codec.checks, codec.offsets,
                codec.stamp_at, codec.work, codec.scratch, now, float(guard.clock_tolerance),
                float(guard.speed_bound), guard.walls, guard.obstacles, float(guard.radius),
                x, self.block, self.gamma, float(guard.level_limit), guard.point,
                guard.stamp, v, taken_at):
            return False
        self.fused += 1
        return True


@kernel
def world_steps_into(x: np.ndarray, v: np.ndarray, steps: int, psc: np.ndarray,
                     mixer_inverse: np.ndarray, vehicle: np.ndarray, mixer: np.ndarray,
                     dt: float, clearance: bool, walls: np.ndarray, obstacles: np.ndarray,
                     radius: float, cylinder: bool, instant: np.ndarray, window: np.ndarray,
                     x_out: np.ndarray, u_out: np.ndarray, flown: tuple | None) -> None:
    """``steps`` physics steps of sim_world in one compiled call: for each, every agent's
    PSC (12)-(15) (:func:`~derg_ros.core.control.pre_stabilizing_control_into`, constants
    ``psc``, ``mixer_inverse``) on its state x (N, 12) and held p^v ``v`` (N, 4), then
    RK4 over ``dt`` [s] of the paper's model (3) (:func:`~derg_ros.core.model.rk4_into`,
    ``vehicle`` and ``mixer``; ``flown`` None) or of an identified plant (``flown``: its
    constants (PLANT_SIZE,), whether its rotors lag, and their speeds (N, 4) [rpm],
    stepped in place; :func:`~derg_ros.core.identified_plant.identified_rk4_into`); with
    ``clearance``, the step's minima
    (:func:`~derg_ros.core.world.clearance_minima_into` into ``instant`` (3,)) folded into
    ``window[1:]`` (NaN propagates, as numpy's minimum). The last states into ``x_out``
    (N, 12) and the last step's voltages into ``u_out`` (N, 4)."""
    n = x.shape[0]
    out = np.empty((n, PSC_OUT))
    work, scratch, calm = np.empty(PSC_WORK), np.empty((6, STATE_DIM + 4)), np.zeros(3)
    cur, nxt = x.copy(), np.empty((n, STATE_DIM))
    for _ in range(steps):
        for i in range(n):
            pre_stabilizing_control_into(cur[i], v[i], psc, mixer_inverse, out[i], work)
            voltages = out[i, PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4]
            if flown is None:             # the paper's model (compiled without the other)
                rk4_into(cur[i], voltages, calm, dt, vehicle, mixer, nxt[i], scratch)
            else:
                identified_rk4_into(cur[i], flown[2][i], voltages, calm, dt, flown[0], flown[1],
                                    nxt[i], flown[2][i], scratch)
        if clearance:
            clearance_minima_into(nxt, walls, obstacles, radius, cylinder, instant)
            for c in range(3):
                window[1 + c] = np.minimum(window[1 + c], instant[c])
        cur, nxt = nxt, cur
    x_out[:, :] = cur
    u_out[:, :] = out[:, PSC_OUT_VOLTAGES:PSC_OUT_VOLTAGES + 4]


def world_streams(*, pv_in: Sequence[PolledStream], odom_pub: Sequence[Any],
                  radio_odom_pub: Sequence[Any], messages: OdometryMessages,
                  width: int) -> DirectStreams | None:
    """sim_world's p^v readers ``pv_in`` and odometry publishers (``odom_pub``, then the
    radio-rate copies ``radio_odom_pub``, both sending ``messages``' rows) taken and
    published from compiled code (:class:`~derg_ros.nodes.rcl_direct.DirectStreams`,
    ``width``: the p^v layout's bytes); None where a reader keeps more than one."""
    if not all(stream.keep_one for stream in pv_in):
        return None
    rows = list(range(len(odom_pub)))
    return DirectStreams([stream.sub for stream in pv_in], [*odom_pub, *radio_odom_pub],
                         width=width, messages=messages.raws, sizes=messages.sizes,
                         rows=rows + rows)


def compile_world_tick(node: Any) -> None:
    """Every compiled function of sim_world's tick (``node``, a
    :class:`~derg_ros.nodes.sim_world.SimWorld`) called once before the node says ready
    (:func:`~derg_ros.nodes.lifecycle.run_node`), on copies of its state: the p^v
    codec and guard, one physics step, the clearances and the odometry codec; nothing
    is published and the state is untouched; the direct take and publish compiled
    (:func:`~derg_ros.nodes.rcl_direct.compile_direct_streams`)."""
    x, v = node.x.copy(), node.v.copy()
    taken = [node.pv_codec.encode(reference_values(v[k]), 0.0) for k in range(len(v))]
    guarded_newest(taken, lambda _k, data: decode_reference(data, node.pv_codec),
                   node.reference_guard(v[:, :3], node.scenario), node.now_s(), node.log,
                   'p^v', node.names)
    outside_certified_set(x, v, node.governor)
    if node.intake is not None:        # on copies of the guard's state and the hold
        guard = node.reference_guard(v[:, :3], node.scenario)
        FusedIntake(guard, codec=node.pv_codec, governor=node.governor).take(
            taken, guard.stamp[0] + node.dt, x=x, v=v.copy(),
            taken_at=node.pv_taken_at.copy())
    x, _ = node.physics_step(x, v, np.empty(3), node.rotors.copy())
    values = odometry_values(x)
    for k, codec in enumerate(node.odom_codec):
        codec.encode(values[k], 0.0)
    if node.fused:             # on copies: the state, the window and the messages
        world_steps_into(x, v, 1, node.controller.constants,
                         node.controller.mixer_inverse, node.vehicle_vector,
                         node.controller.mixer, node.dt, True, node.walls, node.obstacles,
                         node.vehicle.radius, node.cylinder, np.empty(3),
                         node.window.copy(), np.empty_like(x), np.empty((len(x), 4)),
                         node.plant_arguments(node.rotors.copy()))
        OdometryMessages(node.odom_codec).encode(x, 0.0)
        compile_direct_streams(node.pv_codec.size)

