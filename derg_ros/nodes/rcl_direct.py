"""rcl's take and publish called from compiled code: derg_agent's tick takes its odometry,
runs the fused step and publishes p^v in one compiled call, with no Python between them
(:func:`~derg_ros.nodes.fused_kernels.direct_agent_tick`).

rclpy's ``take_message`` and ``publish`` are C calls too, but each goes through
pybind11, a handle's context manager, a new ``bytes`` object and a dict of message info:
at 500 Hz in a process among a dozen on two cores, each tick starts with cold caches and
that Python is most of it (docs/compiled_kernel.md). Here the compiled tick calls rcl's
``rcl_take_serialized_message``, ``rcl_publish_serialized_message``, libc's ``memmove``
and ``clock_gettime`` by address (:func:`c_call3`, :func:`c_call4`; the addresses are
arguments, so numba caches the kernel), on the same rcl subscription and publishers that
the node created through rclpy (``handle.pointer``).

:class:`DirectIO` (derg_agent's) and :class:`DirectStreams` (sim_world's N readers and
writers) own what those calls need: the serialized-message structs
(``rcutils_uint8_array_t``), a message-info buffer, and the handles of the subscriptions
and publishers, held in use (rclpy's own guard) from their construction to ``close``, so
that a node destroyed while a tick is still in a call never frees what that call uses.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from derg_ros.core.compiled import inline_kernel, kernel

RCL_RET_OK = 0
RCL_RET_SUBSCRIPTION_TAKE_FAILED = 401
"""rcl's return codes (rcl/types.h): success, and a take that found no message."""
CLOCK_REALTIME = 0
"""clock_gettime's clock id of the system clock (what rclpy's ROS time is off sim time)."""

IO_TAKE, IO_PUBLISH, IO_COPY, IO_CLOCK = 0, 1, 2, 3
"""Slots of :attr:`DirectIO.io`: the functions' addresses..."""
IO_SUB, IO_TAKEN, IO_INFO, IO_RAW, IO_TIMESPEC, IO_PV_PUB, IO_PV_MSG, IO_RADIO_PUB = range(4, 12)
"""... and the objects': the rcl subscription, the taken message's struct, the message
info, the buffer the taken bytes are copied to, the timespec, the p^v publisher, the p^v
message's struct (its buffer: the fused tick's p^v bytes) and the radio copy's publisher."""
IO_SLOTS = 12
ARRAY_WORDS = 8
"""int64 words of an ``rcutils_uint8_array_t``: buffer, length, capacity and the allocator's
four functions and state."""
ARRAY_BUFFER, ARRAY_LENGTH, ARRAY_CAPACITY = 0, 1, 2
INFO_BYTES = 256
"""Bytes kept for an ``rmw_message_info_t`` (64 in Jazzy)."""
TAKE_CAPACITY = 1024
"""[B] The taken message's first buffer (rmw grows it when a message is larger)."""


def _codegen_call(n: int):
    """The LLVM of a call of the C function at address args[0] with n int64 arguments,
    returning its int32 (rcl_ret_t; the value of a pointer-returning function is ignored)."""
    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        i64 = ir.IntType(64)
        fnty = ir.FunctionType(ir.IntType(32), [i64] * n)
        function = builder.inttoptr(args[0], fnty.as_pointer())
        return builder.call(function, list(args[1:]))
    return codegen


@intrinsic
def c_call3(typingctx: Any, address: Any, a: Any, b: Any, c: Any) -> Any:
    """``((int32 (*)(int64, int64, int64)) address)(a, b, c)`` in compiled code."""
    return types.int32(types.int64, types.int64, types.int64, types.int64), _codegen_call(3)


@intrinsic
def c_call4(typingctx: Any, address: Any, a: Any, b: Any, c: Any, d: Any) -> Any:
    """``((int32 (*)(int64, int64, int64, int64)) address)(a, b, c, d)`` in compiled code."""
    return (types.int32(types.int64, types.int64, types.int64, types.int64, types.int64),
            _codegen_call(4))


class _Allocator(ctypes.Structure):
    _fields_ = [('allocate', ctypes.c_void_p), ('deallocate', ctypes.c_void_p),
                ('reallocate', ctypes.c_void_p), ('zero_allocate', ctypes.c_void_p),
                ('state', ctypes.c_void_p)]


def _address(function: Any) -> int:
    return int(ctypes.cast(function, ctypes.c_void_p).value)


def rcl_libraries() -> tuple[Any, Any, Any]:
    """rcl, rcutils and libc, as the process loaded them (rclpy links the first two: a
    dlopen by soname returns the loaded copy)."""
    return (ctypes.CDLL('librcl.so'), ctypes.CDLL('librcutils.so'),
            ctypes.CDLL(ctypes.util.find_library('c')))


class RclUse:
    """What both kinds of direct I/O share: rcl's and libc's functions by address
    (:attr:`io`), the taken messages' structs (``takes`` of them, rows of :attr:`taken`,
    each with a :data:`TAKE_CAPACITY` buffer of rcutils), and the rclpy handles held in
    use until :meth:`close`."""

    def __init__(self, handles: list[Any], takes: int) -> None:
        self.io = np.zeros(IO_SLOTS, dtype=np.int64)
        self.taken = np.zeros((takes, ARRAY_WORDS), dtype=np.int64)
        self.info = np.zeros(INFO_BYTES, dtype=np.uint8)
        self.handles: list[Any] = []
        self.rcutils = None
        if not handles:
            return
        rcl, rcutils, libc = rcl_libraries()
        self.rcutils = rcutils
        rcutils.rcutils_get_default_allocator.restype = _Allocator
        rcutils.rcutils_uint8_array_init.argtypes = (ctypes.c_void_p, ctypes.c_size_t,
                                                      ctypes.POINTER(_Allocator))
        rcutils.rcutils_uint8_array_fini.argtypes = (ctypes.c_void_p,)
        allocator = rcutils.rcutils_get_default_allocator()
        for k in range(takes):
            if rcutils.rcutils_uint8_array_init(self.taken[k].ctypes.data, TAKE_CAPACITY,
                                                ctypes.byref(allocator)) != 0:
                raise MemoryError('rcutils_uint8_array_init failed')
        for handle in handles:
            handle.__enter__()                 # in use: rclpy defers their destruction
            self.handles.append(handle)
        io = self.io
        io[IO_TAKE] = _address(rcl.rcl_take_serialized_message)
        io[IO_PUBLISH] = _address(rcl.rcl_publish_serialized_message)
        io[IO_COPY] = _address(libc.memmove)
        io[IO_CLOCK] = _address(libc.clock_gettime)
        io[IO_INFO] = self.info.ctypes.data

    def taken_bytes(self, k: int = 0) -> bytes:
        """The message the last call took on subscription k, whole."""
        return ctypes.string_at(int(self.taken[k, ARRAY_BUFFER]),
                                int(self.taken[k, ARRAY_LENGTH]))

    def close(self) -> None:
        """Give the handles back (rclpy may destroy them now) and free the taken buffers."""
        handles, self.handles = self.handles, []
        for handle in reversed(handles):
            handle.__exit__(None, None, None)
        for row in self.taken:
            if self.rcutils is not None and row[ARRAY_BUFFER]:
                self.rcutils.rcutils_uint8_array_fini(row.ctypes.data)
                row[:] = 0
        self.io[:] = 0


def message_structs(messages: np.ndarray, sizes: Sequence[int]) -> np.ndarray:
    """The ``rcutils_uint8_array_t`` of each row of ``messages`` (uint8), its first
    ``sizes[k]`` bytes the message (what rcl publishes; rcl never frees or grows them)."""
    structs = np.zeros((len(messages), ARRAY_WORDS), dtype=np.int64)
    for k, row in enumerate(messages):
        structs[k, ARRAY_BUFFER] = row.ctypes.data
        structs[k, ARRAY_LENGTH] = structs[k, ARRAY_CAPACITY] = sizes[k]
    return structs


class DirectIO(RclUse):
    """What :func:`~derg_ros.nodes.fused_kernels.direct_agent_tick` takes from and
    publishes to: ``subscription`` (rclpy's, KEEP_LAST 1, raw), ``publisher`` and
    ``radio_publisher`` (rclpy's; both get the bytes of ``message``, a uint8 array that
    the fused tick rewrites in place), the taken bytes copied into :attr:`raw` (``size``
    bytes at most; a larger message is read by :meth:`taken_bytes`). ``placeholder``: no
    rcl at all, only the arrays' types (for compiling the kernel before the node is
    ready)."""

    def __init__(self, subscription: Any = None, publisher: Any = None,
                 radio_publisher: Any = None, *, message: np.ndarray, size: int,
                 placeholder: bool = False) -> None:
        handles = [] if placeholder else [subscription.handle, publisher.handle,
                                          radio_publisher.handle]
        super().__init__(handles, 1)
        self.taken_row = self.taken[0]
        """The taken message's struct (what the compiled tick reads)."""
        self.raw = np.zeros(size, dtype=np.uint8)
        self.timespec = np.zeros(2, dtype=np.int64)
        self.keep = message                      # the bytes the struct points into
        self.pv_message = message_structs(message[None, :], [message.size])[0]
        if placeholder:
            return
        io = self.io
        io[IO_SUB] = subscription.handle.pointer
        io[IO_TAKEN] = self.taken_row.ctypes.data
        io[IO_RAW] = self.raw.ctypes.data
        io[IO_TIMESPEC] = self.timespec.ctypes.data
        io[IO_PV_PUB] = publisher.handle.pointer
        io[IO_PV_MSG] = self.pv_message.ctypes.data
        io[IO_RADIO_PUB] = radio_publisher.handle.pointer


@inline_kernel
def take_into(io: np.ndarray, subscription: int, struct: int, taken: np.ndarray,
              destination: int, width: int) -> tuple[int, int]:
    """The newest message of the rcl ``subscription`` (an address; KEEP_LAST 1: one take),
    into the ``rcutils_uint8_array_t`` at address ``struct`` (whose words are ``taken``),
    and copied to the ``width`` bytes at address ``destination`` when it fits. Returns
    (0, its bytes; 0 when none came), or (rcl's code of a take that failed, 0)."""
    ret = c_call4(io[IO_TAKE], subscription, struct, io[IO_INFO], 0)
    if ret == RCL_RET_SUBSCRIPTION_TAKE_FAILED:
        return 0, 0
    if ret != RCL_RET_OK:
        return ret, 0
    size = taken[ARRAY_LENGTH]
    if size <= width:
        c_call3(io[IO_COPY], destination, taken[ARRAY_BUFFER], size)
    return 0, size


@kernel
def take_each_into(io: np.ndarray, subscriptions: np.ndarray, structs: np.ndarray,
                   taken: np.ndarray, raw: np.ndarray, rows: np.ndarray,
                   sizes: np.ndarray) -> int:
    """:func:`take_into` for each of N rcl ``subscriptions`` (addresses (N,)), its struct
    at ``structs[k]`` (the address of row k of ``taken`` (N, :data:`ARRAY_WORDS`)), copied
    to row k of ``raw`` (N, S) (address ``rows[k]``) when it fits; ``sizes[k]`` its bytes
    (0: none came). Returns 0, or rcl's code of a take that failed."""
    for k in range(subscriptions.size):
        ret, sizes[k] = take_into(io, subscriptions[k], structs[k], taken[k], rows[k],
                                  raw.shape[1])
        if ret:
            return ret
    return 0


@kernel
def publish_each(io: np.ndarray, publishers: np.ndarray, messages: np.ndarray,
                 count: int) -> int:
    """Publish message ``messages[k]`` (the address of its struct) on rcl publisher
    ``publishers[k]`` for k < ``count``. Returns 0, or rcl's code of the first that
    failed."""
    for k in range(count):
        ret = c_call3(io[IO_PUBLISH], publishers[k], messages[k], 0)
        if ret != RCL_RET_OK:
            return ret
    return 0


class DirectStreams(RclUse):
    """N subscriptions taken and P publishers published in one compiled call each
    (:func:`take_each_into`, :func:`publish_each`): sim_world's p^v intake and odometry.
    ``subscriptions`` rclpy's (KEEP_LAST 1, raw), each message copied to a row of
    :attr:`raw` (``width`` bytes); ``publishers`` rclpy's, publisher j sending row
    ``rows[j]`` of ``messages`` (uint8, rewritten in place by the caller), its first
    ``sizes[rows[j]]`` bytes."""

    def __init__(self, subscriptions: Sequence[Any], publishers: Sequence[Any], *,
                 width: int, messages: np.ndarray, sizes: Sequence[int],
                 rows: Sequence[int]) -> None:
        super().__init__([s.handle for s in subscriptions] +
                         [p.handle for p in publishers], len(subscriptions))
        self.subscriptions = np.array([s.handle.pointer for s in subscriptions],
                                      dtype=np.int64)
        self.structs = np.array([row.ctypes.data for row in self.taken], dtype=np.int64)
        self.raw = np.zeros((len(subscriptions), width), dtype=np.uint8)
        self.rows = np.array([row.ctypes.data for row in self.raw], dtype=np.int64)
        self.sizes = np.zeros(len(subscriptions), dtype=np.int64)
        self.publishers = np.array([p.handle.pointer for p in publishers], dtype=np.int64)
        self.message_structs = message_structs(messages, sizes)
        self.messages = np.array([self.message_structs[r].ctypes.data for r in rows],
                                 dtype=np.int64)
        self.keep = messages                     # the rows the structs point into

    def take(self) -> None:
        """Each newest message into its row of :attr:`raw`, its bytes in :attr:`sizes`."""
        ret = take_each_into(self.io, self.subscriptions, self.structs, self.taken, self.raw,
                             self.rows, self.sizes)
        if ret:
            raise rcl_failure('rcl_take_serialized_message', ret)

    def rows_of(self, size: int) -> np.ndarray | None:
        """The rows :meth:`take` filled, when each is ``size`` bytes; else None."""
        ks = np.flatnonzero(self.sizes)
        return ks if bool(np.all(self.sizes[ks] == size)) else None

    def serialized(self) -> list[bytes | None]:
        """Each message of the last :meth:`take`, serialized (None where none came)."""
        width = self.raw.shape[1]
        return [None if not n else self.raw[k, :n].tobytes() if n <= width
                else self.taken_bytes(k) for k, n in enumerate(self.sizes.tolist())]

    def publish(self, count: int) -> None:
        """Publish on the first ``count`` publishers."""
        ret = publish_each(self.io, self.publishers, self.messages, count)
        if ret:
            raise rcl_failure('rcl_publish_serialized_message', ret)


def compile_direct_streams(width: int) -> None:
    """:func:`take_each_into` and :func:`publish_each` compiled (or loaded from numba's
    cache) for arrays like :class:`DirectStreams`'s, before a node says ready."""
    ints = numba.typeof(np.zeros(1, dtype=np.int64))
    table = numba.typeof(np.zeros((1, ARRAY_WORDS), dtype=np.int64))
    take_each_into.compile((numba.typeof(np.zeros(IO_SLOTS, dtype=np.int64)), ints, ints,
                            table, numba.typeof(np.zeros((1, width), dtype=np.uint8)),
                            ints, ints))
    publish_each.compile((ints, ints, ints, numba.int64))


class DirectUser:
    """A node whose tick thread takes and publishes through rcl from compiled code
    (derg_agent, sim_world): :meth:`make_direct` builds its objects (None: the node keeps
    rclpy's calls); :func:`~derg_ros.nodes.tick_thread.start_tick_thread` calls
    :meth:`go_direct` before the first tick, and the thread :meth:`leave_direct` after
    its last. Off simulated time only: while :attr:`direct_clock` is True the tick reads
    the system clock itself (``time.time``, what rclpy's ROS time is off sim time; its
    ``Clock.now`` and ``ros_time_is_active`` cost 15-35 µs a tick with cold caches), and
    a ``use_sim_time`` set true at run time sends the tick back to rclpy's calls and
    clock."""

    direct: Any = None
    direct_clock = False
    """True while the tick takes and publishes through :attr:`direct` on the system clock."""

    def make_direct(self) -> Any:
        """The node's :class:`DirectIO` or :class:`DirectStreams`, or None."""
        return None

    def go_direct(self) -> None:
        """Take and publish from compiled code from the next tick on, where it can."""
        if self.get_parameter('use_sim_time').value:
            return
        try:
            self.direct = self.make_direct()
        except (OSError, AttributeError) as exc:     # no librcl.so / an rclpy without pointers
            self.get_logger().warning(f"rcl's take and publish from compiled code are not "
                                      f"available here ({exc}); the tick uses rclpy's calls")
            return
        if self.direct is not None:
            self.add_post_set_parameters_callback(self._watch_sim_time)
            self.direct_clock = True

    def _watch_sim_time(self, parameters: list[Any]) -> None:
        if any(p.name == 'use_sim_time' and p.value for p in parameters):
            self.direct_clock = False

    def leave_direct(self) -> None:
        """Back to rclpy's calls; the rcl objects given back."""
        self.direct_clock = False
        direct, self.direct = self.direct, None
        if direct is not None:
            direct.close()


def rcl_failure(what: str, ret: int) -> RuntimeError:
    """The exception of an rcl call that failed (as rclpy raises on a failed publish)."""
    return RuntimeError(f'{what} failed: rcl returned {ret}')
